"""Error replies: each a documented JSON body; no request body can make a 500.

A 422 names every problem of the request as FastAPI does, with the offending input
made JSON-safe (NaN, Infinity and lone surrogates are valid inputs of Python's JSON
parser, but cannot be written back into a reply). A 409 is a :class:`Refusal`.
"""

from __future__ import annotations

import math
from typing import Any

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel


class ErrorReply(BaseModel):
    """Why a request was not served (401, 403, 404)."""

    detail: str


class Refusal(BaseModel):
    """Why a request was refused (409)."""

    detail: str
    """Every reason, joined by '; '."""
    reasons: list[str]


class Refused(Exception):
    """Raised by a route to refuse with a 409 and every reason."""

    def __init__(self, reasons: list[str]) -> None:
        super().__init__("; ".join(reasons))
        self.reasons = reasons


AUTH_RESPONSES: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorReply, "description": "no bearer token, or one the daemon does not know"},
    403: {"model": ErrorReply, "description": "the token's role does not allow this"},
}
CONFLICT_RESPONSES: dict[int | str, dict[str, Any]] = {
    409: {"model": Refusal, "description": "refused, with every reason"},
}
NOT_FOUND_RESPONSES: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorReply, "description": "no such shot"},
}
BAD_BODY_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorReply, "description": "a body that cannot be parsed at all"},
}


def json_safe(value: Any) -> Any:
    """``value`` with what JSON cannot carry spelled out: non-finite floats as strings,
    lone surrogates escaped, anything else by its repr."""
    if isinstance(value, dict):
        return {str(json_safe(k)): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, str):
        return value.encode("utf-8", "backslashreplace").decode("utf-8")
    if value is None or isinstance(value, bool | int | float):
        return value
    return json_safe(repr(value))


async def _validation_error(request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, RequestValidationError)
    problems = [{key: json_safe(item[key]) for key in ("type", "loc", "msg", "input") if key in item}
                for item in error.errors()]
    return JSONResponse({"detail": problems}, status_code=status.HTTP_422_UNPROCESSABLE_CONTENT)


async def _refused(request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, Refused)
    reply = Refusal(detail="; ".join(error.reasons), reasons=error.reasons)
    return JSONResponse(reply.model_dump(), status_code=status.HTTP_409_CONFLICT)


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(Refused, _refused)
