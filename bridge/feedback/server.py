"""Serving the labelling app: bind a socket, choose the token, run uvicorn in this thread or in the background."""

from __future__ import annotations

import dataclasses
import socket
import threading
import time
from pathlib import Path
from typing import Callable

import uvicorn

from bridge.feedback.access import access_token
from bridge.feedback.app import make_app
from bridge.feedback.store import QueryStore


@dataclasses.dataclass
class _Prepared:
    server: uvicorn.Server
    sock: socket.socket
    store: QueryStore
    url: str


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
    app = make_app(store, token=token, show_outcome=show_outcome, media_dir=media_dir, host=host,
                   port=sock.getsockname()[1], show_gap=show_gap, prefetch=prefetch)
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
        show_outcome, show_gap, prefetch: as in :func:`~bridge.feedback.app.make_app`.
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
