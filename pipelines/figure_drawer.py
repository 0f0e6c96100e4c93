"""The per-run figures of a sequential sweep, drawn in a second process while the next job runs.

A sweep on Hydra's basic launcher runs its jobs one after another on one core. Of an 8x8 job's
0.46 s, its two figures (``ndf.png``, ``heightfield_3d.png``) take 0.17 s of CPU that need not be
on that core. :class:`FigureDrawer` starts ``python -m pipelines.figure_drawer`` once (it imports
matplotlib and :mod:`pipelines.plotting` only), sends it the figures as plain requests
(:func:`pipelines.figure_requests.ndf_png_request`, one JSON line each on its stdin) and reads one line
back per figure written. The child draws with the same kept figures as the parent would: the PNGs
are pixel for pixel the same (``tests/test_figure_drawer.py``).

A job hands its :class:`Batch` to its run recorder (:meth:`pipelines.recorder.RunRecorder.finish_later`),
which ends the run FINISHED only once the batch's files are written and recorded: a FINISHED run
has every artifact. Nothing depends on the child but speed: should it fail, be refused a figure
or vanish, the parent draws what is missing itself, and a batch's figures are waited for at the
latest when the sweep ends (or the process exits, interrupted or not). The child ignores Ctrl-C
(the parent decides when to stop); the parent stops it by its own pid once every figure sent is
answered, or it leaves when its stdin closes.

Messages are JSON (never pickles), parsed by the child with :func:`json.loads` only.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import threading
from pathlib import Path
from typing import Iterable, Mapping

logger = logging.getLogger(__name__)


class Batch:
    """Figures submitted together (one run's); :meth:`wait` returns their paths once written."""

    def __init__(self, drawer: "FigureDrawer", ids: list[int], requests: list[dict]):
        self._drawer, self._ids, self._requests = drawer, ids, requests
        self.drawn_here: int | None = None  # after wait(): how many the parent had to draw

    def joined(self, other: "Batch") -> "Batch":
        """One batch of this one's figures and ``other``'s (the same drawer's, neither waited for)."""
        if other._drawer is not self._drawer or self.drawn_here is not None or other.drawn_here is not None:
            raise ValueError("only batches of one drawer, neither waited for, can be joined")
        return Batch(self._drawer, self._ids + other._ids, self._requests + other._requests)

    def done(self) -> bool:
        """Whether the child has answered every figure of the batch (written or refused)."""
        return self.drawn_here is not None or self._drawer._answered(self._ids)

    def wait(self) -> list[Path]:
        """Block until every figure is written (drawing here whatever the child did not); their paths."""
        if self.drawn_here is None:
            errors = self._drawer._wait(self._ids)
            for req, err in zip(self._requests, errors):
                if err is not None:
                    from . import plotting  # matplotlib, only now

                    logger.warning("figure drawer: %s not drawn there (%s); drawing it here", req["path"], err)
                    plotting.draw_request(req)
            self.drawn_here = sum(err is not None for err in errors)
        return [Path(r["path"]) for r in self._requests]


class FigureDrawer:
    """One child process drawing figure requests (see the module docstring); started at the
    first :meth:`submit`."""

    def __init__(self):
        self._proc: subprocess.Popen | None = None
        self._lock = threading.Condition()
        self._answers: dict[int, str | None] = {}  # id -> None (written) or the error
        self._next = 0
        self._dead: str | None = None

    # --- parent side ----------------------------------------------------------------------------
    def submit(self, requests: Iterable[Mapping]) -> Batch:
        """Send figure requests to the child (non-blocking); draw them here if it cannot take them."""
        requests = [dict(r) for r in requests]
        ids = []
        with self._lock:
            for req in requests:
                i = self._next
                self._next += 1
                ids.append(i)
                self._send(i, req)
        return Batch(self, ids, requests)

    def _send(self, i: int, req: dict) -> None:
        if self._dead is None and self._proc is None:
            self._start()
        if self._dead is None:
            try:
                self._proc.stdin.write(json.dumps({"id": i, "request": req}) + "\n")
                self._proc.stdin.flush()
                return
            except (OSError, ValueError) as e:
                self._dead = f"child gone ({e})"
        self._answers[i] = self._dead

    def _start(self) -> None:
        root = str(Path(__file__).resolve().parent.parent)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)}
        try:
            self._proc = subprocess.Popen([sys.executable, "-m", "pipelines.figure_drawer"], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, text=True, bufsize=1, env=env, cwd=root)
        except OSError as e:
            self._dead = f"could not start it ({e})"
            return
        threading.Thread(target=self._read, name="ndf2hf-figure-drawer", daemon=True).start()
        logger.debug("figure drawer: child %d started", self._proc.pid)

    def _read(self) -> None:
        for line in self._proc.stdout:
            try:
                msg = json.loads(line)
                i, err = int(msg["id"]), msg.get("error")
            except (ValueError, KeyError, TypeError):
                continue
            with self._lock:
                self._answers[i] = err
                self._lock.notify_all()
        with self._lock:  # EOF: the child is gone; what it did not answer is drawn by the waiters
            self._dead = self._dead or f"child exited ({self._proc.poll()})"
            for i in range(self._next):
                self._answers.setdefault(i, self._dead)
            self._lock.notify_all()

    def _answered(self, ids: list[int]) -> bool:
        with self._lock:
            return all(i in self._answers for i in ids)

    def _wait(self, ids: list[int]) -> list[str | None]:
        with self._lock:
            self._lock.wait_for(lambda: all(i in self._answers for i in ids))
            return [self._answers[i] for i in ids]

    def start(self) -> None:
        """Start the child now (it imports matplotlib while the caller goes on)."""
        with self._lock:
            if self._proc is None and self._dead is None:
                self._start()

    @property
    def running(self) -> bool:
        return self._proc is not None and self._dead is None and self._proc.poll() is None

    def close(self, timeout: float = 10.0) -> None:
        """Stop the child by its pid once it has answered every figure sent (at most ``timeout``
        seconds), so a process that never drew (a refused command line) leaves at once."""
        p = self._proc
        if p is None or p.poll() is not None:
            return
        with self._lock:
            self._lock.wait_for(lambda: self._dead is not None or len(self._answers) >= self._next, timeout=timeout)
        try:
            p.stdin.close()
        except OSError:
            pass
        p.terminate()
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


