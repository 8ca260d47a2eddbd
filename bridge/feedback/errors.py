"""The labelling server's error replies: one JSON shape, ``{"error": ..., "status": ...}``, never a stack trace."""

from __future__ import annotations

import logging

from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.responses import JSONResponse, Response

log = logging.getLogger(__name__)

NO_STORE = {"Cache-Control": "no-store"}


def error_response(status: int, message: str, *, headers: dict | None = None, **extra) -> JSONResponse:
    """A JSON error reply that no cache keeps.

    Args:
        status: the HTTP status.
        message: what was wrong, in words a labeller or a script's author can act on.
        headers: more response headers (e.g. ``Retry-After``).
        **extra: more fields for the body (e.g. the answer a query already has).
    """
    return JSONResponse({"error": message, "status": status, **extra}, status_code=status,
                        headers={**NO_STORE, **(headers or {})})


async def http_error(request: Request, exc: HTTPException) -> Response:
    """Starlette's handler for :class:`HTTPException`: its detail as the message (and the path of a 404)."""
    return error_response(exc.status_code, exc.detail, **({"path": request.url.path} if exc.status_code == 404 else {}))


async def server_error(request: Request, exc: Exception) -> Response:
    """Starlette's handler for anything else: a 500 whose details stay in the server's log."""
    # Whatever went wrong stays in the server's log; the client gets a message, never a stack trace.
    log.error("error serving %s %s", request.method, request.url.path, exc_info=exc)
    return error_response(500, "the server could not handle this request; the error is in its log")
