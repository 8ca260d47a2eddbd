"""The labelling app (bridge.feedback.app, .server, .media): its API, token, media, concurrency, restarts, launchers.

Cross-site requests and the Host check are in test_feedback_access.py, the drawing process in
test_feedback_drawing.py, the page in a browser in test_feedback_e2e.py.
"""

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import httpx2 as httpx
import numpy as np
import pytest
from PIL import Image
from starlette.testclient import TestClient

from bridge.feedback import media
from bridge.feedback.access import access_token, is_loopback
from bridge.feedback.app import make_app
from bridge.feedback.examples import example_pairs
from bridge.feedback.server import serve_in_background
from bridge.feedback.store import ANSWERS, QueryStore
from bridge.sim.render import BANNER_COLOURS

ROOT = Path(__file__).resolve().parents[1]
TOKEN = "a-test-token-of-some-length"
PORT = 8000
BASE = f"http://127.0.0.1:{PORT}"  # the test client's address: the one its app is told it listens on
_apps = []  # every app a test made, so that their drawing processes end with the test


@pytest.fixture(scope="module")
def pairs():
    """Forty pairs of real episodes (the arch over gap 1 first, then random play on gaps 1–4)."""
    return example_pairs(40, np.random.default_rng(7))


@pytest.fixture
def store(tmp_path, pairs):
    """A store with three queued pairs in round 0 and two in round 1."""
    store = QueryStore(tmp_path / "feedback" / "queries.sqlite")
    store.add(0, pairs[:3])
    store.add(1, pairs[3:5])
    yield store
    store.close()


def client_for(store, tmp_path, **settings):
    """A test client of an app on ``BASE`` that sends the page's own ``Origin``, as the page's fetch calls do."""
    settings = {"token": None, "show_outcome": False, "media_dir": tmp_path / "media", "prefetch": False,
                "host": "127.0.0.1", "port": PORT, **settings}
    app = make_app(store, **settings)
    _apps.append(app)
    return TestClient(app, base_url=BASE, headers={"Origin": BASE}, raise_server_exceptions=False)


@pytest.fixture(autouse=True)
def _close_apps():
    yield
    while _apps:
        _apps.pop().state.gifs.close()


@pytest.fixture
def client(store, tmp_path):
    return client_for(store, tmp_path)


def answer(client, query_id, choice, **extra):
    return client.post("/api/answer", json={"query_id": query_id, "answer": choice, **extra})


# ---------------------------------------------------------------------------------------------- flow
def test_next_answer_progress_flow_walks_the_queue_oldest_first(client, store):
    progress = client.get("/api/progress").json()
    assert progress == {"round": 1, "answered": 0, "pending": 5, "dropped": 0, "total": 5,
                        "round_answered": 0, "round_total": 2}
    seen = []
    for choice in ("top", "same", "bottom", "not_sure", "top"):
        response = client.get("/api/next")
        assert response.status_code == 200 and response.headers["cache-control"] == "no-store"
        query = response.json()["query"]
        assert query["top"]["url"] == f"/media/{query['id']}/top.gif"
        assert query["bottom"]["url"] == f"/media/{query['id']}/bottom.gif"
        seen.append(query["id"])
        reply = answer(client, query["id"], choice, labeller="ada")
        assert reply.status_code == 200
        assert reply.json()["answer"] == choice and reply.json()["labeller"] == "ada"
    assert seen == [1, 2, 3, 4, 5]
    assert client.get("/api/next").status_code == 204
    assert client.get("/api/progress").json() == {"round": 1, "answered": 5, "pending": 0, "dropped": 1,
                                                  "total": 5, "round_answered": 2, "round_total": 2}
    assert [(q.id, q.answer, q.labeller) for q in store.unconsumed_answers()] == [
        (1, "top", "ada"), (2, "same", "ada"), (3, "bottom", "ada"), (4, "not_sure", "ada"), (5, "top", "ada")]
    assert store.get(4).label is None and store.get(1).label == 1.0


