"""The animations are drawn in a child process (bridge.feedback.drawing): off this process's CPU, in order of need,
and never left running after the server, even when the server's process is killed."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import httpx2 as httpx
import numpy as np
import pytest
from PIL import Image

from bridge.feedback import drawing
from bridge.feedback.drawing import DrawingProcess
from bridge.feedback.examples import example_pairs
from bridge.feedback.media import GIF_SETTINGS
from bridge.feedback.server import serve_in_background
from bridge.feedback.store import QueryStore

SETTINGS = {**GIF_SETTINGS, "show_outcome": False, "show_gap": True}
pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def episodes():
    return [episode for pair in example_pairs(3, np.random.default_rng(1)) for episode in pair]


@pytest.fixture
def drawer():
    drawer = DrawingProcess()
    yield drawer
    drawer.close()


def running(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def drawing_processes() -> list[int]:
    """This process's children that are drawing processes."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except OSError:  # ended meanwhile
            continue
        if int(fields[1]) == os.getpid() and b"bridge.feedback.drawing" in cmdline and fields[0] != "Z":
            pids.append(int(stat.parent.name))
    return pids


def wait_until(condition, seconds: float = 10.0) -> bool:
    deadline = time.monotonic() + seconds
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def test_gifs_are_drawn_by_a_child_process_and_cost_this_one_no_cpu(drawer, episodes, tmp_path):
    cpu, wall = time.process_time(), time.perf_counter()
    futures = [drawer.submit(tmp_path / f"{i}.gif", e, SETTINGS, urgent=False) for i, e in enumerate(episodes)]
    paths = [future.result(timeout=60) for future in futures]
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    assert paths == [tmp_path / f"{i}.gif" for i in range(len(episodes))]
    for path, episode in zip(paths, episodes):
        assert Image.open(path).n_frames == len(episode) + 1
    assert cpu < 0.25 * wall, (cpu, wall)  # six GIFs, a few seconds of matplotlib, none of it here
    assert drawing_processes() == [drawer._process.pid] and drawer._process.pid != os.getpid()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)  # no partial files left


def test_a_picture_someone_waits_for_goes_before_prefetches_and_a_repeated_one_is_shared(drawer, episodes, tmp_path):
    done = []
    first = drawer.submit(tmp_path / "first.gif", episodes[0], SETTINGS, urgent=False)
    later = [drawer.submit(tmp_path / f"later{i}.gif", e, SETTINGS, urgent=False) for i, e in enumerate(episodes[1:4])]
    urgent = drawer.submit(tmp_path / "urgent.gif", episodes[4], SETTINGS, urgent=True)
    promoted = drawer.submit(tmp_path / "later2.gif", episodes[3], SETTINGS, urgent=True)
    assert promoted is later[2]  # queued already: the same job, now wanted first
    for name, future in [("first", first), ("urgent", urgent), *((f"later{i}", f) for i, f in enumerate(later))]:
        future.add_done_callback(lambda _, name=name: done.append(name))
    assert drawer.wait_idle(timeout=60) and drawer.queued() == 0
    assert done.index("urgent") < done.index("later0") and done.index("later2") < done.index("later0")


def test_a_failed_drawing_is_reported_and_the_next_one_still_drawn(drawer, episodes, tmp_path):
    bad = drawer.submit(tmp_path / "bad.gif", episodes[0], {**SETTINGS, "fps": 0}, urgent=True)
    with pytest.raises(RuntimeError, match=r"drawing bad.gif failed: ValueError: fps and hold_last must be > 0"):
        bad.result(timeout=60)
    assert drawer.submit(tmp_path / "good.gif", episodes[0], SETTINGS, urgent=True).result(timeout=60).exists()
    assert not (tmp_path / "bad.gif").exists()


def test_a_stuck_drawing_is_killed_and_the_next_one_gets_a_fresh_process(drawer, episodes, tmp_path, monkeypatch):
    monkeypatch.setattr(drawing, "JOB_SECONDS", 0.05)  # shorter than any drawing, even the child's start
    with pytest.raises(RuntimeError, match=r"the drawing process ended \(exit code -9\) while drawing slow.gif: "
                                           r"it took longer than 0.05 s"):
        drawer.submit(tmp_path / "slow.gif", episodes[0], SETTINGS, urgent=True).result(timeout=60)
    monkeypatch.setattr(drawing, "JOB_SECONDS", 120.0)
    assert drawer.submit(tmp_path / "next.gif", episodes[0], SETTINGS, urgent=True).result(timeout=60).exists()


def test_closing_drops_the_queue_ends_the_process_and_refuses_new_work(episodes, tmp_path):
    drawer = DrawingProcess()
    drawer.submit(tmp_path / "0.gif", episodes[0], SETTINGS, urgent=True).result(timeout=60)
    pid = drawer._process.pid
    queued = [drawer.submit(tmp_path / f"{i}.gif", e, SETTINGS, urgent=False) for i, e in enumerate(episodes[1:], 1)]
    drawer.close()
    assert not running(pid) and drawing_processes() == []
    assert sum(future.cancelled() for future in queued) >= len(queued) - 1  # all but the one in progress, if any
    with pytest.raises(RuntimeError, match="the drawing process is closed: the labelling server is stopping"):
        drawer.submit(tmp_path / "late.gif", episodes[0], SETTINGS, urgent=True)
    drawer.close()  # again: nothing to do


def test_stopping_the_server_ends_its_drawing_process(tmp_path):
    path = tmp_path / "queries.sqlite"
    QueryStore(path).add(0, example_pairs(1, np.random.default_rng(0)))
    url, stop = serve_in_background(path)
    try:
        assert httpx.get(url + "media/1/top.gif", timeout=60).headers["content-type"] == "image/gif"
        assert len(drawing_processes()) == 1
    finally:
        stop()
    assert wait_until(lambda: drawing_processes() == [])


def test_killing_the_servers_process_leaves_no_drawing_process_behind(tmp_path):
    """``kill -9`` of the training process: its drawing process sees its stdin close and ends."""
    script = textwrap.dedent(f"""
        import sys, time, numpy as np
        from pathlib import Path
        from bridge.feedback.drawing import DrawingProcess
        from bridge.feedback.examples import example_pairs
        from bridge.feedback.media import GIF_SETTINGS
        drawer = DrawingProcess()
        episode = example_pairs(1, np.random.default_rng(0))[0][0]
        settings = {{**GIF_SETTINGS, "show_outcome": False, "show_gap": True}}
        drawer.submit(Path({str(tmp_path)!r}) / "a.gif", episode, settings, urgent=True).result(timeout=60)
        for i in range(50):  # keep it busy when the kill comes
            drawer.submit(Path({str(tmp_path)!r}) / f"{{i}}.gif", episode, settings, urgent=False)
        print(drawer._process.pid, flush=True)
        time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        assert running(child)
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    assert wait_until(lambda: not running(child)), f"drawing process {child} outlived its parent"
    assert not list(tmp_path.glob(".*.gif"))  # the GIF in progress was finished or removed, not left half-written
