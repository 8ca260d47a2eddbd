"""The labelling web page: one small HTML page and a JSON API over a :class:`QueryStore`, for a phone or a desktop.

The RLHF loop queues pairs in the run's SQLite store and goes on training; people open the page (several at a
time if they like), watch the two constructions and answer. The server keeps no state that matters: every
answer is in the store, committed before the 200, so the server and the loop may restart at any time.

    GET  /                          the page
    GET  /api/next[?labeller=...]   the oldest pending pair (204 when nothing is pending)
    GET  /api/progress              answered / pending / this round
    POST /api/answer                {"query_id": 3, "answer": "top"|"same"|"bottom"|"not_sure", "labeller": "..."}
    GET  /media/{id}/{top|bottom}.gif   an episode's animation, drawn on first request (by a separate process)
                                        and cached on disk; a 503 with Retry-After if not drawn within a minute

Every request must name the address the server was started on, and every request but ``GET /`` must come from
the page itself (a POST as ``application/json``, with the page's ``Origin``); when a token is set, every
request carries it too, as ``?token=...`` or an ``X-Token`` header (:mod:`~bridge.feedback.access`).

This module holds the routes; the neighbouring modules hold the rest: :mod:`~bridge.feedback.server` (serving),
:mod:`~bridge.feedback.access` (address, origin, token), :mod:`~bridge.feedback.media` (the GIF cache;
:mod:`~bridge.feedback.drawing` draws it in another process),
:mod:`~bridge.feedback.parsing` (request bodies), :mod:`~bridge.feedback.claims` (who sees which pair).
"""

from __future__ import annotations

import contextlib
from pathlib import Path

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, JSONResponse, Response
from starlette.routing import Route

from bridge.feedback.access import AccessGate, access_token, is_loopback, server_address
from bridge.feedback.claims import Claims
from bridge.feedback.errors import NO_STORE, error_response, http_error, server_error
from bridge.feedback.media import SIDES, GifCache, StillDrawing
from bridge.feedback.parsing import SQLITE_MAX_ID, parse_answer, parse_labeller, read_body
from bridge.feedback.store import AlreadyAnswered, Query, QueryStore
from bridge.sim.episode import Episode

__all__ = ["make_app", "access_token", "is_loopback"]

PAGE = Path(__file__).with_name("static") / "index.html"
PAGE_HEADERS = {
    # The page needs nothing from elsewhere (its pictures are fetched, then shown as blob: URLs); no Referer,
    # so the token in its URL never leaks; no other page may frame it, and so trick a labeller into clicking.
    "Content-Security-Policy": "default-src 'none'; img-src 'self' blob:; style-src 'unsafe-inline'; "
                               "script-src 'unsafe-inline'; connect-src 'self'; base-uri 'none'; "
                               "form-action 'none'; frame-ancestors 'none'",
    "Referrer-Policy": "no-referrer",
    "X-Frame-Options": "DENY",
    "X-Content-Type-Options": "nosniff",
}


def make_app(
    store: QueryStore,
    *,
    token: str | None,
    show_outcome: bool,
    media_dir: Path,
    host: str,
    port: int,
    show_gap: bool = True,
    prefetch: bool = True,
) -> Starlette:
    """The labelling app over ``store``.

    Args:
        store: the run's query queue.
        token: the access token every request must carry; ``None`` for none (loopback use only).
        show_outcome: tell the labeller whether each construction succeeded (banner and caption).
        media_dir: where the animations are cached.
        host, port: the address the server listens on; requests that name another are refused (DNS rebinding).
        show_gap: tell the labeller the gap's size (caption and the picture's dimension label).
        prefetch: draw the next pending pair's animations in the background while the current one is shown.

    Returns:
        The Starlette application.
    """
    gifs = GifCache(Path(media_dir), show_outcome=show_outcome, show_gap=show_gap)
    claims = Claims()
    page = PAGE.read_text(encoding="utf-8")

    # Each route makes one trip to a worker thread (SQLite blocks; an answer waits for its fsync): when the
    # server runs inside the training process, every trip and every thread switch is CPU taken from it.
    def next_pair(labeller: str) -> Response:
        query = claims.next_for(store, labeller)
        if query is None:
            return Response(status_code=204, headers=NO_STORE)
        if prefetch:
            gifs.prefetch(store, query)
        body = {"query": _describe(query, show_outcome, show_gap), "progress": _progress(store)}
        return JSONResponse(body, headers=NO_STORE)

    def record(query_id: int, answer: str, labeller: str) -> Response:
        try:
            query = store.answer(query_id, answer, labeller)
        except KeyError:
            raise HTTPException(404, f"no query {query_id} in this run") from None
        except AlreadyAnswered:
            existing = store.get(query_id)
            return error_response(409, f"query {query_id} was already answered {existing.answer!r} (by someone "
                                       f"else or an earlier tap); it keeps that answer. Move on to the next pair.",
                                  answer=existing.answer)
        if query.labeller != labeller:  # the same answer, given earlier by someone else: theirs, not this one
            return error_response(409, f"query {query_id} was already answered {query.answer!r} by another "
                                       "labeller; yours agrees and is not recorded twice. Move on to the next pair.",
                                  answer=query.answer)
        body = {"query_id": query.id, "answer": query.answer, "labeller": query.labeller,
                "progress": _progress(store)}
        return JSONResponse(body, headers=NO_STORE)

    async def index(request: Request) -> Response:
        return HTMLResponse(page, headers={**NO_STORE, **PAGE_HEADERS})

    async def api_next(request: Request) -> Response:
        return await run_in_threadpool(next_pair, parse_labeller(request.query_params.get("labeller", "")))

    async def api_progress(request: Request) -> Response:
        return JSONResponse(await run_in_threadpool(_progress, store), headers=NO_STORE)

    async def api_answer(request: Request) -> Response:
        return await run_in_threadpool(record, *parse_answer(await read_body(request)))

    async def media(request: Request) -> Response:
        side = request.path_params["side"]
        query_id = request.path_params["query_id"]
        if side not in SIDES:
            raise HTTPException(404, f"no animation {side!r}; a query has {' and '.join(SIDES)}")
        query = await run_in_threadpool(store.get, query_id) if query_id <= SQLITE_MAX_ID else None
        if query is None:
            raise HTTPException(404, f"no query {query_id} in this run")
        try:
            path = await gifs.ready(query, side)
        except StillDrawing as err:
            return error_response(503, f"{err}; try again in a few seconds", headers={"Retry-After": "5"})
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

    app = Starlette(routes=routes, exception_handlers={HTTPException: http_error, Exception: server_error},
                    lifespan=lifespan)
    app.add_middleware(AccessGate, address=server_address(host, port), token=token)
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
