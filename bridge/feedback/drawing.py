"""Drawing the animations in a separate process, so that a labelling server inside the training costs it no CPU.

Drawing a GIF takes about half a second of matplotlib; done in the training process, it takes the GIL from
the training loop. :class:`DrawingProcess` queues the jobs and hands them, one at a time, to one child process,
``python -m bridge.feedback.drawing``, over its stdin (a JSON line per job; a JSON line back once the GIF is
on disk). A :mod:`multiprocessing` pool would have been shorter, but its spawned workers import the parent's
main script again, which for the training is torch and all (about 4 s and 340 MB); this child imports only the
simulator and matplotlib. It ends when its stdin closes or its parent goes, so a training process that is
stopped, even by ``kill -9``, leaves no drawing process behind.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import Future
from pathlib import Path

from bridge.sim.episode import Episode

log = logging.getLogger(__name__)

JOB_SECONDS = 120.0  # a drawing takes about 0.5 s; one that takes this long is stuck, and its process is killed
CLOSE_SECONDS = 5.0  # how long close() lets the drawing in progress finish before killing the process
NICENESS = 10  # where cores are short, the training goes first; the child still gets every idle core
PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the folder holding ``bridge``: the child imports this copy


@dataclasses.dataclass
class _Job:
    path: Path
    task: dict
    future: Future


class DrawingProcess:
    """A queue of GIFs to draw, each by one child process that starts with the first job.

    A job wanted now (a page is waiting for it) goes before prefetches; a job for a file that is already
    queued or being drawn shares that job's future.
    """

    def __init__(self):
        self._changed = threading.Condition()
        self._urgent: dict[Path, _Job] = {}  # both queues keep insertion order: oldest first
        self._later: dict[Path, _Job] = {}
        self._current: _Job | None = None
        self._thread: threading.Thread | None = None
        self._process: subprocess.Popen | None = None
        self._closed = False

    def submit(self, path: Path, episode: Episode, settings: dict, *, urgent: bool) -> Future:
        """Queue the drawing of ``episode`` into ``path`` (written atomically); its future resolves to ``path``.

        Args:
            path: the GIF to write.
            episode: what to draw.
            settings: keyword arguments of :func:`~bridge.sim.render.render_episode`.
            urgent: a page is waiting: draw it before any prefetch.

        Raises:
            RuntimeError: once :meth:`close` has been called.
        """
        with self._changed:
            if self._closed:
                raise RuntimeError("the drawing process is closed: the labelling server is stopping")
            job = self._job_for(path)
            if job is None:
                job = _Job(path, {"episode": episode.to_dict(), "path": str(path), "settings": settings}, Future())
                (self._urgent if urgent else self._later)[path] = job
            elif urgent and path in self._later:
                self._urgent[path] = self._later.pop(path)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="gif-drawing", daemon=True)
                self._thread.start()
            self._changed.notify_all()
            return job.future

    def _job_for(self, path: Path) -> _Job | None:
        if self._current is not None and self._current.path == path:
            return self._current
        return self._urgent.get(path) or self._later.get(path)

    def queued(self) -> int:
        """Jobs waiting or in progress."""
        with self._changed:
            return len(self._urgent) + len(self._later) + (self._current is not None)

    def wait_idle(self, timeout: float) -> bool:
        """Wait until every queued job is done; ``False`` if ``timeout`` seconds passed first."""
        with self._changed:
            return self._changed.wait_for(lambda: not (self._urgent or self._later or self._current), timeout)

    def close(self) -> None:
        """Drop the queued jobs, let the one in progress finish (:data:`CLOSE_SECONDS` at most) and end the child."""
        with self._changed:
            if self._closed:
                return
            self._closed = True
            for job in (*self._urgent.values(), *self._later.values()):
                job.future.cancel()
            self._urgent.clear()
            self._later.clear()
            self._changed.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=CLOSE_SECONDS)
        process = self._process
        if process is not None and process.poll() is None:  # stuck in a drawing: do not wait for it
            process.kill()
            process.wait()

    def _run(self) -> None:
        """The queue's thread: hand the jobs to the child one by one, until closed."""
        while True:
            with self._changed:
                self._changed.wait_for(lambda: self._closed or self._urgent or self._later)
                if self._closed:
                    break
                queue = self._urgent or self._later
                job = self._current = queue.pop(next(iter(queue)))
            if job.future.set_running_or_notify_cancel():
                try:
                    job.future.set_result(self._draw(job))
                except Exception as err:  # reported to whoever waits for the picture
                    job.future.set_exception(err)
            with self._changed:
                self._current = None
                self._changed.notify_all()
        self._end_process()

    def _draw(self, job: _Job) -> Path:
        process = self._process if self._process is not None and self._process.poll() is None else self._start()
        expired = threading.Event()

        def kill_if_stuck() -> None:
            expired.set()
            process.kill()

        timer = threading.Timer(JOB_SECONDS, kill_if_stuck)
        timer.start()
        try:
            process.stdin.write(json.dumps(job.task) + "\n")
            process.stdin.flush()
            line = process.stdout.readline()
        except (OSError, ValueError):  # the child died before reading: a broken pipe
            line = ""
        finally:
            timer.cancel()
        if not line:
            code = process.wait()
            self._process = None
            raise RuntimeError(f"the drawing process ended (exit code {code}) while drawing {job.path.name}"
                               + (f": it took longer than {JOB_SECONDS:g} s" if expired.is_set() else ""))
        reply = json.loads(line)
        if reply.get("error"):
            raise RuntimeError(f"drawing {job.path.name} failed: {reply['error']}")
        return job.path

    def _start(self) -> subprocess.Popen:
        env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join(
            [str(PACKAGE_ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
        for threads in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            env.setdefault(threads, "1")  # one core at most, whatever the machine has
        started = time.perf_counter()
        # A session of its own: the Ctrl-C meant for the server does not reach it (the server ends it).
        self._process = subprocess.Popen(
            [sys.executable, "-m", "bridge.feedback.drawing"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            text=True, encoding="utf-8", bufsize=1, env=env, start_new_session=True)
        log.debug("drawing process %d started in %.2f s", self._process.pid, time.perf_counter() - started)
        return self._process

    def _end_process(self) -> None:
        process, self._process = self._process, None
        if process is None:
            return
        process.stdin.close()  # the child's end of input: it exits
        try:
            process.wait(timeout=CLOSE_SECONDS)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        process.stdout.close()


# ---------------------------------------------------------------------------------------------- the child
_partial: Path | None = None  # the file being written, removed if the process must end in the middle


def draw(episode: Episode, path: Path, settings: dict) -> None:
    """Write ``episode``'s GIF to ``path`` atomically: a reader sees the whole file or none."""
    global _partial
    from bridge.sim.render import render_episode  # matplotlib: only in the drawing process

    _partial = path.with_name(f".{path.stem}.{os.getpid()}.gif")
    try:
        render_episode(episode.replay(), _partial, **settings)
        os.replace(_partial, path)
    finally:
        _partial.unlink(missing_ok=True)
        _partial = None


def _exit_with_parent(parent: int) -> None:
    # stdin's end of file covers a parent that dies; this covers one whose pipe a forked grandchild still holds.
    while os.getppid() == parent:
        time.sleep(1.0)
    partial = _partial
    if partial is not None:
        partial.unlink(missing_ok=True)
    os._exit(0)


def main() -> None:
    """The child: draw each job read from stdin, reply on stdout, end at the end of input."""
    replies = os.fdopen(os.dup(1), "w", encoding="utf-8", buffering=1)
    os.dup2(2, 1)  # whatever a library prints goes to stderr and cannot garble the replies
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()
    if hasattr(os, "nice"):
        os.nice(NICENESS)
    for line in sys.stdin:
        job = json.loads(line)
        try:
            draw(Episode.from_dict(job["episode"]), Path(job["path"]), job["settings"])
            reply = {"path": job["path"]}
        except Exception as err:  # one bad episode must not end the process that draws the others
            reply = {"path": job["path"], "error": f"{type(err).__name__}: {err}"}
        try:
            replies.write(json.dumps(reply) + "\n")
        except BrokenPipeError:  # the parent has gone: nobody to tell, nothing more to draw
            break
    os._exit(0)  # not sys.exit: closing the dead pipe at shutdown would raise again


if __name__ == "__main__":
    main()
