"""One module per ``fieldrig`` subcommand.

Each module defines ``NAME``, ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. The CLI finds them here, so adding a command is adding a
file. Keep heavy imports inside ``run`` so that ``fieldrig --help`` stays fast.
"""
