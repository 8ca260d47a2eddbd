"""Feedback sources, the teachers: who labels a pair, synthetic (θ*, a person-like judge) or a person on the
labelling page (docs/algorithm.md#feedback-sources).

Contract: ``label(round, pairs, rng, last=False, should_stop=None) -> list[Comparison]``: the answers
available now (a skipped or "not sure" pair gets none; a human source may return answers to earlier rounds'
pairs too, and in the ``last`` round, whose fit is the final reward, waits for every answer it was asked);
``acknowledge(comparisons)`` once they are durably logged; ``pending()`` counts pairs still out. Adding a
source = one class here + one YAML in ``conf/feedback/``.
"""

from __future__ import annotations

import itertools
import logging
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from bridge.rlhf.preferences import Comparison, EpisodeBatch, now
from bridge.sim import THETA_STAR, TaskSettings, play_random_episode
from bridge.sim.distribution import draw_episode
from bridge.sim.episode import Episode

log = logging.getLogger(__name__)


class FeedbackSource:
    """Base class of feedback sources."""

    def label(self, round: int, pairs: Sequence[tuple[Episode, Episode]], rng: np.random.Generator,
              last: bool = False, should_stop: Callable[[], bool] | None = None) -> list[Comparison]:
        """The answers available now: to ``pairs``, asked in ``round``, and for a source whose answers come
        later, to earlier rounds' pairs.

        Args:
            last: ``round`` is the run's last, whose fit is the final reward: a source whose answers come later
                waits for every pair it was asked (or, given a limit, until it gives up).
            should_stop: asked while a source waits; True ends the wait (the loop then stops the run).
        """
        raise NotImplementedError

    def acknowledge(self, comparisons: Sequence[Comparison]) -> None:
        """Called once ``comparisons`` are in the durable preference log."""

    def pending(self) -> int:
        """Pairs asked but not answered yet."""
        return 0

    def close(self) -> None:
        """Release resources (servers, files)."""


class SyntheticTeacher(FeedbackSource):
    """Labels from the handcrafted θ*'s discounted return (the report's perfect teacher by default).

    Args:
        gamma: discount of the teacher's return (the report: 0.9, as the agent's).
        beta: Boltzmann rationality; ``None``: perfectly rational (hard labels, 0.5 on ties).
        myopic: weight ``myopic^(T−1−t)`` on step t (1: none; < 1 favours the last steps).
        mistake: probability of flipping a strict preference.
        skip_threshold: skip a pair when neither return exceeds this (``None``: never skip).
        equal_threshold: returns closer than this are labelled 0.5.
        theta: the teacher's reward (default θ*).
    """

    def __init__(self, gamma: float = 0.9, beta: float | None = None, myopic: float = 1.0, mistake: float = 0.0,
                 skip_threshold: float | None = None, equal_threshold: float = 0.0,
                 theta: Sequence[float] = THETA_STAR):
        if not 0.0 <= mistake <= 1.0:
            raise ValueError(f"feedback.mistake must be a probability in [0, 1], got {mistake}")
        if beta is not None and beta <= 0:
            raise ValueError(f"feedback.beta must be > 0 (or null for a perfectly rational teacher), got {beta}")
        if not 0.0 < myopic <= 1.0:
            raise ValueError(f"feedback.myopic must be in (0, 1], got {myopic}")
        if equal_threshold < 0:
            raise ValueError(f"feedback.equal_threshold must be ≥ 0, got {equal_threshold}")
        self.gamma, self.beta, self.myopic, self.mistake = gamma, beta, myopic, mistake
        self.skip_threshold, self.equal_threshold = skip_threshold, equal_threshold
        self.theta = np.asarray(theta, dtype=float)

    def value(self, episode: Episode) -> float:
        """The teacher's return of ``episode``."""
        rewards = episode.features @ self.theta
        t = np.arange(len(rewards))
        weights = self.gamma**t * self.myopic ** (len(rewards) - 1 - t)
        return float(rewards @ weights)

    def preference(self, first: Episode, second: Episode, rng: np.random.Generator) -> float | None:
        """μ for one pair, or ``None`` to skip it."""
        a, b = self.value(first), self.value(second)
        if self.skip_threshold is not None and max(a, b) < self.skip_threshold:
            return None
        if abs(a - b) <= self.equal_threshold + 1e-9:
            return 0.5
        if self.beta is None:
            label = 1.0 if a > b else 0.0
        else:
            label = float(rng.random() < 1.0 / (1.0 + np.exp(-self.beta * (a - b))))
        if self.mistake and rng.random() < self.mistake:
            label = 1.0 - label
        return label

    def label(self, round, pairs, rng, last=False, should_stop=None):
        out = []
        for i, (first, second) in enumerate(pairs):
            mu = self.preference(first, second, rng)
            if mu is not None:
                out.append(Comparison(round, i, first, second, mu, "synthetic", now()))
        return out


