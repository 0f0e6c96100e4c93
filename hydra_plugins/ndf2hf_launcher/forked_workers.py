"""The parallel launcher's workers forked from the sweep's parent: warm at no cost.

A worker started afresh imports the pipeline (MLflow, numba, matplotlib) and opens the store
before its first job: about 3.5 CPU-s on the core the parent's own start-up needs too. A worker
forked when the parent is about to run its first job has all of that already, copy-on-write, and
starts its first job at once. Each :class:`ForkedWorkers` child runs the jobs its slot sends it
over a pipe (``(idx, overrides)``, pickled by the parent) and sends back the job's
``JobReturn`` (cloudpickled), until the pipe closes.

Forking is only done when it is safe (:func:`fork_unsafe`): POSIX, and no thread but the main
one (a lock held by another thread at the fork would stay held in the child). The child never
uses the parent's store connections, HTTP sessions or figure drawers (:func:`pipelines.tracking.before_fork`,
:func:`~pipelines.tracking.after_fork`, :func:`pipelines.figure_drawer.after_fork`),
SIGTERM has its default action again (a job installs its own), and the child ends with
``os._exit`` once its pipe closes: the parent's exit handlers (its sweep's end among them) never
run there.
"""

import logging
import os
import pickle
import signal
import sys
import threading

log = logging.getLogger(__name__)


class WorkerDied(RuntimeError):
    """A forked worker ended without answering (killed, or it crashed)."""


def fork_unsafe() -> str | None:
    """Why this process may not fork its workers now, or None when it may."""
    if not hasattr(os, "fork"):
        return "os.fork is not available here"
    others = [t.name for t in threading.enumerate() if t is not threading.main_thread()]
    if others:
        return f"threads are running ({', '.join(others)})"
    return None


class ForkedWorkers:
    """``n`` children forked now, each running ``run(idx, overrides) -> JobReturn`` for the jobs
    :meth:`run` sends it. Fork before starting any thread (:func:`fork_unsafe`). The launcher's
    worker pool: ``run(k, idx, overrides)``, ``pids()``, ``release()`` and ``stop()``."""

    def __init__(self, n: int, run) -> None:
        from pipelines import tracking

        tracking.before_fork()
        for stream in (sys.stdout, sys.stderr):  # else what they hold would be written twice
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        self._children: list[tuple[int, object, object]] = []  # (pid, to the child, from the child)
        try:
            for k in range(n):
                self._children.append(self._fork(run, k))
        except BaseException:
            self.release()
            raise

    def _fork(self, run, k: int):
        job_r, job_w = os.pipe()
        ret_r, ret_w = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: never returns
            code = 1
            try:
                for _, to_child, from_child in self._children:  # the pipes of earlier siblings
                    to_child.close()
                    from_child.close()
                os.close(job_w)
                os.close(ret_r)
                code = _serve(os.fdopen(job_r, "rb"), os.fdopen(ret_w, "wb"), run, k)
            finally:
                from pipelines.cli import exit_now

                exit_now(code)  # the streams flushed; no exit handler of the parent's runs here
        os.close(job_r)
        os.close(ret_w)
        return pid, os.fdopen(job_w, "wb"), os.fdopen(ret_r, "rb")

    def pids(self) -> list[int]:
        return [pid for pid, _, _ in self._children]

    def run(self, k: int, idx: int, overrides) -> object:
        """Job ``idx`` in worker ``k`` (one caller per worker at a time); its ``JobReturn``, or
        the job's interrupt (or another exception the job let out of Hydra's ``run_job``) raised
        here; :class:`WorkerDied` when the worker ended without answering."""
        pid, to_child, from_child = self._children[k]
        try:
            pickle.dump((idx, list(overrides)), to_child)
            to_child.flush()
            ok, value = pickle.load(from_child)  # our own child's answer, over our own pipe
        except (EOFError, OSError, pickle.UnpicklingError) as e:
            raise WorkerDied(f"worker {pid} ended during job #{idx} ({type(e).__name__})") from None
        if not ok:
            raise value
        return value

    def release(self) -> None:
        """The sweep is done: close the pipes (an idle worker then leaves) and reap the workers."""
        self._shutdown(kill=False)

    def stop(self) -> None:
        """After an interrupt: a SIGKILL to each worker (by its pid), then reap them."""
        self._shutdown(kill=True)

    def _shutdown(self, *, kill: bool, timeout: float = 10.0) -> None:
        import time

        for pid, to_child, from_child in self._children:
            if kill:
                _signal(pid, signal.SIGKILL)
            for f in (to_child, from_child):
                try:
                    f.close()
                except OSError:
                    pass
        deadline = time.monotonic() + timeout
        for pid, _, _ in self._children:
            while True:
                try:
                    done, _ = os.waitpid(pid, os.WNOHANG)
                except ChildProcessError:
                    break
                if done:
                    break
                if time.monotonic() > deadline:
                    _signal(pid, signal.SIGKILL)
                    deadline = time.monotonic() + timeout
                time.sleep(0.01)
        self._children = []


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except OSError:
        pass


def _serve(jobs, answers, run, k: int) -> int:
    """Worker ``k``'s loop: a job per message, its answer back; 0 once the parent closes the pipe."""
    import random

    from pipelines import figure_drawer, tracking
    from pipelines.recorder import finish_deferred

    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # as in a fresh worker (a job installs its own)
    random.seed()
    tracking.after_fork()
    figure_drawer.after_fork(k)  # its own figure drawer, if the command started one for it
    try:
        return _serve_jobs(jobs, answers, run)
    finally:  # interrupted or not: the runs whose figures the drawer was drawing end recorded
        finish_deferred(block=True)
        figure_drawer.close_shared()


def _next_job(jobs):
    """The parent's next message; while none has come, the runs whose figures a drawer was
    drawing end as soon as those are in (:func:`pipelines.recorder.finish_deferred`), not at
    the next job. The pipe is empty between messages (the parent sends a job only once the last
    one's answer is in), so a look at its descriptor tells whether one is there."""
    import select

    from pipelines.recorder import POLL_S, finish_deferred

    while finish_deferred() and not select.select([jobs], [], [], POLL_S)[0]:
        pass
    return pickle.load(jobs)  # from the parent, over its own pipe


def _serve_jobs(jobs, answers, run) -> int:
    import cloudpickle

    while True:
        try:
            idx, overrides = _next_job(jobs)
        except EOFError:
            break
        except KeyboardInterrupt:  # Ctrl-C to the group while idle
            return 130
        try:
            answer = (True, run(idx, overrides))
        except BaseException as e:  # noqa: BLE001 - the job's interrupt, or what Hydra let out: to the parent
            answer = (False, e)
        try:
            data = cloudpickle.dumps(answer)
        except Exception as e:  # noqa: BLE001 - say what could not be sent
            answer = (False, WorkerDied(f"job #{idx}'s answer could not be sent ({type(e).__name__}: {e})"))
            data = cloudpickle.dumps(answer)
        try:
            answers.write(data)
            answers.flush()
        except (OSError, ValueError):
            return 1
        if not answer[0]:
            return 130 if isinstance(answer[1], KeyboardInterrupt) else 1
    logging.shutdown()
    return 0
