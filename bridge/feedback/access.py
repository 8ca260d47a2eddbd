"""Who may use the labelling page: loopback addresses, access tokens, and the middleware that checks them."""

from __future__ import annotations

import ipaddress
import secrets

from starlette.requests import Request

from bridge.feedback.errors import error_response

MIN_PUBLIC_TOKEN_CHARS = 16


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def access_token(host: str, token: str | None) -> str | None:
    """The token to use on ``host``: ``token``, or a fresh random one where the host is not loopback.

    Raises:
        ValueError: for a missing or short token on a host reachable from the network.
    """
    if is_loopback(host):
        return token or None
    if token is None:
        return secrets.token_urlsafe(24)
    if len(token) < MIN_PUBLIC_TOKEN_CHARS:
        raise ValueError(f"host {host!r} is reachable from the network, so the server needs an access token of at "
                         f"least {MIN_PUBLIC_TOKEN_CHARS} characters; leave token unset to get a random one")
    return token


class TokenGate:
    """ASGI middleware: refuse every request without the token (401) or with a wrong one (403).

    Args:
        app: the application it guards.
        token: the access token; ``None`` lets everything through.
    """

    def __init__(self, app, token: str | None):
        self.app = app
        self.token = None if token is None else token.encode()

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or self.token is None:
            return await self.app(scope, receive, send)
        request = Request(scope)
        given = request.query_params.get("token") or request.headers.get("x-token")
        if not given:
            response = error_response(401, "an access token is required: open the full URL printed by "
                                           "launch/label.py (it ends in ?token=...), or send an X-Token header")
        elif not secrets.compare_digest(given.encode(), self.token):
            response = error_response(403, "wrong access token: use the URL printed when this server started")
        else:
            return await self.app(scope, receive, send)
        await response(scope, receive, send)
