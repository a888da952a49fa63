"""Bearer tokens with roles, from a TOML tokens file (deploy/tokens.example.toml).

Each entry names a holder, a role (``viewer`` or ``operator``; an operator may
also view) and the SHA-256 of the token, so the file holds no secret. Tokens
are never logged: only the holder's name appears in logs and the audit log.
"""

from __future__ import annotations

import hashlib
import hmac
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from fieldrig.errors import FieldrigError

Role = Literal["viewer", "operator"]
ROLES_GRANTED: dict[str, set[str]] = {"viewer": {"viewer"}, "operator": {"viewer", "operator"}}


class TokensError(FieldrigError):
    """A tokens file that cannot be used; the message names the file and entry."""


class TokenEntry(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1)
    role: Role
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")


@dataclass(frozen=True)
class Principal:
    name: str
    role: Role

    def has(self, role: Role) -> bool:
        return role in ROLES_GRANTED[self.role]


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


class TokenStore:
    def __init__(self, entries: list[TokenEntry]) -> None:
        self._entries = entries

    @classmethod
    def load(cls, path: Path) -> TokenStore:
        try:
            data = tomllib.loads(path.read_text())
        except OSError as error:
            raise TokensError(f"{path}: cannot read tokens file: {error.strerror}") from None
        except tomllib.TOMLDecodeError as error:
            raise TokensError(f"{path}: not valid TOML: {error}") from None
        entries = []
        for i, raw in enumerate(data.get("token", [])):
            try:
                entries.append(TokenEntry.model_validate(raw))
            except ValidationError as error:
                where = raw.get("name", "?") if isinstance(raw, dict) else "?"
                problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in error.errors())
                raise TokensError(f"{path}: token[{i}] ({where!r}): {problems}") from None
        return cls(entries)

    def identify(self, token: str) -> Principal | None:
        digest = hash_token(token)
        for entry in self._entries:
            if hmac.compare_digest(entry.sha256, digest):
                return Principal(entry.name, entry.role)
        return None
