"""The labelling web page: one small HTML page and a JSON API over a :class:`QueryStore`, for a phone or a desktop.

The RLHF loop queues pairs in the run's SQLite store and goes on training; people open the page (several at a
time if they like), watch the two constructions and answer. The server keeps no state that matters: every
answer is in the store, committed before the 200, so the server and the loop may restart at any time.

    GET  /                          the page
    GET  /api/next[?labeller=...]   the oldest pending pair (204 when nothing is pending)
    GET  /api/progress              answered / pending / this round
    POST /api/answer                {"query_id": 3, "answer": "top"|"same"|"bottom"|"not_sure", "labeller": "..."}
    GET  /media/{id}/{top|bottom}.gif   an episode's animation, drawn on first request and cached on disk

When a token is set, every request must carry it, as ``?token=...`` or an ``X-Token`` header.
"""

from __future__ import annotations

import contextlib
import dataclasses
import ipaddress
import json
import logging
import os
import secrets
import socket
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable

import uvicorn
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, JSONResponse, Response
from starlette.routing import Route

from bridge.feedback.store import ANSWERS, AlreadyAnswered, Query, QueryStore
from bridge.sim.episode import Episode

log = logging.getLogger(__name__)

PAGE = Path(__file__).with_name("static") / "index.html"
SIDES = ("top", "bottom")  # the page's names for a query's first and second episode
GIF_SETTINGS = {"fps": 1.5, "hold_last": 3.0, "dpi": 100}  # 640 × 360 frames: sharp enough at phone width
MAX_BODY_BYTES = 16_384  # an answer is about 80 bytes; anything much larger is not one
MAX_LABELLER_CHARS = 100
SQLITE_MAX_ID = 2**63 - 1  # larger ids cannot be stored, so no such query exists
CLAIM_SECONDS = 120.0  # a pair shown to one labeller is offered to others only after this long
MIN_PUBLIC_TOKEN_CHARS = 16
NO_STORE = {"Cache-Control": "no-store"}
PAGE_HEADERS = {
    # The page needs nothing from elsewhere; no Referer, so the token in its URL never leaks.
    "Content-Security-Policy": "default-src 'none'; img-src 'self'; style-src 'unsafe-inline'; "
                               "script-src 'unsafe-inline'; connect-src 'self'; base-uri 'none'; form-action 'none'",
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
}


# ---------------------------------------------------------------------------------------------- the app
def make_app(
    store: QueryStore,
    *,
    token: str | None,
    show_outcome: bool,
    media_dir: Path,
    show_gap: bool = True,
    prefetch: bool = True,
) -> Starlette:
    """The labelling app over ``store``.

    Args:
        store: the run's query queue.
        token: the access token every request must carry; ``None`` for none (loopback use only).
        show_outcome: tell the labeller whether each construction succeeded (banner and caption).
        media_dir: where the animations are cached.
        show_gap: tell the labeller the gap's size (caption and the picture's dimension label).
        prefetch: draw the next pending pair's animations in the background while the current one is shown.

    Returns:
        The Starlette application.
    """
    gifs = GifCache(Path(media_dir), show_outcome=show_outcome, show_gap=show_gap)
    claims = _Claims()
    page = PAGE.read_text(encoding="utf-8")

    def progress() -> dict:
        return _progress(store)

    async def index(request: Request) -> Response:
        return HTMLResponse(page, headers={**NO_STORE, **PAGE_HEADERS})

    async def api_next(request: Request) -> Response:
        labeller = request.query_params.get("labeller", "")[:MAX_LABELLER_CHARS]
        query = await run_in_threadpool(claims.next_for, store, labeller)
        if query is None:
            return Response(status_code=204, headers=NO_STORE)
        if prefetch:
            gifs.prefetch(store, query)
        body = {"query": _describe(query, show_outcome, show_gap), "progress": await run_in_threadpool(progress)}
        return JSONResponse(body, headers=NO_STORE)

    async def api_progress(request: Request) -> Response:
        return JSONResponse(await run_in_threadpool(progress), headers=NO_STORE)

    async def api_answer(request: Request) -> Response:
        query_id, answer, labeller = _parse_answer(await _read_body(request))
        try:
            query = await run_in_threadpool(store.answer, query_id, answer, labeller)
        except KeyError:
            raise HTTPException(404, f"no query {query_id} in this run") from None
        except AlreadyAnswered:
            existing = await run_in_threadpool(store.get, query_id)
            return _error(409, f"query {query_id} was already answered {existing.answer!r} (by someone else or "
                               f"an earlier tap); it keeps that answer. Move on to the next pair.",
                          answer=existing.answer)
        body = {"query_id": query.id, "answer": query.answer, "labeller": query.labeller,
                "progress": await run_in_threadpool(progress)}
        return JSONResponse(body, headers=NO_STORE)

    async def media(request: Request) -> Response:
        side = request.path_params["side"]
        query_id = request.path_params["query_id"]
        if side not in SIDES:
            raise HTTPException(404, f"no animation {side!r}; a query has {' and '.join(SIDES)}")
        query = await run_in_threadpool(store.get, query_id) if query_id <= SQLITE_MAX_ID else None
        if query is None:
            raise HTTPException(404, f"no query {query_id} in this run")
        path = await run_in_threadpool(gifs.path, query, side)
        # The animation of a stored episode never changes: let the browser keep it.
        return FileResponse(path, media_type="image/gif", headers={"Cache-Control": "private, max-age=86400"})

    routes = [
        Route("/", index, methods=["GET"]),
        Route("/api/next", api_next, methods=["GET"]),
        Route("/api/progress", api_progress, methods=["GET"]),
        Route("/api/answer", api_answer, methods=["POST"]),
        Route("/media/{query_id:int}/{side}.gif", media, methods=["GET"]),
    ]

    @contextlib.asynccontextmanager
    async def lifespan(app):
        yield
        gifs.close()

    app = Starlette(routes=routes, exception_handlers={HTTPException: _http_error, Exception: _server_error},
                    lifespan=lifespan)
    app.add_middleware(TokenGate, token=token)
    app.state.gifs = gifs
    return app