def test_an_empty_store_has_nothing_pending(tmp_path):
    empty = QueryStore(tmp_path / "empty.sqlite")
    client = client_for(empty, tmp_path)
    assert client.get("/api/next").status_code == 204
    assert client.get("/api/progress").json() == {"round": None, "answered": 0, "pending": 0, "dropped": 0,
                                                  "total": 0}


def test_gap_and_outcome_are_shown_only_when_configured(store, tmp_path, pairs):
    default = client_for(store, tmp_path).get("/api/next").json()["query"]
    assert default["top"]["gap"] == 1 and default["top"]["outcome"] is None
    hidden = client_for(store, tmp_path, show_gap=False).get("/api/next").json()["query"]
    assert hidden["top"]["gap"] is None and hidden["top"]["actions"] == len(pairs[0][0])
    shown = client_for(store, tmp_path, show_outcome=True).get("/api/next").json()["query"]
    assert shown["top"] == {"url": "/media/1/top.gif", "gap": 1, "outcome": "success", "actions": 3}
    client = client_for(store, tmp_path, show_outcome=True)
    outcomes = {client.get("/api/next", params={"labeller": name}).json()["query"]["bottom"]["outcome"]
                for name in "abc"}  # three labellers, three pairs
    assert outcomes == {"success" if e.success else f"failed: {e.failure_reason}" for _, e in pairs[:3]}
    assert any(outcome.startswith("failed: ") for outcome in outcomes)


def test_labellers_are_offered_different_pairs_and_get_their_own_back(client):
    ada = client.get("/api/next", params={"labeller": "ada"}).json()["query"]["id"]
    bob = client.get("/api/next", params={"labeller": "bob"}).json()["query"]["id"]
    assert (ada, bob) == (1, 2)
    assert client.get("/api/next", params={"labeller": "ada"}).json()["query"]["id"] == 1  # a reload
    assert client.get("/api/next").json()["query"]["id"] == 1  # no name: the oldest pending
    answer(client, 1, "top")
    assert client.get("/api/next", params={"labeller": "ada"}).json()["query"]["id"] == 3


# ---------------------------------------------------------------------------------------------- answers
def test_a_retried_answer_is_acknowledged_again_and_stored_once(client, store):
    first, retry = answer(client, 2, "bottom"), answer(client, 2, "bottom")
    assert first.status_code == retry.status_code == 200
    assert first.json() == retry.json()
    assert store.counts()["answered"] == 1 and store.get(2).answer == "bottom"


def test_a_different_answer_to_an_answered_query_is_a_409_that_keeps_the_first(client, store):
    assert answer(client, 1, "top").status_code == 200
    conflict = answer(client, 1, "bottom")
    assert conflict.status_code == 409
    assert conflict.json()["answer"] == "top"
    assert "already answered 'top'" in conflict.json()["error"]
    assert store.get(1).answer == "top"


def test_another_labeller_repeating_an_answer_is_told_it_was_given_not_whose_it_is(client, store):
    assert answer(client, 1, "top", labeller="ada").status_code == 200
    repeat = answer(client, 1, "top", labeller="bob")
    assert repeat.status_code == 409
    assert repeat.json()["answer"] == "top" and "already answered 'top' by another labeller" in repeat.json()["error"]
    assert "ada" not in repeat.text
    assert answer(client, 1, "top", labeller="ada").status_code == 200  # ada's own retry is still acknowledged
    assert (store.get(1).answer, store.get(1).labeller) == ("top", "ada")


@pytest.mark.parametrize("query_id", [99, 0, -3, 2**63, 10**30])
def test_an_unknown_query_is_a_404(client, query_id):
    response = answer(client, query_id, "top")
    assert response.status_code == 404
    assert response.json()["error"] == f"no query {query_id} in this run"


@pytest.mark.parametrize("path", ["/media/99/top.gif", f"/media/{10**30}/top.gif", "/media/1/left.gif",
                                  "/media/one/top.gif", "/media/1/top.png", "/nowhere"])
