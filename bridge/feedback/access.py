"""Who may use the labelling page: the address it answers to, other web pages, and access tokens.

Three rules, checked in this order by :class:`AccessGate` before any route runs:

1. **Host.** A request must name the address the server was started on (DNS rebinding: a hostile page whose
   own name resolves to 127.0.0.1 sends its own name in ``Host``). Accepted: the bound port, with a name from
   :func:`server_address`, or the IP address the connection arrived at (an IP literal cannot be rebound).
2. **Same origin.** A browser lets any page it has open send a ``text/plain`` or form POST to any address
   without asking (no CORS preflight), so a state-changing request must be ``application/json`` and come from
   the page's own origin: ``Origin`` equal to ``http://<Host>``, or, without ``Origin``, ``Sec-Fetch-Site:
   same-origin``. A request with neither is refused too, so a script (or curl) must send
   ``Origin: http://<host>:<port>`` like a browser; no exception is made for a token, so that one rule covers
   every client. Reads of ``/api/*`` and ``/media/*`` (queued episodes, claims) are refused when the browser
   says another page asked for them (``Sec-Fetch-Site: cross-site`` or ``same-site``, or a foreign ``Origin``);
   the page itself (``GET /``) holds no data, so other pages may link to it.
3. **Token.** When the server has one, every request carries it as ``?token=...`` or an ``X-Token`` header.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import secrets
import socket

from starlette.requests import Request

from bridge.feedback.errors import error_response

MIN_PUBLIC_TOKEN_CHARS = 16
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
WILDCARDS = ("0.0.0.0", "::", "")
SAFE_METHODS = ("GET", "HEAD")
# Added to every reply: browsers that honour it refuse to hand our JSON or GIFs to another page's <img>/<script>.
SAME_ORIGIN_ONLY = [(b"cross-origin-resource-policy", b"same-origin")]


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


@dataclasses.dataclass(frozen=True)
class ServerAddress:
    """The address a server was started on, as requests may name it in their ``Host`` header.

    Attributes:
        port: the port it listens on.
        names: the host names accepted (lower case, IPv6 literals in brackets), besides the IP address each
            connection arrived at.
    """

    port: int
    names: frozenset[str]

    def accepts(self, host_header: str | None, local_ip: str | None) -> bool:
        """Whether a request with this ``Host``, on a connection that arrived at ``local_ip``, is for us."""
        parsed = split_host(host_header or "")
        if parsed is None or parsed[1] != self.port:
            return False
        name = parsed[0]
        return name in self.names or (local_ip is not None and _same_ip(name, local_ip))

    def describe(self) -> str:
        """The accepted addresses, for an error message."""
        return ", ".join(f"{name}:{self.port}" for name in sorted(self.names))


def server_address(host: str, port: int) -> ServerAddress:
    """The names a server bound to ``host``:``port`` answers to.

    Loopback: 127.0.0.1, localhost and [::1] (and the bound address). A wildcard (0.0.0.0, ::): this machine's
    host name, as in the printed URL, and ``<host name>.local``, the name phones on a LAN find it by (mDNS);
    a phone that uses the machine's IP address is accepted because that is the address its connection
    arrives at. Any other host: that name or address.
    """
    names = set()
    if host not in WILDCARDS:
        names.add(_bracketed(host.lower()))
    if is_loopback(host):
        names.update(LOOPBACK_NAMES)
    elif host in WILDCARDS:
        machine = socket.gethostname().lower()
        names.update({"localhost", machine, f"{machine}.local"})
    return ServerAddress(port, frozenset(names))


def split_host(value: str) -> tuple[str, int] | None:
    """``(name, port)`` from a ``Host`` header (lower case, IPv6 in brackets; port 80 if absent), or ``None``."""
    value = value.strip().lower()
    if value.startswith("["):
        end = value.find("]")
        name, rest = (value[:end + 1], value[end + 1:]) if end > 0 else ("", "")
    else:
        name, colon, port = value.partition(":")
        rest = colon + port
    if rest and not rest.startswith(":"):
        return None
    port = rest[1:] if rest else "80"
    if not name or name == "[]" or not port.isdigit() or len(port) > 5:
        return None
    return name, int(port)


def _bracketed(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def _same_ip(name: str, ip: str) -> bool:
    try:
        return ipaddress.ip_address(name.strip("[]")) == ipaddress.ip_address(ip)
    except ValueError:  # a name, not an address
        return False


class AccessGate:
    """ASGI middleware: refuse, before routing, every request that breaks a rule of this module's docstring.

    Args:
        app: the application it guards.
        address: where the server listens (see :func:`server_address`).
        token: the access token; ``None`` for none.
    """

    def __init__(self, app, *, address: ServerAddress, token: str | None):
        self.app = app
        self.address = address
        self.token = None if token is None else token.encode()

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def send_same_origin_only(message):
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), *SAME_ORIGIN_ONLY]}
            await send(message)

        request = Request(scope)
        refusal = self._wrong_host(request) or self._other_site(request) or self._without_token(request)
        if refusal is None:
            return await self.app(scope, receive, send_same_origin_only)
        await error_response(*refusal)(scope, receive, send_same_origin_only)

    def _wrong_host(self, request: Request) -> tuple[int, str] | None:
        host = request.headers.get("host")
        server = request.scope.get("server")  # (address, port) the connection arrived at; None in some tests
        local_ip = server[0] if server else None
        if self.address.accepts(host, local_ip):
            return None
        return 403, (f"this server answers only to the address it was started on ({self.address.describe()}, "
                     f"or this machine's IP address); the request was addressed to {host!r}. Open the URL printed "
                     "when the server started (a web page under another name is refused: DNS rebinding)")

    def _other_site(self, request: Request) -> tuple[int, str] | None:
        method, path = request.method, request.url.path
        if method in SAFE_METHODS and path == "/":
            return None
        own = f"http://{request.headers['host'].strip().lower()}"  # the Host header was checked above
        origin, site = request.headers.get("origin"), request.headers.get("sec-fetch-site")
        if origin is not None and origin.strip().lower() != own:
            return 403, (f"requests from other web pages are refused: this one came from {origin!r}, not from the "
                         f"labelling page at {own}")
        if site is not None and site not in ("same-origin", "none"):
            return 403, f"requests from other web pages are refused (the browser sent Sec-Fetch-Site: {site})"
        if method in SAFE_METHODS:
            return None
        if origin is None and site != "same-origin":
            return 403, (f"a {method} must come from the labelling page: send the header Origin: {own} with it, "
                         "as a browser does")
        media_type = request.headers.get("content-type", "").partition(";")[0].strip().lower()
        if media_type != "application/json":
            return 403, (f"a {method} must be sent as Content-Type: application/json (got "
                         f"{media_type or 'none'!r}): any web page can send other types without the browser "
                         "asking this server first")
        return None

    def _without_token(self, request: Request) -> tuple[int, str] | None:
        if self.token is None:
            return None
        given = request.query_params.get("token") or request.headers.get("x-token")
        if not given:
            return 401, ("an access token is required: open the full URL printed by launch/label.py (it ends in "
                         "?token=...), or send an X-Token header")
        if not secrets.compare_digest(given.encode(), self.token):
            return 403, "wrong access token: use the URL printed when this server started"
        return None