class PersonLikeTeacher(SyntheticTeacher):
    """Labels as a person judges two animations, with no access to the six features.

    A construction that stands and spans beats one that does not; among those that do not, the one that got
    further (the smaller remaining distance between the two sides) wins; among successes, fewer blocks wins;
    equal is equal. The judgement is a score, so that the noise options mean what they do for the θ* teacher:
    ``SUCCESS_SCORE − blocks`` for a success, ``−remaining distance`` (in edges) for anything else; ``beta``,
    ``mistake``, ``skip_threshold`` and ``equal_threshold`` act on it exactly as on a return.

    Args:
        beta, mistake, skip_threshold, equal_threshold: as :class:`SyntheticTeacher`.
    """

    SUCCESS_SCORE = 100.0  # above any failure's score (≤ 0) whatever the number of blocks (≤ 14 … 99)

    def __init__(self, beta: float | None = None, mistake: float = 0.0, skip_threshold: float | None = None,
                 equal_threshold: float = 0.0):
        super().__init__(beta=beta, mistake=mistake, skip_threshold=skip_threshold, equal_threshold=equal_threshold)

    def value(self, episode: Episode) -> float:
        """The person's score of ``episode``, from what the animation shows (it is replayed to see it)."""
        if episode.success:
            return self.SUCCESS_SCORE - len(episode)  # a success places a block at every action
        return -float(episode.replay().min_dist)

    def label(self, round, pairs, rng, last=False, should_stop=None):
        return [Comparison(c.round, c.index, c.first, c.second, c.label, "person-like", c.time)
                for c in super().label(round, pairs, rng)]


class HumanFeedback(FeedbackSource):
    """A person answers through the web page; queries and answers go through a durable SQLite queue.

    The loop never waits longer than needed: it queues the round's pairs, then waits only while more than
    ``max_pending`` queries are unanswered (0: wait for every answer, like the original; large: never wait).
    Answers that arrive later are used at the next reward update. The last round's update is the final reward,
    so there the loop waits for every answer. While it waits it logs how many answers are pending, whenever
    that changes and at least every :attr:`REPORT_SECONDS`. A wait ends early after ``wait_seconds`` (the loop
    goes on; what is still unanswered at the last round's wait is what the run counts as missing) or on a stop
    request (the loop then stops the run before the fit; resumed, the round asks nothing again and waits for
    the same answers).

    Args:
        store_path: the queue (``<run dir>/feedback/queries.sqlite``).
        max_pending: unanswered queries tolerated before the loop waits.
        poll_seconds: how often to look for answers while waiting.
        wait_seconds: the longest one wait lasts (``None``: as long as it takes).
        serve: start the web page in this process (prints its URL).
        host, port, show_outcome, show_gap: the page's settings (a non-loopback host requires a token).

    Raises:
        ValueError: for a negative ``max_pending`` or ``wait_seconds``, or ``poll_seconds`` ≤ 0.
    """

    REPORT_SECONDS = 60.0  # while nothing changes, how often a wait says it is still waiting

    def __init__(self, store_path: Path, max_pending: int = 0, poll_seconds: float = 2.0,
                 wait_seconds: float | None = None, serve: bool = True, host: str = "127.0.0.1", port: int = 0,
                 show_outcome: bool = False, show_gap: bool = True):
        from bridge.feedback.store import QueryStore

        if max_pending < 0:
            raise ValueError(f"feedback.max_pending must be ≥ 0, got {max_pending}")
        if poll_seconds <= 0:
            raise ValueError(f"feedback.poll_seconds must be > 0, got {poll_seconds}")
        if wait_seconds is not None and wait_seconds < 0:
            raise ValueError(f"feedback.wait_seconds must be ≥ 0 (or null: wait as long as it takes), "
                             f"got {wait_seconds}")
        self.store = QueryStore(Path(store_path))
        self.max_pending, self.poll_seconds, self.wait_seconds = max_pending, poll_seconds, wait_seconds
        self._stop = None
        self.url = None
        if serve:
            from bridge.feedback.server import serve_in_background

            self.url, self._stop = serve_in_background(
                self.store.path, host=host, port=port, show_outcome=show_outcome, show_gap=show_gap)
            print(f"\nLabel the constructions at {self.url}\n", flush=True)
        self._answered: dict[tuple[int, int], int] = {}

    def label(self, round, pairs, rng, last=False, should_stop=None):
        if self.store.counts(round)["round_total"] == 0:  # a resumed round does not ask again
            self.store.add(round, pairs)
        self.wait(round, 0 if last else self.max_pending, should_stop, final=last)
        answers, self._answered = [], {}
        for q in self.store.unconsumed_answers():
            self._answered[(q.round, q.id)] = q.id
            if q.label is not None:  # "not sure" drops the pair
                source = f"human:{q.labeller or 'anonymous'}"
                answers.append(Comparison(q.round, q.id, q.first, q.second, q.label, source, q.answered_at))
        return answers

    def wait(self, round: int, most: int, should_stop: Callable[[], bool] | None = None, final: bool = False) -> int:
        """Wait until at most ``most`` queries are unanswered, for ``wait_seconds`` at most, logging the count.

        Args:
            round: the round that waits (its own counts are in the messages).
            most: the unanswered queries it may go on with (0: every answer).
            should_stop: asked at every poll; True ends the wait.
            final: the wait is that of the final reward (for the messages).

        Returns:
            The queries still unanswered (more than ``most`` when the wait ended early, with a warning).
        """
        pending = self.pending()
        if pending <= most:
            return pending
        start = reported_at = time.monotonic()
        self._report(round, most, pending, final)
        reported = pending
        while pending > most:
            waited = time.monotonic() - start
            if should_stop is not None and should_stop():
                log.warning("stopped waiting for answers on request after %.0f s: %d queries unanswered",
                            waited, pending)
                return pending
            if self.wait_seconds is not None and waited >= self.wait_seconds:
                log.warning("stopped waiting for answers after %.0f s (feedback.wait_seconds=%s): %d queries "
                            "unanswered%s", waited, self.wait_seconds, pending,
                            ", the final reward is fitted without them" if final else "")
                return pending
            pause = self.poll_seconds
            if self.wait_seconds is not None:
                pause = min(pause, max(self.wait_seconds - waited, 0.0))
            time.sleep(pause)
            pending = self.pending()
            if pending != reported or time.monotonic() - reported_at >= self.REPORT_SECONDS:
                self._report(round, most, pending, final)
                reported, reported_at = pending, time.monotonic()
        return pending

    def _report(self, round: int, most: int, pending: int, final: bool) -> None:
        counts = self.store.counts(round)
        until = "every answer" if most == 0 else f"at most {most} unanswered"
        until += " (the final reward's fit)" if final else ""
        # Not the page's URL: with a token in it, it would be written into the run's log file.
        log.info("waiting for answers, until %s: %d pending, %d answered in all, round %d: %d of %d answered",
                 until, pending, counts["answered"], round, counts["round_answered"], counts["round_total"])

    def acknowledge(self, comparisons):
        # Every answer read (dropped "not sure" ones included) is marked, now that the log holds it.
        self.store.mark_consumed(self._answered.values())

    def pending(self) -> int:
        return self.store.counts()["pending"]

    def close(self) -> None:
        if self._stop is not None:
            self._stop()
        self.store.close()