_SHARED: FigureDrawer | None = None


def shared() -> FigureDrawer:
    """The process's drawer (one child for all the jobs of a sweep)."""
    global _SHARED
    if _SHARED is None:
        import atexit

        _SHARED = FigureDrawer()
        atexit.register(close_shared)  # runs after the recorder's finish_deferred (registered later)
    return _SHARED


def free_core() -> bool:
    """Whether this process may use a second core (its CPU affinity), the drawer's condition."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return cores >= 2


def start_early(argv: list[str]) -> None:
    """At process start: start the drawer when this command line's jobs will draw aside (a single
    run, or a sweep on the basic launcher) and a second core is free, so its imports overlap the
    parent's. Jobs use it when it is running (:func:`started`)."""
    from .cli import launcher_choice, split_argv

    multirun, overrides, leave = split_argv(argv)
    launcher = launcher_choice(overrides, "basic")
    if leave or launcher != "basic" or not free_core():
        return
    shared().start()


def started() -> bool:
    """Whether :func:`start_early` started the drawer (and it still runs)."""
    return _SHARED is not None and _SHARED.running


def close_shared() -> None:
    global _SHARED
    if _SHARED is not None:
        _SHARED.close()
        _SHARED = None


# --- child side -----------------------------------------------------------------------------------
def serve(stdin=None, stdout=None) -> int:
    """Draw each request line of ``stdin`` and answer ``{"id": i}`` (or with ``"error"``) on ``stdout``."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group; the parent decides
    stdin = sys.stdin if stdin is None else stdin
    stdout = sys.stdout if stdout is None else stdout
    from . import plotting
    from .cli import release_gc

    release_gc()  # matplotlib is in (held since this process began, see __main__)

    for line in stdin:  # until the parent closes it (or stops this process)
        if not line.strip():
            continue
        i, err = None, None
        try:
            msg = json.loads(line)
            i = int(msg["id"])
            plotting.draw_request(msg["request"])
        except Exception as e:  # noqa: BLE001 - answered; the parent draws it itself
            err = f"{type(e).__name__}: {e}"
        if i is not None:
            stdout.write(json.dumps({"id": i, "error": err}) + "\n")
            stdout.flush()
    return 0


if __name__ == "__main__":
    from pipelines.cli import hold_gc

    hold_gc()
    logging.basicConfig(level=logging.WARNING, format="[figure drawer] %(levelname)s %(message)s")
    sys.exit(serve())
