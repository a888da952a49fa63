"""Errors users see. Each names what is wrong and where (file, offset, field)."""


class FieldrigError(Exception):
    """Base of the errors the CLI reports as a one-line reason and exit code 1."""


class FormatError(FieldrigError):
    """Bytes or a file that do not follow their format; the message names file and offset."""
