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

A parallel sweep with forked workers (:mod:`hydra_plugins.ndf2hf_launcher.forked_workers`) has
one such child per slot, all started with the command: the parent's, and one per worker that
listens on a Unix socket in a private temporary folder (mode 0700, never a network address);
:func:`after_fork` connects worker ``k`` to its own (:meth:`FigureDrawer.client`). So the
children import matplotlib and build the kept figures on the cores that are idle while the
sweep's parent starts up, no slot imports matplotlib for its first job, and the slots and
their drawers share the cores as the work falls. The parent's reader threads start with their
first figure, so no thread runs at the fork.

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

    def __init__(self, *, workers: int = 0, address: str | None = None, warm: bool = False):
        self._proc: subprocess.Popen | None = None
        self._warm = warm  # the child draws the kept figures once to nowhere before the first request
        self._workers = workers  # the child forks a warm copy listening for each (a parallel sweep's)
        self.worker_addresses: list[str] = []  # their sockets, worker k's at k
        self.address = address  # a client's: the socket it connects to at its first figure
        self._sock = None
        self._out = self._in = None  # where requests go, where answers come from
        self._reader: threading.Thread | None = None
        self._lock = threading.Condition()
        self._answers: dict[int, str | None] = {}  # id -> None (written) or the error
        self._next = 0
        self._dead: str | None = None

    @property
    def _client(self) -> bool:
        """A connection to a running child (a forked worker's), not the child's owner."""
        return self.address is not None

    @classmethod
    def client(cls, address: str) -> "FigureDrawer":
        """A connection of this process to the running child listening at ``address``."""
        return cls(address=address)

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
        if self._dead is None and self._out is None:
            self._start()
        if self._dead is None and self._reader is None:  # with the first figure: none at a fork before
            self._reader = threading.Thread(target=self._read, name="ndf2hf-figure-drawer", daemon=True)
            self._reader.start()
        if self._dead is None:
            try:
                self._out.write(json.dumps({"id": i, "request": req}) + "\n")
                self._out.flush()
                return
            except (OSError, ValueError) as e:
                self._dead = f"child gone ({e})"
        self._answers[i] = self._dead

    def _start(self) -> None:
        if self._client:
            import socket

            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                self._sock.connect(self.address)
            except OSError as e:
                self._dead = f"could not connect to it ({e})"
                return
            self._out, self._in = self._sock.makefile("w", encoding="utf-8"), self._sock.makefile("r", encoding="utf-8")
            return
        from . import local_socket
        from .paths import PROJECT_ROOT, child_env

        args = [sys.executable, "-m", "pipelines.figure_drawer", *(["--warm"] if self._warm else [])]
        listeners = []
        try:
            for _ in range(self._workers):
                sock, path = local_socket.listen("ndf2hf-drawer-")
                listeners.append(sock)
                self.worker_addresses.append(path)
            fds = tuple(sock.fileno() for sock in listeners)
            if fds:
                args += ["--listen-fds", ",".join(map(str, fds))]
            self._proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
                                          env=child_env(), cwd=PROJECT_ROOT, pass_fds=fds)
        except OSError as e:
            self._dead = f"could not start it ({e})"
            self._remove_sockets()
            return
        finally:
            for sock in listeners:
                sock.close()  # the child's now
        self._out, self._in = self._proc.stdin, self._proc.stdout
        logger.debug("figure drawer: child %d started, %d copies for forked workers", self._proc.pid, self._workers)

    def _read(self) -> None:
        for line in self._in:
            try:
                msg = json.loads(line)
                i, err = int(msg["id"]), msg.get("error")
            except (ValueError, KeyError, TypeError):
                continue
            with self._lock:
                self._answers[i] = err
                self._lock.notify_all()
        with self._lock:  # EOF: the child is gone; what it did not answer is drawn by the waiters
            self._dead = self._dead or ("child closed the connection" if self._client
                                        else f"child exited ({self._proc.poll()})")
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
            if self._out is None and self._dead is None:
                self._start()

    @property
    def running(self) -> bool:
        if self._client:
            return self._dead is None
        return self._proc is not None and self._dead is None and self._proc.poll() is None

    def _wait_answered(self, timeout: float) -> None:
        with self._lock:
            self._lock.wait_for(lambda: self._dead is not None or len(self._answers) >= self._next, timeout=timeout)

    def forget(self) -> None:
        """In a forked process: drop this copy of the parent's connection without a word to the
        child (the parent's own stays open)."""
        for f in (self._out, self._in):  # this process's copies only (the buffers were flushed)
            try:
                if f is not None:
                    f.close()
            except (OSError, ValueError):
                pass
        self._proc = self._out = self._in = None
        self.worker_addresses = []  # the parent's to remove
        self._dead = "forgotten in a forked process"

    def close(self, timeout: float = 10.0) -> None:
        """Stop the child by its pid once it has answered every figure sent (at most ``timeout``
        seconds), so a process that never drew (a refused command line) leaves at once. A client
        closes its connection once answered, and the child goes on."""
        if self._client:
            if self._sock is not None:
                self._wait_answered(timeout)
                self._sock.close()
                self._sock = None
                self._dead = self._dead or "closed"
            return
        p = self._proc
        if p is not None and p.poll() is None:
            self._wait_answered(timeout)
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
        self._remove_sockets()

    def _remove_sockets(self) -> None:
        """The workers' sockets and their private folders."""
        from . import local_socket

        for path in self.worker_addresses:
            local_socket.remove(path)
        self.worker_addresses = []


