"""The labelling server is closed to other web pages (bridge.feedback.access, bridge.feedback.probe).

Another page in the labeller's browser can send a ``text/plain`` or form POST to 127.0.0.1 without asking,
read nothing back but change the store, and, under a name of its own that resolves to 127.0.0.1 (DNS
rebinding), read everything. Each way in is refused with a 403 that says why, and stores nothing.
"""

import http.server
import shutil
import subprocess
import sys
import threading

import pytest
from starlette.testclient import TestClient

from bridge.feedback import probe
from bridge.feedback.access import ServerAddress, server_address, split_host
from bridge.feedback.server import serve_in_background
from bridge.feedback.store import QueryStore
from test_feedback_app import BASE, TOKEN, _close_apps, client_for, pairs, store  # noqa: F401 (fixtures)

ANSWER = {"query_id": 1, "answer": "top", "labeller": "ada"}
EVIL = "http://evil.example"


def post(client, *, headers, content=b'{"query_id": 1, "answer": "top", "labeller": "ada"}'):
    """A POST of an answer with exactly ``headers`` (the client's default Origin removed unless given)."""
    client.headers.pop("origin", None)
    return client.post("/api/answer", content=content, headers=headers)


# ---------------------------------------------------------------------------------------------- answers
REFUSED_POSTS = {
    "foreign origin, text/plain (the curl)": ({"Content-Type": "text/plain", "Origin": EVIL},
                                              "requests from other web pages are refused: this one came from "
                                              f"'{EVIL}', not from the labelling page at {BASE}"),
    "foreign origin, JSON": ({"Content-Type": "application/json", "Origin": EVIL}, "came from 'http://evil.example'"),
    "another local port": ({"Content-Type": "application/json", "Origin": "http://127.0.0.1:8001"},
                           "came from 'http://127.0.0.1:8001'"),
    "null origin (a sandboxed frame)": ({"Content-Type": "application/json", "Origin": "null"}, "came from 'null'"),
    "own origin, text/plain": ({"Content-Type": "text/plain", "Origin": BASE},
                               "a POST must be sent as Content-Type: application/json (got 'text/plain')"),
    "own origin, form-encoded": ({"Content-Type": "application/x-www-form-urlencoded", "Origin": BASE},
                                 "Content-Type: application/json (got 'application/x-www-form-urlencoded')"),
    "own origin, multipart": ({"Content-Type": "multipart/form-data; boundary=x", "Origin": BASE},
                              "(got 'multipart/form-data')"),
    "own origin, no content type": ({"Origin": BASE}, "(got 'none')"),
    "missing Origin": ({"Content-Type": "application/json"},
                       f"a POST must come from the labelling page: send the header Origin: {BASE} with it"),
    "missing Origin, cross-site fetch": ({"Content-Type": "application/json", "Sec-Fetch-Site": "cross-site"},
                                         "the browser sent Sec-Fetch-Site: cross-site"),
    "own Origin, same-site fetch": ({"Content-Type": "application/json", "Origin": BASE, "Sec-Fetch-Site": "same-site"},
                                    "the browser sent Sec-Fetch-Site: same-site"),
    "missing Origin, typed-in request": ({"Content-Type": "application/json", "Sec-Fetch-Site": "none"},
                                         "a POST must come from the labelling page"),
}


@pytest.mark.parametrize("token", [None, TOKEN], ids=["no token", "token"])
@pytest.mark.parametrize("case", REFUSED_POSTS, ids=list(REFUSED_POSTS))
def test_a_post_from_anywhere_but_the_page_is_refused_and_stores_nothing(store, tmp_path, case, token):
    headers, message = REFUSED_POSTS[case]
    client = client_for(store, tmp_path, token=token)
    response = post(client, headers={**headers, **({"X-Token": token} if token else {})})
    assert response.status_code == 403
    assert message in response.json()["error"]
    assert store.counts()["answered"] == 0