def _progress(store: QueryStore) -> dict:
    """The store's counts, with the latest round's."""
    latest = store.latest_round()
    counts = store.counts(latest)
    return {"round": latest, **counts}


def _describe(query: Query, show_outcome: bool, show_gap: bool) -> dict:
    """What the page shows of a query: ids, animations, and the gap and outcome if configured."""

    def side(name: str, episode: Episode) -> dict:
        outcome = None
        if show_outcome:
            outcome = "success" if episode.success else f"failed: {episode.failure_reason or 'unfinished'}"
        return {"url": f"/media/{query.id}/{name}.gif", "gap": episode.gap if show_gap else None,
                "outcome": outcome, "actions": len(episode)}

    return {"id": query.id, "round": query.round, "top": side("top", query.first),
            "bottom": side("bottom", query.second)}


# ---------------------------------------------------------------------------------------------- requests
async def _read_body(request: Request) -> dict:
    """The request's JSON object, or a 400/413 that says what is wrong with it."""
    too_large = HTTPException(413, f"the body is larger than {MAX_BODY_BYTES} bytes; an answer is a small JSON object")
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > MAX_BODY_BYTES:
        raise too_large
    raw = b""
    async for chunk in request.stream():
        raw += chunk
        if len(raw) > MAX_BODY_BYTES:
            raise too_large
    try:
        body = json.loads(raw)
    except (ValueError, RecursionError) as err:  # bad JSON or UTF-8, a 5000-digit number, [[[[…]]]]
        raise HTTPException(400, f"the body is not valid JSON ({err}); send "
                                 '{"query_id": <int>, "answer": "top"|"same"|"bottom"|"not_sure"}') from None
    if not isinstance(body, dict):
        raise HTTPException(400, f"the body must be a JSON object, got {type(body).__name__}")
    return body


def _parse_answer(body: dict) -> tuple[int, str, str]:
    """``(query_id, answer, labeller)`` from an answer's body, or a 404/422 naming the bad field."""
    query_id, answer, labeller = body.get("query_id"), body.get("answer"), body.get("labeller", "")
    if isinstance(query_id, bool) or not isinstance(query_id, int):
        raise HTTPException(422, f"query_id must be an integer, got {query_id!r}")
    if not 1 <= query_id <= SQLITE_MAX_ID:
        raise HTTPException(404, f"no query {query_id} in this run")
    if not isinstance(answer, str) or answer not in ANSWERS:
        raise HTTPException(422, f"answer must be one of {', '.join(ANSWERS)}; got {answer!r}")
    if labeller is None:
        labeller = ""
    if not isinstance(labeller, str) or len(labeller) > MAX_LABELLER_CHARS or not _is_text(labeller):
        raise HTTPException(422, f"labeller must be a UTF-8 string of at most {MAX_LABELLER_CHARS} characters")
    unknown = sorted(set(body) - {"query_id", "answer", "labeller"})
    if unknown:
        raise HTTPException(422, f"unknown field(s) {', '.join(unknown)}; allowed: query_id, answer, labeller")
    return query_id, answer, labeller


