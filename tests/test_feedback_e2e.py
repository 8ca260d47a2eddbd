"""The labelling page in a real headless Chromium (Debian's, driven by Playwright): a phone taps, a keyboard presses.

Set ``FEEDBACK_SCREENSHOTS=docs`` to write the README's screenshots (``feedback_phone.png``, 390 × 844, and
``feedback_desktop.png``, 1280 × 800) there as well as into the test's temporary folder.
"""

import http.server
import os
import threading
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import pytest

from bridge.feedback.server import serve_in_background
from bridge.feedback.examples import example_pairs
from bridge.feedback.store import QueryStore

CHROMIUM = Path("/usr/bin/chromium")
if not CHROMIUM.exists():
    pytest.skip("needs Debian's Chromium at /usr/bin/chromium (apt-get install -y chromium; .ci/run installs it)",
                allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="needs the playwright package (pip install -e '.[test]')")

# Headless and quiet: no GPU, no sandbox (CI runs as root), nothing fetched from the network.
LAUNCH_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync"]
TOKEN = "an-e2e-test-token-0123456789"
PHONE = {"viewport": {"width": 390, "height": 844}, "device_scale_factor": 2, "is_mobile": True, "has_touch": True}
DESKTOP = {"viewport": {"width": 1280, "height": 800}}
pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=LAUNCH_ARGS, headless=True)
        yield browser
        browser.close()


def queue(path: Path, count: int) -> list[int]:
    store = QueryStore(path)
    ids = store.add(0, example_pairs(count, np.random.default_rng(3)))
    store.close()
    return ids


@pytest.fixture
def served(tmp_path):
    """A server on loopback (with a token) over a store of three real pairs: ``(url, store path, ids)``."""
    path = tmp_path / "feedback" / "queries.sqlite"
    ids = queue(path, 3)
    url, stop = serve_in_background(path, token=TOKEN)
    yield url, path, ids
    stop()


def open_page(browser, url: str, size: dict):
    page = browser.new_context(**size).new_page()
    page.set_default_timeout(15_000)
    page.goto(url)
    wait_for_pair(page, 1)
    return page


def wait_for_pair(page, query_id: int) -> None:
    """Until pair ``query_id`` is on screen with both animations loaded."""
    sync_api.expect(page.locator("#pair-title")).to_contain_text(f"pair {query_id},")
    for side in ("top", "bottom"):  # the page drops "loading" when the GIF has loaded, "broken" marks a failure
        sync_api.expect(page.locator(f"#frame-{side}")).to_have_class("frame")
        assert page.evaluate(f"document.getElementById('img-{side}').naturalWidth") == 640


def test_a_phone_answers_one_pair_by_tapping_and_one_by_keyboard(browser, served):
    url, path, ids = served
    page = open_page(browser, url, PHONE)
    assert page.evaluate("document.scrollingElement.scrollWidth") <= 390  # no horizontal scrolling
    for selector in (".answer", ".replay"):
        for box in (b.bounding_box() for b in page.locator(selector).all()):
            assert box["width"] >= 48 and box["height"] >= 48, (selector, box)
    top, bottom = (page.locator(f"#img-{side}").bounding_box() for side in ("top", "bottom"))
    assert bottom["y"] >= top["y"] + top["height"]  # stacked, top above bottom
    assert "0 answered · 3 pending" in page.locator("#progress").inner_text()

    page.locator('.answer[data-answer="top"]').tap()
    wait_for_pair(page, 2)
    page.keyboard.press("ArrowDown")
    wait_for_pair(page, 3)
    sync_api.expect(page.locator("#progress")).to_contain_text("2 answered · 1 pending")

    store = QueryStore(path)
    assert [(q.id, q.answer) for q in store.unconsumed_answers()] == [(ids[0], "top"), (ids[1], "bottom")]
    assert store.get(ids[0]).labeller.startswith("device-")
    store.close()