@pytest.mark.parametrize("headers", [
    {"Content-Type": "application/json", "Origin": BASE},
    {"Content-Type": "application/json; charset=utf-8", "Origin": BASE.upper().replace("HTTP", "http")},
    {"Content-Type": "application/json", "Origin": BASE, "Sec-Fetch-Site": "same-origin"},
    {"Content-Type": "application/json", "Sec-Fetch-Site": "same-origin"},  # a browser that leaves Origin out
], ids=["origin", "charset, upper case", "origin and fetch metadata", "fetch metadata only"])
def test_the_pages_own_json_post_is_accepted(store, tmp_path, headers):
    response = post(client_for(store, tmp_path), headers=headers)
    assert response.status_code == 200 and response.json()["answer"] == "top"
    assert store.get(1).answer == "top"


# ---------------------------------------------------------------------------------------------- reads
@pytest.mark.parametrize("path", ["/api/next", "/api/progress", "/media/1/top.gif", "/nowhere"])
@pytest.mark.parametrize("headers, message", [
    ({"Sec-Fetch-Site": "cross-site"}, "the browser sent Sec-Fetch-Site: cross-site"),
    ({"Sec-Fetch-Site": "same-site"}, "the browser sent Sec-Fetch-Site: same-site"),
    ({"Origin": EVIL}, "came from 'http://evil.example'"),
], ids=["cross-site", "same-site", "foreign origin"])
def test_reads_for_another_page_are_refused(store, tmp_path, path, headers, message):
    client = client_for(store, tmp_path)
    client.headers.pop("origin")
    response = client.get(path, headers=headers)
    assert response.status_code == 403 and message in response.json()["error"]
    assert not any((tmp_path / "media").iterdir())  # nothing drawn for it


@pytest.mark.parametrize("headers", [{}, {"Sec-Fetch-Site": "same-origin"}, {"Sec-Fetch-Site": "none"},
                                     {"Origin": BASE}], ids=["script", "the page", "typed in", "origin"])
def test_reads_from_the_page_a_script_or_the_address_bar_are_served(store, tmp_path, headers):
    client = client_for(store, tmp_path)
    client.headers.pop("origin")
    assert client.get("/api/next", headers=headers).json()["query"]["id"] == 1


def test_the_page_itself_may_be_opened_from_a_link_on_another_site(store, tmp_path):
    client = client_for(store, tmp_path)
    page = client.get("/", headers={"Sec-Fetch-Site": "cross-site", "Origin": EVIL})
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")


def test_every_reply_forbids_other_pages_to_embed_it(store, tmp_path):
    client = client_for(store, tmp_path)
    for response in (client.get("/api/progress"), client.get("/nowhere"), post(client, headers={"Origin": EVIL})):
        assert response.headers["cross-origin-resource-policy"] == "same-origin"


# ---------------------------------------------------------------------------------------------- Host
@pytest.mark.parametrize("host", ["evil.example:8000", "evil.example", "127.0.0.1:8001", "127.0.0.1",
                                  "localhost.evil.example:8000", "[::2]:8000", "127.0.0.1:80x", ""])
def test_a_foreign_host_is_refused_on_the_loopback_default(store, tmp_path, host):
    client = client_for(store, tmp_path)
    response = client.post("/api/answer", json=ANSWER, headers={"Host": host, "Origin": f"http://{host}"})
    assert response.status_code == 403
    assert response.json()["error"].startswith(
        "this server answers only to the address it was started on (127.0.0.1:8000, [::1]:8000, localhost:8000, "
        f"or this machine's IP address); the request was addressed to {host!r}")
    assert client.get("/", headers={"Host": host}).status_code == 403  # the page too: its token is in it
    assert store.counts()["answered"] == 0


@pytest.mark.parametrize("host", ["127.0.0.1:8000", "localhost:8000", "LOCALHOST:8000", "[::1]:8000"])
def test_the_loopback_names_are_accepted(store, tmp_path, host):
    response = client_for(store, tmp_path).post("/api/answer", json=ANSWER,
                                                headers={"Host": host, "Origin": f"http://{host.lower()}"})
    assert response.status_code == 200