def test_unknown_media_and_paths_are_404s(client, path):
    response = client.get(path)
    assert response.status_code == 404 and "error" in response.json()


@pytest.mark.parametrize("body, status, message", [
    (b"", 400, "not valid JSON: it is empty"),
    (b"{query_id: 1}", 400, "not valid JSON: Expecting property name enclosed in double quotes at line 1, column 2"),
    (b"\xff\xfe\x00garbage", 400, "not valid JSON: it is not UTF-8 text (byte 0 is 0xff)"),
    ('{"query_id": 1, "answer": "top"}'.encode("utf-16-le"), 400, "not UTF-8 text (byte 1 is 0x00)"),
    ('{"query_id": 1, "answer": "top"}'.encode("utf-32"), 400, "not UTF-8 text (byte 0 is 0xff)"),
    (b"[" * 5000, 400, "not valid JSON: it is nested too deeply"),
    (b'{"query_id": ' + b"9" * 5000 + b', "answer": "top"}', 400, "not valid JSON: a number in it has too many digits"),
    (b'["top"]', 400, "must be a JSON object"),
    (b'"top"', 400, "must be a JSON object"),
    (b'{"answer": "top"}', 422, "query_id must be an integer"),
    (b'{"query_id": "1", "answer": "top"}', 422, "query_id must be an integer"),
    (b'{"query_id": 1.0, "answer": "top"}', 422, "query_id must be an integer"),
    (b'{"query_id": true, "answer": "top"}', 422, "query_id must be an integer"),
    (b'{"query_id": 1}', 422, "answer must be one of top, same, bottom, not_sure"),
    (b'{"query_id": 1, "answer": "left"}', 422, "answer must be one of"),
    (b'{"query_id": 1, "answer": ["top"]}', 422, "answer must be one of"),
    (b'{"query_id": 1, "answer": "top", "labeller": 5}', 422, "labeller must be"),
    (b'{"query_id": 1, "answer": "top", "labeller": "' + b"x" * 101 + b'"}', 422, "labeller must be"),
    (b'{"query_id": 1, "answer": "top", "labeller": "\\udcff"}', 422, "labeller must be"),
    (b'{"query_id": 1, "answer": "top", "extra": 1}', 422, "unknown field"),
    (b'{"query_id": 1, "answer": "top", "pad": "' + b"x" * 20_000 + b'"}', 413, "larger than"),
])
def test_malformed_answers_get_a_clear_4xx_and_change_nothing(client, store, body, status, message):
    response = client.post("/api/answer", content=body, headers={"Content-Type": "application/json"})
    assert response.status_code == status
    assert message in response.json()["error"]
    for internal in ("codec", "sys.", "int_max_str_digits", "Traceback", "recursion"):  # Python's words, not ours
        assert internal not in response.json()["error"]
    assert store.counts()["answered"] == 0


def test_a_body_with_a_byte_order_mark_is_accepted(client, store):
    body = b"\xef\xbb\xbf" + json.dumps({"query_id": 1, "answer": "top"}).encode()
    assert client.post("/api/answer", content=body, headers={"Content-Type": "application/json"}).status_code == 200
    assert store.get(1).answer == "top"


def test_next_and_answer_treat_a_long_labeller_name_alike(client, store):
    long_name = "x" * 101
    for response in (client.get("/api/next", params={"labeller": long_name}),
                     answer(client, 1, "top", labeller=long_name)):
        assert response.status_code == 422
        assert response.json()["error"] == "labeller must be a UTF-8 string of at most 100 characters"
    assert client.get("/api/next", params={"labeller": "é" * 100}).json()["query"]["id"] == 1
    assert store.counts()["answered"] == 0