def heldout_pairs(settings: TaskSettings, count: int, gamma: float, seed, cache=None,
                  observations: bool = False) -> tuple[EpisodeBatch, EpisodeBatch, torch.Tensor] | None:
    """``count`` random-play pairs of the task that θ* orders strictly, with θ*'s labels, on which a reward's
    preference accuracy is measured (a measurement only: nothing the loop trains or chooses reads them).

    Args:
        seed: of the episodes (a ``numpy`` seed sequence). cache: the stability verdicts to share.
        observations: also batch the episodes' observations (a CNN reward reads them).

    Returns:
        the first episodes, the second ones and the labels; ``None`` for ``count`` 0.

    Raises:
        ValueError: when random play on this task gives too few strictly ordered pairs (100 tries a pair).
    """
    if count <= 0:
        return None
    rng = np.random.default_rng(seed)
    teacher = SyntheticTeacher(gamma=gamma)
    firsts, seconds, labels = [], [], []

    def random_episode() -> Episode:
        sim = draw_episode(int(rng.choice(settings.gaps)), settings, rng, cache)
        play_random_episode(sim, rng)
        return Episode.from_sim(sim)

    for tries in itertools.count():
        if len(labels) >= count:
            break
        if tries >= 100 * count:
            raise ValueError(f"rlhf.heldout_pairs={count}: random play on this task gave {len(labels)} pairs that "
                             f"θ* orders strictly in {tries} tries; allowed: fewer, or 0 (no held-out preference "
                             f"accuracy)")
        a, b = random_episode(), random_episode()
        mu = teacher.preference(a, b, rng)
        if mu in (0.0, 1.0):
            firsts.append(a), seconds.append(b), labels.append(mu)
    return (EpisodeBatch.of(firsts, gamma, observations), EpisodeBatch.of(seconds, gamma, observations),
            torch.tensor(labels))