def test_a_server_on_every_interface_answers_to_its_name_and_the_address_a_phone_used(store, tmp_path, monkeypatch):
    monkeypatch.setattr("socket.gethostname", lambda: "Labbox")
    address = server_address("0.0.0.0", 8000)
    assert address.names == {"localhost", "labbox", "labbox.local"}
    assert address.accepts("192.168.1.5:8000", local_ip="192.168.1.5")  # the IP the phone's connection arrived at
    assert address.accepts("labbox.local:8000", local_ip="192.168.1.5")
    assert not address.accepts("192.168.1.6:8000", local_ip="192.168.1.5")
    assert not address.accepts("evil.example:8000", local_ip="192.168.1.5")
    assert not address.accepts("0.0.0.0:8000", local_ip="192.168.1.5")
    phone = "http://192.168.1.5:8000"
    client = TestClient(client_for(store, tmp_path, host="0.0.0.0", token=TOKEN).app, base_url=phone,
                        headers={"Origin": phone, "X-Token": TOKEN})
    assert client.post("/api/answer", json=ANSWER).status_code == 200
    by_name = {"Host": "labbox:8000", "Origin": "http://labbox:8000"}  # the printed URL's host
    assert client.post("/api/answer", json={**ANSWER, "query_id": 2}, headers=by_name).status_code == 200
    rebound = {"Host": "evil.example:8000", "Origin": "http://evil.example:8000"}
    assert client.post("/api/answer", json={**ANSWER, "query_id": 3}, headers=rebound).status_code == 403


def test_server_address_and_host_parsing():
    assert server_address("127.0.0.1", 5) == ServerAddress(5, frozenset({"127.0.0.1", "localhost", "[::1]"}))
    assert server_address("::1", 5).names == {"127.0.0.1", "localhost", "[::1]"}
    assert server_address("192.168.1.5", 5).names == {"192.168.1.5"}
    assert server_address("Labbox.lan", 5).names == {"labbox.lan"}
    assert split_host("[::1]:8000") == ("[::1]", 8000) and split_host("LocalHost") == ("localhost", 80)
    for bad in ("", ":80", "a:b:c", "[::1", "[::1]x", "host:", "host:123456", "[]:80"):
        assert split_host(bad) is None, bad


# ---------------------------------------------------------------------------------------------- the curl, the probe
@pytest.mark.skipif(shutil.which("curl") is None, reason="needs curl")
@pytest.mark.timeout(120)
def test_the_reported_curl_gets_a_403_and_stores_nothing(tmp_path, pairs):
    path = tmp_path / "queries.sqlite"
    store = QueryStore(path)
    store.add(0, pairs[:8])
    url, stop = serve_in_background(path)  # the default: loopback, no token
    try:
        out = subprocess.run(["curl", "-s", "-w", "\n%{http_code}", "-X", "POST", "-H", "Content-Type: text/plain",
                              "-H", "Origin: http://evil.example", "-d",
                              '{"query_id":7,"answer":"bottom","labeller":"x"}', f"{url}api/answer"],
                             capture_output=True, text=True, timeout=60)
    finally:
        stop()
    body, status = out.stdout.rsplit("\n", 1)
    assert status == "403" and "requests from other web pages are refused" in body
    assert store.get(7).answer is None and store.counts()["answered"] == 0
    store.close()


@pytest.mark.timeout(120)
def test_the_probe_script_finds_every_request_refused():
    out = subprocess.run([sys.executable, "-m", "bridge.feedback.probe"], capture_output=True, text=True, timeout=100)
    assert out.returncode == 0, out.stdout + out.stderr[-2000:]
    assert out.stdout.count("refused 403  text/plain POST from another page (the curl)") == 2  # no token, token
    assert out.stdout.count("nothing stored") == 2 and out.stdout.count("accepted 200") == 2
    assert "NOT" not in out.stdout


def test_the_probe_fails_against_a_server_that_accepts_everything(capsys):
    class Open(http.server.BaseHTTPRequestHandler):
        def reply(self):
            self.send_response(200)
            self.send_header("Content-Length", "0")
            self.end_headers()

        do_GET = do_POST = reply

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Open)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        assert probe.main(["--url", f"http://127.0.0.1:{server.server_port}/?token=x"]) == 1
    finally:
        server.shutdown()
        server.server_close()
    out = capsys.readouterr().out
    assert "NOT REFUSED 200  text/plain POST from another page (the curl)" in out
    assert out.endswith("FAILED: the server accepts requests from other pages\n")