def test_garbage_requests_never_get_a_500(client, store):
    rng = np.random.default_rng(0)
    requests = [("GET", "/api/answer", None), ("PUT", "/api/answer", b"{}"), ("DELETE", "/", None),
                ("POST", "/api/next", b"{}"), ("GET", "/api/next?labeller=" + "%ff" * 300, None),
                ("GET", "/media/1/top.gif/..", None), ("GET", "/media/%00/top.gif", None),
                ("POST", "/api/answer", json.dumps({"query_id": [1], "answer": {"a": 1}}).encode())]
    requests += [("POST", "/api/answer", rng.bytes(int(rng.integers(1, 400)))) for _ in range(40)]
    for method, path, body in requests:  # JSON, so that the bodies get past the cross-site check to the parser
        response = client.request(method, path, content=body, headers={"Content-Type": "application/json"})
        assert response.status_code < 500, (method, path, body, response.status_code)
        assert "Traceback" not in response.text
        if response.status_code >= 400:
            assert response.json()["error"]
    assert store.counts()["answered"] == 0


# ---------------------------------------------------------------------------------------------- token
GUARDED = [("GET", "/", None), ("GET", "/api/next", None), ("GET", "/api/progress", None),
           ("GET", "/media/1/top.gif", None), ("POST", "/api/answer", {"query_id": 1, "answer": "top"})]


@pytest.mark.parametrize("method, path, body", GUARDED, ids=[p for _, p, _ in GUARDED])
def test_every_request_needs_the_token(store, tmp_path, method, path, body):
    client = client_for(store, tmp_path, token=TOKEN)
    missing = client.request(method, path, json=body)
    assert missing.status_code == 401 and "access token is required" in missing.json()["error"]
    for wrong in ({"params": {"token": "guess"}}, {"headers": {"X-Token": "guess"}}, {"params": {"token": "é"}}):
        assert client.request(method, path, json=body, **wrong).status_code == 403
    assert client.request(method, path, json=body, params={"token": TOKEN}).status_code == 200
    assert client.request(method, path, json=body, headers={"X-Token": TOKEN}).status_code == 200


def test_unknown_paths_are_refused_before_routing_without_the_token(store, tmp_path):
    client = client_for(store, tmp_path, token=TOKEN)
    assert client.get("/nowhere").status_code == 401
    assert client.get("/nowhere", params={"token": TOKEN}).status_code == 404


def test_a_host_on_the_network_needs_a_long_token():
    assert is_loopback("127.0.0.1") and is_loopback("127.3.2.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5") and not is_loopback("example.org")
    assert access_token("127.0.0.1", None) is None
    assert access_token("127.0.0.1", TOKEN) == TOKEN
    generated = {access_token("0.0.0.0", None) for _ in range(3)}
    assert len(generated) == 3 and all(len(t) >= 32 for t in generated)  # fresh per run, 24 random bytes
    assert access_token("0.0.0.0", TOKEN) == TOKEN
    for weak in ("", "short"):
        with pytest.raises(ValueError, match="needs an access token of at least 16 characters"):
            access_token("0.0.0.0", weak)


def test_the_page_carries_its_token_and_refuses_outside_resources(store, tmp_path):
    page = client_for(store, tmp_path, token=TOKEN).get("/", params={"token": TOKEN})
    assert page.headers["content-type"].startswith("text/html")
    assert page.headers["referrer-policy"] == "no-referrer"
    assert "default-src 'none'" in page.headers["content-security-policy"]
    assert "frame-ancestors 'none'" in page.headers["content-security-policy"]  # no other page may frame it
    assert page.headers["x-frame-options"] == "DENY"
    assert 'headers["X-Token"] = token' in page.text and "ArrowDown" in page.text


# ---------------------------------------------------------------------------------------------- media
def _banner_colour(gif: Image.Image) -> np.ndarray:
    gif.seek(gif.n_frames - 1)
    return np.asarray(gif.convert("RGB"))[4:12, 4:12].reshape(-1, 3).mean(axis=0)


def _rgb(hex_colour: str) -> np.ndarray:
    return np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)], dtype=float)