def _is_text(value: str) -> bool:
    """Whether ``value`` can be stored as UTF-8 (JSON lets a lone surrogate such as ``"\\udcff"`` through)."""
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _error(status: int, message: str, **extra) -> JSONResponse:
    return JSONResponse({"error": message, "status": status, **extra}, status_code=status, headers=NO_STORE)


async def _http_error(request: Request, exc: HTTPException) -> Response:
    return _error(exc.status_code, exc.detail, **({"path": request.url.path} if exc.status_code == 404 else {}))


async def _server_error(request: Request, exc: Exception) -> Response:
    # Whatever went wrong stays in the server's log; the client gets a message, never a stack trace.
    log.error("error serving %s %s", request.method, request.url.path, exc_info=exc)
    return _error(500, "the server could not handle this request; the error is in its log")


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
            response = _error(401, "an access token is required: open the full URL printed by launch/label.py "
                                   "(it ends in ?token=...), or send an X-Token header")
        elif not secrets.compare_digest(given.encode(), self.token):
            response = _error(403, "wrong access token: use the URL printed when this server started")
        else:
            return await self.app(scope, receive, send)
        await response(scope, receive, send)


class _Claims:
    """Which pending pair is on whose screen, so that several labellers are offered different pairs.

    Only a courtesy, held in memory: the store's one-answer rule is what keeps answers consistent, and a
    pair shown to someone who walked away is offered again after :data:`CLAIM_SECONDS`.
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._shown: dict[int, tuple[str, float]] = {}  # query id → (labeller, when)

    def next_for(self, store: QueryStore, labeller: str) -> Query | None:
        """The oldest pending query not on another labeller's screen (else the oldest pending)."""
        first = query = store.next_pending()
        if not labeller:
            return first
        with self._lock:
            now = time.monotonic()
            self._shown = {i: c for i, c in self._shown.items() if now - c[1] < CLAIM_SECONDS}
            while query is not None and self._shown.get(query.id, (labeller, 0))[0] != labeller:
                query = store.next_pending(after=query.id)
                if query is not None and query.id <= first.id:  # wrapped round: everything is claimed
                    query = first
                    break
            if query is not None:
                self._shown[query.id] = (labeller, now)
        return query


# ---------------------------------------------------------------------------------------------- media
class GifCache:
    """The animations of queried episodes, drawn on first request (or prefetched) and kept in ``folder``.

    Args:
        folder: the cache folder (created if missing).
        show_outcome, show_gap: passed to :func:`~bridge.sim.render.render_episode`; part of the file name,
            so that a server started with other settings never serves a stale picture.
    """

    def __init__(self, folder: Path, *, show_outcome: bool, show_gap: bool):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.settings = {**GIF_SETTINGS, "show_outcome": show_outcome, "show_gap": show_gap}
        self._variant = f"o{int(show_outcome)}g{int(show_gap)}"
        self._render_lock = threading.Lock()  # matplotlib's font cache is not thread-safe: one drawing at a time
        self._prefetcher = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gif-prefetch")
        self._prefetched: set[int] = set()

    def path(self, query: Query, side: str) -> Path:
        """The GIF of ``query``'s ``side`` ("top" or "bottom"), drawn now if not cached yet."""
        path = self.folder / f"{query.id}-{side}-{self._variant}.gif"
        if path.exists():
            return path
        with self._render_lock:
            if not path.exists():  # another request may have drawn it while this one waited
                from bridge.sim.render import render_episode  # matplotlib: only when something is drawn

                episode = query.first if side == "top" else query.second
                partial = path.with_name(f".{path.stem}.{os.getpid()}.{threading.get_ident()}.gif")
                render_episode(episode.replay(), partial, **self.settings)
                os.replace(partial, path)  # atomic: a reader sees the whole GIF or none
        return path

    def prefetch(self, store: QueryStore, shown: Query) -> None:
        """Draw, in the background, ``shown``'s animations and those of the pending pair after it."""
        if shown.id not in self._prefetched:
            self._prefetched.add(shown.id)
            self._prefetcher.submit(self._draw_quietly, shown, store)

    def _draw_quietly(self, shown: Query, store: QueryStore) -> None:
        try:
            for query in (shown, store.next_pending(after=shown.id)):
                if query is not None:
                    for side in SIDES:
                        self.path(query, side)
        except Exception:  # a prefetch is only an optimisation; the request that needs the picture reports it
            log.warning("prefetching the animations of query %d failed", shown.id, exc_info=True)

    def close(self) -> None:
        """Stop prefetching: drop what is queued and wait for the drawing in progress (a second at most)."""
        self._prefetcher.shutdown(wait=True, cancel_futures=True)


