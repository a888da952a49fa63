"""Dependencies shared by the routers: the rig, the tokens, who is asking."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from fieldrig.live.rig import LiveRig
from fieldrig.service.auth import Principal, Role, TokenStore
from fieldrig.service.view import RigView

bearer = HTTPBearer(auto_error=False, description="Token from the daemon's tokens file")


def get_rig(request: Request) -> LiveRig:
    return request.app.state.rig


def get_tokens(request: Request) -> TokenStore | None:
    return request.app.state.tokens


def _unauthorized(detail: str) -> HTTPException:
    return HTTPException(status.HTTP_401_UNAUTHORIZED, detail=detail,
                         headers={"WWW-Authenticate": "Bearer"})


def get_principal(credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
                  tokens: Annotated[TokenStore | None, Depends(get_tokens)]) -> Principal:
    if credentials is None:
        raise _unauthorized("missing bearer token: send 'Authorization: Bearer <token>'")
    if tokens is None:
        raise _unauthorized("the daemon has no tokens file configured; no token is valid")
    principal = tokens.identify(credentials.credentials)
    if principal is None:
        raise _unauthorized("unknown bearer token")
    return principal


def require(role: Role) -> Callable[[Principal], Principal]:
    def check(principal: Annotated[Principal, Depends(get_principal)]) -> Principal:
        if not principal.has(role):
            raise HTTPException(status.HTTP_403_FORBIDDEN,
                                detail=f"role {role!r} required; token {principal.name!r} "
                                       f"has role {principal.role!r}")
        return principal

    return check


RigDep = Annotated[LiveRig, Depends(get_rig)]
"""The whole rig: the control router's."""
RigViewDep = Annotated[RigView, Depends(get_rig)]
"""The rig as the viewer-facing routers may read it (fieldrig.service.view)."""
Viewer = Annotated[Principal, Depends(require("viewer"))]
Operator = Annotated[Principal, Depends(require("operator"))]
