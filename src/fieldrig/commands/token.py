"""fieldrig token: make a bearer token for the daemon and store only its digest."""

from __future__ import annotations

import argparse

NAME = "token"
NUMBA = False
HELP = "Make a bearer token for `fieldrig serve`: print it once, append its SHA-256 to a tokens file."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("tokens_file", metavar="TOKENS.toml", help="tokens file (created if absent)")
    parser.add_argument("--name", required=True, help="who holds it (shown in the audit log)")
    parser.add_argument("--role", choices=["viewer", "operator"], required=True)


def run(args: argparse.Namespace) -> int:
    import os
    import secrets
    from pathlib import Path

    from fieldrig.errors import FieldrigError
    from fieldrig.service.auth import TokenStore, hash_token

    path = Path(args.tokens_file)
    if not args.name or not args.name.isprintable() or '"' in args.name or "\\" in args.name:
        raise FieldrigError(f"--name {args.name!r}: give printable text without quotes or "
                            "backslashes")
    if path.exists():
        TokenStore.load(path)  # refuse to append to a file the daemon could not read
    token = secrets.token_urlsafe(32)
    entry = (f'\n[[token]]\nname = "{args.name}"\nrole = "{args.role}"\n'
             f'sha256 = "{hash_token(token)}"\n')
    try:
        descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        with os.fdopen(descriptor, "a") as f:
            f.write(entry)
    except OSError as error:
        raise FieldrigError(f"{path}: cannot write tokens file: {error.strerror}") from None
    TokenStore.load(path)
    print(token)
    return 0