def test_the_page_waits_for_new_pairs_and_shows_them_when_they_come(browser, tmp_path):
    path = tmp_path / "queries.sqlite"
    url, stop = serve_in_background(path, token=TOKEN)
    try:
        page = browser.new_context(**DESKTOP).new_page()
        page.goto(url)
        sync_api.expect(page.locator("#empty")).to_be_visible()
        sync_api.expect(page.locator("#empty")).to_contain_text("Nothing to label right now")
        assert page.locator('.answer[data-answer="top"]').is_disabled()
        queue(path, 1)
        wait_for_pair(page, 1)  # the page polls every 3 s
        page.keyboard.press("=")
        sync_api.expect(page.locator("#empty")).to_be_visible()
        store = QueryStore(path)
        assert store.get(1).answer == "same"
        store.close()
    finally:
        stop()


def test_no_answer_can_be_given_before_both_pictures_are_shown_and_both_start_together(browser, served):
    url, path, ids = served
    page = browser.new_context(**DESKTOP).new_page()
    page.set_default_timeout(15_000)
    page.add_init_script("""
        window.revealed = {};  // side → when its picture was shown (performance.now())
        new MutationObserver((changes) => changes.forEach((c) => {
            if (c.target.className === "frame") window.revealed[c.target.id] = performance.now();
        })).observe(document, { subtree: true, attributeFilter: ["class"] });
    """)
    held = []  # the bottom picture's request, answered only when the test says so: a slow drawing
    page.route("**/media/*/bottom.gif", held.append)
    page.goto(url)
    sync_api.expect(page.locator("#frame-top")).to_have_class("frame held")  # drawn, but waits for the other
    sync_api.expect(page.locator("#frame-bottom")).to_have_class("frame loading")
    assert not page.locator("#img-top").is_visible()  # not shown alone: both start together
    for key in ("ArrowUp", "ArrowDown", "=", "?"):
        page.keyboard.press(key)
    for button in page.locator(".answer").all():
        assert button.is_disabled()
        button.click(force=True)  # a tap on a disabled button does nothing either
    page.wait_for_timeout(500)
    store = QueryStore(path)
    assert store.counts()["answered"] == 0

    held[0].continue_()
    wait_for_pair(page, 1)
    revealed = page.evaluate("window.revealed")
    assert set(revealed) == {"frame-top", "frame-bottom"}
    assert abs(revealed["frame-top"] - revealed["frame-bottom"]) < 1  # in the same task, so the same frame
    page.keyboard.press("r")  # a replay restarts both, again together, and answers stay open after it
    sync_api.expect(page.locator('.answer[data-answer="top"]')).to_be_enabled()
    page.keyboard.press("ArrowUp")
    sync_api.expect(page.locator("#pair-title")).to_contain_text("pair 2,")
    assert [(q.id, q.answer) for q in store.unconsumed_answers()] == [(ids[0], "top")]
    store.close()
    page.context.close()


HOSTILE_PAGE = """<!doctype html><title>cat pictures</title><script>
(async () => {
  const target = new URLSearchParams(location.search).get("target");
  const answer = JSON.stringify({ query_id: 1, answer: "bottom", labeller: "x" });
  for (const [type, body] of [["text/plain", answer], ["application/x-www-form-urlencoded", "query_id=1&answer=bottom"]]) {
    try {  // no-cors: the browser sends these without asking the server first
      await fetch(target + "api/answer", { method: "POST", mode: "no-cors", headers: { "Content-Type": type }, body });
    } catch (e) { /* the reply is withheld from this page: fine, it was sent */ }
  }
  const img = new Image();
  img.onload = () => { document.title = "picture shown"; };
  img.onerror = () => { document.title = "picture refused"; };
  img.src = target + "media/1/top.gif";
})();
</script>"""


