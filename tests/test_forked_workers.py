"""The parallel launcher's forked workers (hydra_plugins/ndf2hf_launcher/forked_workers.py): jobs
run in the children and their answers come back, a job's exception or interrupt is raised in the
parent, a worker that dies is named, nothing is left behind, and a child never uses the store
connection its parent holds (pipelines.tracking.before_fork). WorkerDied is matched as the
RuntimeError it is: Hydra's plugin scan may import the launcher's modules a second time."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from hydra_plugins.ndf2hf_launcher.forked_workers import ForkedWorkers, fork_unsafe


def _gone(pid: int) -> bool:
    try:
        os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:
        return True  # reaped: not a child any more
    return False


def _job(idx, overrides):
    if overrides == ["raise"]:
        raise ValueError(f"job {idx} failed")
    if overrides == ["interrupt"]:
        raise KeyboardInterrupt
    return idx, overrides, os.getpid()


def test_jobs_run_in_the_children_and_their_answers_come_back():
    workers = ForkedWorkers(2, _job)
    pids = workers.pids()
    try:
        assert len(set(pids)) == 2 and os.getpid() not in pids
        for k in (0, 1):
            idx, overrides, pid = workers.run(k, 10 + k, ("seed=1", "x=2"))
            assert (idx, overrides, pid) == (10 + k, ["seed=1", "x=2"], pids[k])
        with pytest.raises(ValueError, match="job 3 failed"):
            workers.run(0, 3, ["raise"])
        with pytest.raises(KeyboardInterrupt):  # the job's interrupt reaches the parent; the worker leaves
            workers.run(1, 4, ["interrupt"])
        with pytest.raises(RuntimeError, match=f"worker {pids[1]} ended during job #5"):  # WorkerDied
            workers.run(1, 5, [])
    finally:
        workers.release()
    assert all(_gone(pid) for pid in pids)


def test_a_killed_worker_is_named_and_reaped():
    workers = ForkedWorkers(1, _job)
    (pid,) = workers.pids()
    os.kill(pid, signal.SIGKILL)
    with pytest.raises(RuntimeError, match=f"worker {pid} ended during job #0"):  # WorkerDied
        workers.run(0, 0, [])
    workers.release()
    assert _gone(pid)


def test_no_fork_while_another_thread_runs():
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, name="busy-thread")
    t.start()
    try:
        assert "busy-thread" in (fork_unsafe() or "")
    finally:
        stop.set()
        t.join()
    assert "busy-thread" not in (fork_unsafe() or "")  # (other tests' threads may still run in this process)


def test_a_forked_child_never_uses_its_parents_store_connection(tmp_path):
    """SQLAlchemy's pool is copied into the child with the parent's open sqlite connection in it;
    the guard makes the child open its own, and the parent's goes on working."""
    import sqlalchemy

    from pipelines import tracking

    engine = sqlalchemy.create_engine(f"sqlite:///{tmp_path / 'store.db'}")
    with engine.connect() as c:  # made before the guard, kept in the pool
        c.execute(sqlalchemy.text("CREATE TABLE t (a INTEGER)"))
        c.commit()
        parent_connection = id(c.connection.dbapi_connection)
    tracking.before_fork()

    def in_child(idx, overrides):
        with engine.connect() as c:
            c.execute(sqlalchemy.text("INSERT INTO t VALUES (:a)"), {"a": idx})
            c.commit()
            return c.connection._connection_record.info.get("ndf2hf_pid")

    workers = ForkedWorkers(1, in_child)
    (child,) = workers.pids()
    try:
        made_by = workers.run(0, 7, [])
    finally:
        workers.release()
    assert made_by == child  # the child's own connection (the parent's was made here, or before the guard)
    with engine.connect() as c:  # the parent's connection, still its own and working
        assert id(c.connection.dbapi_connection) == parent_connection
        assert c.execute(sqlalchemy.text("SELECT a FROM t")).scalars().all() == [7]


class _LateRun:
    """A run whose last files are written elsewhere (as a figure drawer's) and are in at ``ready_at``
    (``time.monotonic``, one clock for every process); it ends by writing its status to ``marker``."""

    def __init__(self, ready_at: float, marker: str) -> None:
        self.ready_at, self.marker, self._later, self.run_id = ready_at, marker, self, "late"

    def done(self) -> bool:
        return time.monotonic() >= self.ready_at

    def _finish_later_files(self) -> None:
        pass

    def end(self, status: str, quiet: bool = False) -> None:
        with open(self.marker, "w") as f:
            f.write(status)


def _late_job(idx, overrides):
    from pipelines import recorder

    recorder._defer(_LateRun(time.monotonic() + 0.3, overrides[0]))
    return idx


def test_an_idle_worker_ends_its_runs_once_their_files_are_in(tmp_path):
    """A worker's run left to end once its figures are drawn ends FINISHED as soon as they are,
    while the worker waits for its next job (it used to wait for that job, or the sweep's end)."""
    marker = tmp_path / "ended"
    workers = ForkedWorkers(1, _late_job)
    try:
        assert workers.run(0, 7, [str(marker)]) == 7
        deadline = time.monotonic() + 15
        while not marker.exists() and time.monotonic() < deadline:  # no next job, no release yet
            time.sleep(0.05)
        assert marker.exists() and marker.read_text() == "FINISHED"
        assert workers.run(0, 8, [str(tmp_path / "again")]) == 8  # the worker still takes jobs
    finally:
        workers.release()
    assert (tmp_path / "again").read_text() == "FINISHED"  # and ends what is left as it leaves