_SHARED: FigureDrawer | None = None


def shared(*, warm: bool = False, workers: int = 0) -> FigureDrawer:
    """The process's drawer (one child for all the jobs this process runs; ``warm``: started at
    process start, it builds the kept figures before the first request; ``workers``: a warm copy
    for each of a parallel sweep's forked workers; when it is created now)."""
    global _SHARED
    if _SHARED is None:
        import atexit

        _SHARED = FigureDrawer(warm=warm, workers=workers)
        atexit.register(close_shared)  # runs after the recorder's finish_deferred (registered later)
    return _SHARED


def free_core() -> bool:
    """Whether this process may use a second core (its CPU affinity), the drawer's condition."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return cores >= 2


def start_early(argv: list[str], *, forked_slots: int = 0) -> None:
    """At process start: start the drawer when this command line's jobs will draw aside (a single
    run, a sweep on the basic launcher, or a parallel sweep whose ``forked_slots`` concurrent
    jobs run in this process and forked workers: then with a copy per worker, :func:`after_fork`)
    and a second core is free, so its imports overlap the parent's. Jobs use it when it is
    running (:func:`started`)."""
    from .cli import launcher_choice, split_argv

    multirun, overrides, leave = split_argv(argv)
    launcher = launcher_choice(overrides, "basic")
    if leave or not free_core():
        return
    if launcher == "basic":
        shared(warm=True).start()
    elif multirun and launcher == "parallel" and forked_slots >= 1:  # (1: every job in this process)
        shared(warm=True, workers=forked_slots - 1).start()


def started() -> bool:
    """Whether :func:`start_early` started the drawer (and it still runs), or, in a forked
    worker, :func:`after_fork` connected it."""
    return _SHARED is not None and _SHARED.running


def serves_forked_workers() -> bool:
    """Whether this process's drawer has copies for a parallel sweep's forked workers."""
    return started() and bool(_SHARED.worker_addresses)


def after_fork(k: int) -> None:
    """In a parallel sweep's forked worker ``k`` (0, 1, ...): a connection to its own copy of the
    parent's drawer (none when there is none)."""
    global _SHARED
    if _SHARED is None:
        return
    addresses = _SHARED.worker_addresses if _SHARED._dead is None else []  # (no poll(): not our child)
    _SHARED.forget()
    _SHARED = FigureDrawer.client(addresses[k]) if k < len(addresses) else None


def close_shared() -> None:
    global _SHARED
    if _SHARED is not None:
        _SHARED.close()
        _SHARED = None


# --- child side -----------------------------------------------------------------------------------
def warm_figures() -> None:
    """Draw the per-run figures once to nowhere, as a synthesis job draws them (an NDF with its
    caption and a title; a surface alone and beside a reference): their kept
    layouts, fonts and glyphs are then ready for the first job's, which a started-early drawer
    would otherwise build while that job waits (about 0.3-0.5 s here)."""
    import numpy as np

    from . import plotting
    from .figure_requests import BinnedNDF

    rng = np.random.default_rng(0)
    h, ref = rng.normal(size=(8, 8)), rng.normal(size=(8, 8))
    values = rng.random((9, 1))
    ndf = BinnedNDF(np.linspace(0.0, 90.0, 10), np.array([0.0, 360.0]), values / values.sum())  # not the core's
    for caption in (None, plotting.GGX_CAPTION):  # the two a job's NDF figure may have ("auto")
        plotting.write_ndf_png(os.devnull, ndf, ndf, mse=0.5, title="warm", caption=caption)
    plotting.write_heightfield_3d_png(os.devnull, h)
    plotting.write_heightfield_3d_png(os.devnull, h, reference=ref)


