"""The animations of queried episodes: GIFs drawn on first request (or prefetched) and cached on disk.

The drawing happens in a separate process (:mod:`~bridge.feedback.drawing`); a request for a picture that is
not on disk yet waits for it without holding a thread, and the page shows "drawing…" meanwhile.
"""

from __future__ import annotations

import asyncio
import logging
from concurrent.futures import Future
from pathlib import Path

from bridge.feedback.drawing import DrawingProcess
from bridge.feedback.store import Query, QueryStore

log = logging.getLogger(__name__)

SIDES = ("top", "bottom")  # the page's names for a query's first and second episode
GIF_SETTINGS = {"fps": 1.5, "hold_last": 3.0, "dpi": 100}  # 640 × 360 frames: sharp enough at phone width
# Prefetching more than two pairs ahead buys a person nothing (drawing a pair takes about a second, looking at
# one longer), and a scripted labeller faster than the drawing would only grow the queue.
PREFETCH_QUEUE = 4
WAIT_SECONDS = 60.0  # a request waits this long for its picture before asking the page to come back


class StillDrawing(Exception):
    """The picture is not drawn yet (the drawing queue is long); ask again later."""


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
        self._drawing = DrawingProcess()

    def file(self, query: Query, side: str) -> Path:
        """Where the GIF of ``query``'s ``side`` ("top" or "bottom") is cached (drawn or not)."""
        return self.folder / f"{query.id}-{side}-{self._variant}.gif"

    def draw(self, query: Query, side: str, *, urgent: bool) -> Future:
        """The GIF of ``query``'s ``side``: a future of its path, done at once if it is cached.

        Args:
            query, side: which picture.
            urgent: someone is waiting for it: draw it before any prefetched picture.
        """
        path = self.file(query, side)
        if path.exists():
            done: Future = Future()
            done.set_result(path)
            return done
        episode = query.first if side == "top" else query.second
        return self._drawing.submit(path, episode, self.settings, urgent=urgent)

    async def ready(self, query: Query, side: str) -> Path:
        """The path of the GIF of ``query``'s ``side``, once it is on disk.

        Raises:
            StillDrawing: if it is not drawn within :data:`WAIT_SECONDS`.
            RuntimeError: if the drawing failed.
        """
        future = self.draw(query, side, urgent=True)
        if future.done():
            return future.result()
        try:
            # shield: a request that gives up (or a client that leaves) must not cancel a drawing others share
            return await asyncio.wait_for(asyncio.shield(asyncio.wrap_future(future)), WAIT_SECONDS)
        except asyncio.TimeoutError:
            raise StillDrawing(f"the animation of query {query.id} is still being drawn") from None

    def prefetch(self, store: QueryStore, shown: Query) -> None:
        """Queue the drawing of ``shown``'s animations and those of the pending pair after it."""
        if self._drawing.queued() >= PREFETCH_QUEUE:
            return
        try:
            for query in (shown, store.next_pending(after=shown.id)):
                if query is not None:
                    for side in SIDES:
                        self.draw(query, side, urgent=False).add_done_callback(_report_failure)
        except RuntimeError:  # closed meanwhile: the server is stopping
            log.debug("prefetch after close ignored", exc_info=True)

    def wait_idle(self, timeout: float = 60.0) -> bool:
        """Wait until every queued drawing is done; ``False`` if ``timeout`` seconds passed first."""
        return self._drawing.wait_idle(timeout)

    def close(self) -> None:
        """Stop drawing: drop what is queued, wait for the drawing in progress (a second at most), end the process."""
        self._drawing.close()


def _report_failure(future: Future) -> None:
    # A prefetch is only an optimisation: nobody waits for it, so its failure is logged here; the request
    # that needs the picture then draws it again and reports its own failure.
    if not future.cancelled() and future.exception() is not None:
        log.warning("prefetching an animation failed: %s", future.exception())
