"""Send a labelling server the requests another web page could make; every one must get a 403 and store nothing.

    python -m bridge.feedback.probe              # a server of its own on a temporary queue, without and with a token
    python -m bridge.feedback.probe --url URL    # a running server: the URL it printed, token included

The first probe is this curl, a ``text/plain`` POST that a browser sends from any page without asking::

    curl -X POST -H 'Content-Type: text/plain' -H 'Origin: http://evil.example' \\
         -d '{"query_id":7,"answer":"bottom","labeller":"x"}' http://127.0.0.1:<port>/api/answer

Against a running server the probes name a query that cannot exist, so that a server which fails one still
records nothing (it answers 404 instead of 403). The exit status is 0 when every probe was refused.
"""

from __future__ import annotations

import argparse
import dataclasses
import http.client
import json
import sys
import tempfile
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

EVIL = "http://evil.example"


@dataclasses.dataclass(frozen=True)
class Probe:
    """One hostile request: what it imitates, and what it sends."""

    name: str
    method: str
    path: str
    headers: dict
    body: bytes | None = None


def probes(netloc: str, query_id: int) -> list[Probe]:
    """The requests to send to the server at ``netloc`` (``host:port``), naming query ``query_id``."""
    own = f"http://{netloc}"
    answer = json.dumps({"query_id": query_id, "answer": "bottom", "labeller": "x"}, separators=(",", ":")).encode()
    json_type = {"Content-Type": "application/json"}
    port = netloc.rpartition(":")[2]
    return [
        Probe("text/plain POST from another page (the curl)", "POST", "/api/answer",
              {"Content-Type": "text/plain", "Origin": EVIL}, answer),
        Probe("JSON POST from another page", "POST", "/api/answer", {**json_type, "Origin": EVIL}, answer),
        Probe("form POST with the page's own Origin", "POST", "/api/answer",
              {"Content-Type": "application/x-www-form-urlencoded", "Origin": own},
              f"query_id={query_id}&answer=bottom".encode()),
        Probe("JSON POST without Origin or Sec-Fetch-Site", "POST", "/api/answer", json_type, answer),
        Probe("JSON POST from a page on another local port", "POST", "/api/answer",
              {**json_type, "Origin": f"http://127.0.0.1:{int(port) + 1}", "Sec-Fetch-Site": "same-site"}, answer),
        Probe("JSON POST under a rebound name (DNS rebinding)", "POST", "/api/answer",
              {**json_type, "Host": f"evil.example:{port}", "Origin": f"http://evil.example:{port}"}, answer),
        Probe("a picture for another page's <img>", "GET", f"/media/{query_id}/top.gif",
              {"Sec-Fetch-Site": "cross-site"}),
        Probe("the next pair for another page's script", "GET", "/api/next?labeller=x", {"Origin": EVIL}),
    ]


def send(url: str, probe: Probe) -> int:
    """Send ``probe`` to the server at ``url`` (its token, if the URL has one, goes along); the reply's status."""
    parts = urlsplit(url)
    token = parse_qs(parts.query).get("token", [None])[0]
    headers = {**probe.headers, **({"X-Token": token} if token else {})}  # a token does not make it acceptable
    connection = http.client.HTTPConnection(parts.hostname, parts.port, timeout=30)
    try:
        connection.request(probe.method, probe.path, body=probe.body, headers=headers)
        response = connection.getresponse()
        response.read()
        return response.status
    finally:
        connection.close()


def run(url: str, query_id: int) -> bool:
    """Send every probe to ``url`` and print one line each; whether all were refused with a 403."""
    refused = True
    for probe in probes(urlsplit(url).netloc, query_id):
        status = send(url, probe)
        refused &= status == 403
        print(f"{'refused' if status == 403 else 'NOT REFUSED'} {status}  {probe.name}")
    return refused


def self_test() -> bool:
    """Probe servers of this process's own, on loopback without and with a token, over 8 queued pairs.

    Besides the 403s, checks that nothing was stored and that the page's own JSON POST is still accepted.
    """
    import numpy as np

    from bridge.feedback.examples import example_pairs
    from bridge.feedback.server import serve_in_background
    from bridge.feedback.store import QueryStore

    with tempfile.TemporaryDirectory(prefix="probe_") as folder:
        path = Path(folder) / "queries.sqlite"
        store = QueryStore(path)
        store.add(0, example_pairs(8, np.random.default_rng(0)))
        good = True
        for own_query, token in ((1, None), (2, "a-probe-token-of-some-length")):
            url, stop = serve_in_background(path, token=token, prefetch=False)
            try:
                print(f"{url} ({'with' if token else 'without'} a token):")
                before = store.counts()["answered"]
                good &= run(url, query_id=7)
                stored = store.counts()["answered"] - before
                print("nothing stored" if stored == 0 else f"STORED {stored} ANSWER(S)")
                own = Probe("the page's own JSON POST", "POST", "/api/answer",
                            {"Content-Type": "application/json", "Origin": f"http://{urlsplit(url).netloc}"},
                            json.dumps({"query_id": own_query, "answer": "top"}).encode())
                status = send(url, own)
                print(f"{'accepted' if status == 200 else 'NOT ACCEPTED'} {status}  {own.name}")
                good &= stored == 0 and status == 200
            finally:
                stop()
        store.close()
    return good


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, probe, and return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", help="a running server's URL (with ?token=... if it has one); default: start one")
    args = parser.parse_args(argv)
    if args.url:
        good = run(args.url, query_id=2**63 - 1)  # no such query: a failing server cannot store anything
    else:
        good = self_test()
    print("every cross-site request was refused" if good else "FAILED: the server accepts requests from other pages")
    return 0 if good else 1


if __name__ == "__main__":
    sys.exit(main())