def test_a_page_on_another_local_port_can_neither_answer_nor_show_a_pair(browser, tmp_path):
    """The report's attack from inside Chromium: another page on 127.0.0.1 posts answers and embeds a GIF."""
    path = tmp_path / "queries.sqlite"
    queue(path, 1)

    class Hostile(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            body = HOSTILE_PAGE.encode()
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    hostile = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Hostile)
    threading.Thread(target=hostile.serve_forever, daemon=True).start()
    url, stop = serve_in_background(path)  # the default: loopback and no token
    page = browser.new_context(**DESKTOP).new_page()
    failures = []
    page.on("requestfailed", lambda request: failures.append((urlsplit(request.url).path, request.failure)))
    try:
        page.goto(f"http://127.0.0.1:{hostile.server_port}/?target={url}")
        sync_api.expect(page).to_have_title("picture refused")
        # Both answers reached the server, whose reply (a 403, marked same-origin only) the browser withheld
        withheld = ("/api/answer", "net::ERR_BLOCKED_BY_RESPONSE.NotSameOrigin")
        assert failures.count(withheld) == 2, failures
        store = QueryStore(path)
        assert store.counts()["answered"] == 0 and not any((tmp_path / "media").iterdir())  # nothing stored, drawn
        store.close()
    finally:
        page.context.close()
        stop()
        hostile.shutdown()
        hostile.server_close()


def test_the_status_clears_as_soon_as_the_server_is_back(browser, tmp_path):
    path = tmp_path / "queries.sqlite"
    url, stop = serve_in_background(path, token=TOKEN)
    port = urlsplit(url).port
    page = browser.new_context(**PHONE).new_page()
    page.set_default_timeout(20_000)
    try:
        page.goto(url)
        sync_api.expect(page.locator("#empty")).to_be_visible()
        stop()  # the server goes away while the page polls for pairs
        sync_api.expect(page.locator("#status")).to_have_text("Cannot reach the server; trying again…")
        queue(path, 1)
        url, stop = serve_in_background(path, port=port, token=TOKEN)  # back, on the same address
        wait_for_pair(page, 1)
        sync_api.expect(page.locator("#status")).to_have_text("")  # no stale warning beside a working pair

        stop()  # and away again while an answer is on its way: it is retried until saved
        page.keyboard.press("ArrowDown")
        sync_api.expect(page.locator("#status")).to_contain_text("Not saved yet (no connection); retrying…")
        url, stop = serve_in_background(path, port=port, token=TOKEN)
        sync_api.expect(page.locator("#status")).to_have_text("Saved “Bottom” for pair 1.")
        store = QueryStore(path)
        assert store.get(1).answer == "bottom"
        store.close()
    finally:
        stop()
        page.context.close()


def test_screenshots_at_phone_and_desktop_size(browser, tmp_path):
    """Both layouts with a real pair, late enough in the animations to show the constructions."""
    docs = os.environ.get("FEEDBACK_SCREENSHOTS")
    folders = [tmp_path] + ([Path(docs)] if docs else [])
    path = tmp_path / "feedback" / "queries.sqlite"
    queue(path, 12)
    phone = {**PHONE, "device_scale_factor": 1}  # a 390 × 844 picture
    for name, size, show_outcome in (("phone", phone, False), ("desktop", DESKTOP, True)):
        url, stop = serve_in_background(path, token=TOKEN, show_outcome=show_outcome)
        try:
            page = open_page(browser, url, size)
            width = size["viewport"]["width"]
            assert page.evaluate("document.scrollingElement.scrollWidth") <= width
            if name == "desktop":  # the pair stacked, the answers in a column beside it, all in the window
                top = page.locator("#img-top").bounding_box()
                answers = page.locator("#answers").bounding_box()
                assert answers["x"] >= top["x"] + top["width"]
                assert page.evaluate("document.scrollingElement.scrollHeight") <= size["viewport"]["height"]
            if docs:  # both GIFs on their last frame (1.5 frames/s, then a 3 s hold)
                page.wait_for_timeout(3600)
            for folder in folders:
                folder.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(folder / f"feedback_{name}.png"))
            assert (tmp_path / f"feedback_{name}.png").stat().st_size > 20_000
            page.context.close()
        finally:
            stop()
