"""The animations of queried episodes: GIFs drawn on first request (or prefetched) and cached on disk."""

from __future__ import annotations

import logging
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from bridge.feedback.store import Query, QueryStore

log = logging.getLogger(__name__)

SIDES = ("top", "bottom")  # the page's names for a query's first and second episode
GIF_SETTINGS = {"fps": 1.5, "hold_last": 3.0, "dpi": 100}  # 640 × 360 frames: sharp enough at phone width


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