def test_media_are_drawn_once_cached_and_hide_the_outcome_unless_configured(store, tmp_path, pairs):
    client = client_for(store, tmp_path)
    first = client.get("/media/1/top.gif")
    assert first.status_code == 200 and first.headers["content-type"] == "image/gif"
    gif = Image.open(tmp_path / "media" / "1-top-o0g1.gif")
    assert gif.n_frames == len(pairs[0][0]) + 1  # the empty supports, then one frame per action
    assert np.abs(_banner_colour(gif) - _rgb(BANNER_COLOURS["building"])).max() < 12  # not the success green
    cached = tmp_path / "media" / "1-top-o0g1.gif"
    stamp = cached.stat().st_mtime_ns
    again = client.get("/media/1/top.gif")
    assert again.content == first.content and cached.stat().st_mtime_ns == stamp
    shown = client_for(store, tmp_path, show_outcome=True).get("/media/1/top.gif")
    assert shown.status_code == 200 and shown.content != first.content
    banner = _banner_colour(Image.open(tmp_path / "media" / "1-top-o1g1.gif"))
    assert np.abs(banner - _rgb(BANNER_COLOURS["success"])).max() < 12
    assert sorted(p.name for p in (tmp_path / "media").iterdir()) == ["1-top-o0g1.gif", "1-top-o1g1.gif"]


def test_showing_a_pair_prefetches_its_animations_and_the_next_pairs(store, tmp_path):
    client = client_for(store, tmp_path, prefetch=True)
    client.get("/api/next")
    assert client.app.state.gifs.wait_idle(timeout=60)  # the drawing process works on in the background
    names = {p.name for p in (tmp_path / "media").iterdir()}
    assert names == {f"{q}-{side}-o0g1.gif" for q in (1, 2) for side in ("top", "bottom")}


def test_a_picture_still_being_drawn_is_a_503_to_come_back_later(store, tmp_path, monkeypatch):
    monkeypatch.setattr(media, "WAIT_SECONDS", 0.01)  # shorter than any drawing
    response = client_for(store, tmp_path).get("/media/1/top.gif")
    assert response.status_code == 503 and response.headers["retry-after"] == "5"
    assert response.json()["error"] == "the animation of query 1 is still being drawn; try again in a few seconds"


# ---------------------------------------------------------------------------------------------- durability
def test_answers_survive_a_restart_and_pending_shows_what_is_left(tmp_path, pairs):
    path = tmp_path / "queries.sqlite"
    store = QueryStore(path)
    store.add(0, pairs[:5])
    client = client_for(store, tmp_path)
    for query_id, choice in ((1, "top"), (2, "not_sure")):
        assert answer(client, query_id, choice).status_code == 200
    store.close()

    reopened = QueryStore(path)
    client = client_for(reopened, tmp_path)
    assert client.get("/api/progress").json()["pending"] == 3
    assert client.get("/api/next").json()["query"]["id"] == 3
    assert answer(client, 1, "top").status_code == 200  # a retry from before the restart
    assert answer(client, 2, "top").status_code == 409
    assert {q.id: q.answer for q in reopened.unconsumed_answers()} == {1: "top", 2: "not_sure"}
    reopened.close()


