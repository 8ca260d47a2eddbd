"""Which pending pair is on whose screen, so that several labellers at once are offered different pairs."""

from __future__ import annotations

import threading
import time

from bridge.feedback.store import Query, QueryStore

CLAIM_SECONDS = 120.0  # a pair shown to one labeller is offered to others only after this long


class Claims:
    """The pairs shown to each labeller, held in memory.

    Only a courtesy: the store's one-answer rule is what keeps answers consistent, and a pair shown to
    someone who walked away is offered again after :data:`CLAIM_SECONDS`.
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