# ---------------------------------------------------------------------------------------------- serving
@dataclasses.dataclass
class _Prepared:
    server: uvicorn.Server
    sock: socket.socket
    store: QueryStore
    url: str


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


def _prepare(store_path, host, port, token, show_outcome, show_gap, media_dir, prefetch) -> _Prepared:
    token = access_token(host, token)
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # proto=IPPROTO_TCP, not 0: asyncio sets TCP_NODELAY only on such sockets, and without it every response
    # waits ~40 ms for a delayed ACK (Nagle).
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    store = QueryStore(Path(store_path))
    media_dir = Path(media_dir) if media_dir is not None else Path(store_path).parent / "media"
    app = make_app(store, token=token, show_outcome=show_outcome, media_dir=media_dir, show_gap=show_gap,
                   prefetch=prefetch)
    # No access log: it would write the token of every URL into the terminal.
    config = uvicorn.Config(app, log_level="warning", access_log=False, timeout_graceful_shutdown=3)
    shown_host = socket.gethostname() if host in ("0.0.0.0", "::") else host
    shown_host = f"[{shown_host}]" if ":" in shown_host else shown_host
    url = f"http://{shown_host}:{sock.getsockname()[1]}/" + (f"?token={token}" if token else "")
    return _Prepared(uvicorn.Server(config), sock, store, url)


def serve_in_background(
    store_path: str | Path,
    *,
    host: str = "127.0.0.1",
    port: int = 0,
    token: str | None = None,
    show_outcome: bool = False,
    show_gap: bool = True,
    media_dir: str | Path | None = None,
    prefetch: bool = True,
) -> tuple[str, Callable[[], None]]:
    """Serve the labelling page for the store at ``store_path`` from a daemon thread.

    Args:
        store_path: the run's ``queries.sqlite`` (created if missing).
        host: the address to listen on; anything but loopback needs (and gets) an access token.
        port: the port; 0 picks a free one.
        token: the access token; ``None`` means none on loopback and a random one elsewhere.
        show_outcome, show_gap, prefetch: as in :func:`make_app`.
        media_dir: the animation cache; default ``<store folder>/media``.

    Returns:
        ``(url, stop)``: the page's URL, with ``?token=...`` when there is a token, and a function that
        stops the server and closes the store (calling it again does nothing).

    Raises:
        ValueError: for a public host with a short token. OSError: if the port cannot be bound.
        RuntimeError: if the server does not start within 10 s.
    """
    prepared = _prepare(store_path, host, port, token, show_outcome, show_gap, media_dir, prefetch)
    server = prepared.server
    thread = threading.Thread(target=server.run, kwargs={"sockets": [prepared.sock]}, daemon=True,
                              name=f"feedback-server-{prepared.sock.getsockname()[1]}")
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.01)
    stopped = threading.Event()

    def stop() -> None:
        if stopped.is_set():
            return
        stopped.set()
        server.should_exit = True
        thread.join(timeout=10)
        prepared.sock.close()
        prepared.store.close()

    if not server.started:
        stop()
        raise RuntimeError(f"the feedback server on {host}:{port} did not start")
    return prepared.url, stop


def serve(
    store_path: str | Path,
    *,
    host: str = "127.0.0.1",
    port: int = 8000,
    token: str | None = None,
    show_outcome: bool = False,
    show_gap: bool = True,
    media_dir: str | Path | None = None,
    announce: Callable[[str], None] = print,
) -> None:
    """Serve the labelling page in this thread until Ctrl-C; arguments as in :func:`serve_in_background`.

    Args:
        announce: called once with the page's URL (with its token) when the server is about to start.
    """
    prepared = _prepare(store_path, host, port, token, show_outcome, show_gap, media_dir, prefetch=True)
    announce(prepared.url)
    try:
        prepared.server.run(sockets=[prepared.sock])
    except KeyboardInterrupt:  # uvicorn has shut down cleanly and passes the Ctrl-C on
        pass
    finally:
        prepared.sock.close()
        prepared.store.close()