@pytest.mark.timeout(180)
def test_eight_clients_answering_two_hundred_queries_at_once_lose_and_double_nothing(tmp_path, pairs):
    path = tmp_path / "queries.sqlite"
    seed = QueryStore(path)
    ids = seed.add(0, [pairs[i % len(pairs)] for i in range(200)])
    seed.close()
    url, stop = serve_in_background(path, token=TOKEN, prefetch=False)
    choices = list(ANSWERS)
    outcomes: dict[int, list[tuple[int, str, int]]] = {}  # client → (query, its answer, status)
    errors = []

    def label(worker: int) -> None:
        order = np.random.default_rng(worker).permutation(ids)
        mine = outcomes.setdefault(worker, [])
        try:
            base = url.split("?")[0]  # a script sends the page's Origin, as a browser would
            headers = {"X-Token": TOKEN, "Origin": base.rstrip("/")}
            with httpx.Client(base_url=base, headers=headers, timeout=30) as http:
                for query_id in order:
                    choice = choices[(worker + int(query_id)) % len(choices)]  # clients disagree, by design
                    response = http.post("/api/answer", json={"query_id": int(query_id), "answer": choice,
                                                              "labeller": f"client{worker}"})
                    mine.append((int(query_id), choice, response.status_code))
                    if query_id % 25 == 0:
                        assert http.get("/api/progress").status_code == 200
        except Exception as err:  # reported below: an exception in a thread would otherwise vanish
            errors.append(err)

    threads = [threading.Thread(target=label, args=(w,)) for w in range(8)]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
    finally:
        stop()
    assert not errors and all(len(v) == 200 for v in outcomes.values())

    store = QueryStore(path)
    stored = {q.id: (q.answer, q.labeller) for q in store.unconsumed_answers()}
    assert sorted(stored) == ids  # none lost
    for query_id in ids:
        replies = [(choice, status, worker) for worker, rows in outcomes.items()
                   for q, choice, status in rows if q == query_id]
        assert {status for _, status, _ in replies} <= {200, 409}
        winner = int(stored[query_id][1].removeprefix("client"))
        # none doubled: one answer acknowledged, the stored one, to the client that gave it; the others,
        # agreeing or not, are told that it was answered already
        assert [(choice, worker) for choice, status, worker in replies if status == 200] == [
            (stored[query_id][0], winner)]
    counts = store.counts()
    assert (counts["answered"], counts["pending"], counts["total"]) == (200, 0, 200)
    store.close()


def test_serve_in_background_picks_a_port_carries_the_token_and_stops(tmp_path, pairs):
    path = tmp_path / "queries.sqlite"
    QueryStore(path).add(0, pairs[:1])
    url, stop = serve_in_background(path, token=TOKEN, show_outcome=True)
    assert url.startswith("http://127.0.0.1:") and url.endswith(f"/?token={TOKEN}")
    base = url.split("?")[0]
    assert httpx.get(url).status_code == 200
    assert httpx.get(base + "api/next").status_code == 401
    query = httpx.get(base + "api/next", headers={"X-Token": TOKEN}).json()["query"]
    assert query["top"]["outcome"] == "success"
    stop()
    stop()  # a second stop does nothing
    with pytest.raises(httpx.ConnectError):
        httpx.get(url, timeout=2)
    url, stop = serve_in_background(path)  # loopback without a token: an open URL
    try:
        assert url.endswith("/") and httpx.get(url + "api/progress").json()["total"] == 1
    finally:
        stop()


# ---------------------------------------------------------------------------------------------- launchers
def test_label_launcher_refuses_a_run_without_a_store(tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "launch" / "label.py"), f"run_dir={tmp_path}"],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 1
    assert f"no query store at {tmp_path / 'feedback' / 'queries.sqlite'}" in out.stderr
    assert list(tmp_path.iterdir()) == []  # and wrote nothing


@pytest.mark.timeout(180)
def test_label_launcher_prints_its_url_serves_and_stops_on_ctrl_c(tmp_path, pairs):
    QueryStore(tmp_path / "feedback" / "queries.sqlite").add(0, pairs[:2])
    proc = subprocess.Popen([sys.executable, str(ROOT / "launch" / "label.py"), f"run_dir={tmp_path}", "port=0",
                             f"token={TOKEN}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        url = None
        for line in proc.stdout:
            if line.strip().startswith("http://"):
                url = line.strip()
                break
        assert url is not None and url.endswith(f"?token={TOKEN}")
        progress = httpx.get(url.replace("/?", "/api/progress?"), timeout=10).json()
        assert progress["pending"] == 2
    finally:
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 0, stderr[-2000:]
    assert "Traceback" not in stderr


@pytest.mark.timeout(180)
def test_label_benchmark_runs_and_prints_its_table(tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_label.py"), "--queries", "12",
                          "--operations", "3", "--prefetched", "2", "--look", "0.3"],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    for row in ("answer (POST /api/answer)", "next pair, first drawing", "next pair, cached"):
        assert row in out.stdout
