"""Latency of the labelling page's server with 500 queued queries, as a browser on this machine sees it.

One client, sequential, over a kept-alive HTTP connection to ``serve_in_background`` on loopback (with an
access token, as on a phone). Each operation answers the pair it loaded, so the queue moves on:

    answer                  POST /api/answer (committed to SQLite, fsync'd, before the 200)
    next pair, JSON only    GET /api/next
    next pair, first drawing   GET /api/next + both GIFs, drawn by the request (prefetch off)
    next pair, cached       the same pairs again from a copy of the queue, their GIFs already on disk
    next pair, prefetched   prefetch on, after looking at the previous pair for --look seconds

    python benchmarks/bench_label.py [--queries 500] [--operations 50] [--prefetched 10] [--look 2] [--seed 0]
"""

from __future__ import annotations

import argparse
import http.client
import json
import secrets
import shutil
import tempfile
import time
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

from bridge.feedback.server import serve_in_background
from bridge.feedback.examples import example_pairs
from bridge.feedback.store import QueryStore


class Client:
    """A kept-alive HTTP connection to the page's server, carrying its token and, like the page, its origin."""

    def __init__(self, url: str):
        parts = urlsplit(url)
        self.token = parts.query.removeprefix("token=")
        self.origin = f"{parts.scheme}://{parts.netloc}"  # the server refuses a POST without the page's Origin
        self.http = http.client.HTTPConnection(parts.hostname, parts.port, timeout=60)

    def request(self, method: str, path: str, body: dict | None = None) -> tuple[int, bytes]:
        headers = {"X-Token": self.token, "Origin": self.origin}
        data = None if body is None else json.dumps(body).encode()
        if data is not None:
            headers["Content-Type"] = "application/json"
        self.http.request(method, path, body=data, headers=headers)
        response = self.http.getresponse()
        return response.status, response.read()

    def next_pair(self) -> tuple[int, int]:
        """Load the next pair as the page does: its JSON, then both animations; ``(query id, GIF bytes)``."""
        status, body = self.request("GET", "/api/next")
        if status != 200:
            raise RuntimeError(f"GET /api/next answered {status}: nothing pending?")
        query = json.loads(body)["query"]
        size = 0
        for side in ("top", "bottom"):
            status, gif = self.request("GET", query[side]["url"])
            if status != 200:
                raise RuntimeError(f"GET {query[side]['url']} answered {status}")
            size += len(gif)
        return query["id"], size

    def answer(self, query_id: int, answer: str) -> None:
        body = {"query_id": query_id, "answer": answer, "labeller": "bench"}
        status, body = self.request("POST", "/api/answer", body)
        if status != 200:
            raise RuntimeError(f"POST /api/answer answered {status}: {body[:200]!r}")

    def close(self) -> None:
        self.http.close()


def timed(function, *args) -> tuple[float, object]:
    start = time.perf_counter()
    result = function(*args)
    return time.perf_counter() - start, result


def session(store: Path, media: Path, operations: int, *, prefetch: bool, look: float = 0.0) -> dict[str, list[float]]:
    """Serve ``store`` and label ``operations`` pairs; the seconds each request group took."""
    url, stop = serve_in_background(store, token=secrets.token_urlsafe(24), media_dir=media, prefetch=prefetch)
    client = Client(url)
    times: dict[str, list[float]] = {"next": [], "json": [], "answer": [], "bytes": []}
    try:
        for k in range(operations):
            seconds, (query_id, size) = timed(client.next_pair)
            times["next"].append(seconds)
            times["bytes"].append(size)
            times["json"].append(timed(client.request, "GET", "/api/next")[0])
            time.sleep(look)  # the labeller watches the animations; the server may draw the next pair meanwhile
            times["answer"].append(timed(client.answer, query_id, ("top", "same", "bottom")[k % 3])[0])
    finally:
        client.close()
        stop()
    return times


def row(name: str, seconds: list[float]) -> str:
    ms = 1e3 * np.asarray(seconds)
    return f"{name:<34} {len(ms):>4} {np.median(ms):>10.1f} {np.percentile(ms, 95):>9.1f} {ms.max():>9.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=500, help="queued queries")
    parser.add_argument("--operations", type=int, default=50, help="pairs labelled per measured session")
    parser.add_argument("--prefetched", type=int, default=10, help="pairs labelled in the prefetch session")
    parser.add_argument("--look", type=float, default=2.0, help="seconds spent on a pair in the prefetch session")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench_label_") as folder:
        folder = Path(folder)
        original = folder / "original.sqlite"
        store = QueryStore(original)
        store.add(0, example_pairs(args.queries, np.random.default_rng(args.seed)))
        store.close()
        copies = {name: folder / f"{name}.sqlite" for name in ("cold", "cached", "prefetched")}
        for copy in copies.values():
            shutil.copy(original, copy)

        cold = session(copies["cold"], folder / "media", args.operations, prefetch=False)
        cached = session(copies["cached"], folder / "media", args.operations, prefetch=False)
        prefetched = session(copies["prefetched"], folder / "media-prefetch", args.prefetched, prefetch=True,
                             look=args.look) if args.prefetched else None

    answers = cold["answer"] + cached["answer"]
    print(f"Labelling server, loopback HTTP, one sequential client, {args.queries} queued queries "
          f"(GIFs: {np.mean(cold['bytes']) / 2e3:.0f} kB each on average)")
    print(f"{'operation':<34} {'n':>4} {'median ms':>10} {'p95 ms':>9} {'max ms':>9}")
    print(row("answer (POST /api/answer)", answers))
    print(row("next pair, JSON only", cold["json"] + cached["json"]))
    print(row("next pair, first drawing", cold["next"]))
    print(row("next pair, cached", cached["next"]))
    if prefetched:
        print(row(f"next pair, prefetched ({args.look:g} s look)", prefetched["next"][1:]))


if __name__ == "__main__":
    main()