def _draw_lines(lines, out) -> None:
    """Draw each request line of ``lines``, answering ``{"id": i}`` (or with ``"error"``) on ``out``."""
    from . import plotting

    for line in lines:
        if not line.strip():
            continue
        i, err = None, None
        try:
            msg = json.loads(line)
            i = int(msg["id"])
            plotting.draw_request(msg["request"])
        except Exception as e:  # noqa: BLE001 - answered; the asking process draws it itself
            err = f"{type(e).__name__}: {e}"
        if i is not None:
            out.write(json.dumps({"id": i, "error": err}) + "\n")
            out.flush()


def _serve_worker(listener, drawer_pid: int) -> None:
    """A forked copy of the drawer: the connections of one parallel-sweep worker, one after
    another, until the drawer it was forked from is gone."""
    listener.settimeout(0.2)
    while os.getppid() == drawer_pid:
        try:
            conn, _ = listener.accept()
        except TimeoutError:
            continue
        except OSError:
            return
        conn.settimeout(None)
        with conn, conn.makefile("r", encoding="utf-8") as lines, conn.makefile("w", encoding="utf-8") as out:
            try:
                _draw_lines(lines, out)
            except OSError:  # that worker is gone
                pass


def serve(stdin=None, stdout=None, listeners=(), warm: bool = False) -> int:
    """Draw each request line of ``stdin`` and answer ``{"id": i}`` (or with ``"error"``) on
    ``stdout``, until ``stdin`` closes. ``warm``: :func:`warm_figures` first. ``listeners``
    (listening sockets, one per forked worker of a parallel sweep): once warm, a copy of this
    process is forked for each, serving that worker's connection (:func:`_serve_worker`)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group; the parent decides
    stdin = sys.stdin if stdin is None else stdin
    stdout = sys.stdout if stdout is None else stdout
    from . import plotting  # matplotlib, before any figure request
    from .cli import release_gc

    release_gc()  # matplotlib is in (held since this process began, see __main__)
    if warm:
        try:
            warm_figures()
        except Exception as e:  # noqa: BLE001 - only speed depends on it
            logger.warning("could not warm the figures: %s: %s", type(e).__name__, e)
    copies = []
    for k, listener in enumerate(listeners):  # no thread runs here: forking is safe
        pid = os.fork()
        if pid == 0:
            code = 0
            try:
                plotting.after_fork()
                for j, other in enumerate(listeners):
                    if j != k:
                        other.close()
                _serve_worker(listener, os.getppid())
            except BaseException:  # noqa: BLE001 - the worker draws what is left itself
                code = 1
            finally:
                os._exit(code)
        copies.append(pid)
        listener.close()

    def stop_copies() -> None:
        """The copies stopped by their pids and reaped: none outlives this process."""
        for pid in copies:
            try:
                os.kill(pid, signal.SIGTERM)  # their SIGTERM has its default action
            except OSError:
                pass
        for pid in copies:
            try:
                os.waitpid(pid, 0)
            except ChildProcessError:
                pass
        copies.clear()

    def on_sigterm(signum, frame):  # how the parent stops this process (FigureDrawer.close)
        stop_copies()
        os._exit(0)

    signal.signal(signal.SIGTERM, on_sigterm)  # after the forks: the copies keep the default
    try:
        _draw_lines(stdin, stdout)
    finally:
        stop_copies()
    return 0


if __name__ == "__main__":
    from pipelines.cli import hold_gc

    hold_gc()
    logging.basicConfig(level=logging.WARNING, format="[figure drawer] %(levelname)s %(message)s")
    _listeners = []
    if "--listen-fds" in sys.argv:
        import socket

        _fds = sys.argv[sys.argv.index("--listen-fds") + 1]
        _listeners = [socket.socket(fileno=int(fd)) for fd in _fds.split(",")]
    sys.exit(serve(listeners=_listeners, warm="--warm" in sys.argv))
