"""``hydra/launcher=parallel``: a sweep's jobs on this machine's cores, the parent process one of them.

Hydra's joblib launcher leaves the parent idle while ``n_jobs`` loky workers each import the
whole pipeline (MLflow, numba, matplotlib: about 3.5 CPU-s) beside the parent's own start-up: on
two cores, 10 CPU-s before the first job. Here the parent is one of the ``n_jobs`` slots and runs
jobs in-process (it has imported everything already); ``n_jobs - 1`` loky workers, started and
warmed at process start by :mod:`pipelines.warm_workers`, run the others. On two cores one worker
imports on the second core while the parent starts up on the first. Jobs are handed out one at a
time, in order, to whichever slot is free, so the slots finish together.

A job runs as under Hydra's joblib launcher, through the plugin's ``execute_job`` (the job's
config composed from the sweep's, ``hydra.job.id`` and ``num`` set, Hydra's ``run_job``), in the
parent or in a worker. What every job shares (Hydra's context and config, the task function,
Hydra's singletons) is cloudpickled once, before the first job runs, and unpickled once per worker.

Ctrl-C reaches the whole process group: the parent's job and the workers' jobs end KILLED with
their best heightfield, and no further job starts. The parent then waits for its workers' runs to
be recorded (a worker still busy after :data:`GRACE_S` gets a SIGTERM, by its pid: a SIGTERM sent
to the parent alone ends the workers' jobs the same way) and ends them, and the interrupt goes on
to Hydra and the sweep's end (its parent run KILLED).

Options (:class:`ParallelLauncherConf`): ``n_jobs`` (concurrent jobs, the parent's included; -1 =
every core) and ``verbose`` (> 0: a line as each job ends).
"""

# No ``from __future__ import annotations`` here: Hydra's plugin scan imports this module without
# registering it in sys.modules, where the dataclass below would look its string annotations up.
import logging
import os
import signal
import threading
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hydra.core.config_store import ConfigStore
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, configure_log, filter_overrides, setup_globals
from hydra.plugins.launcher import Launcher

log = logging.getLogger(__name__)

#: Seconds the parent gives its busy workers, after an interrupt, to record their runs on their
#: own (Ctrl-C reached them too) before it sends them a SIGTERM; then :data:`RECORD_S` more.
GRACE_S = 3.0
RECORD_S = 60.0


@dataclass
class ParallelLauncherConf:
    """The options of ``hydra/launcher=parallel`` (conf/hydra/launcher/parallel.yaml sets them)."""

    _target_: str = "hydra_plugins.ndf2hf_launcher.parallel_launcher.ParallelLauncher"
    #: concurrent jobs, the parent process's own included; -1 = every core of this machine
    n_jobs: int = 2
    #: > 0: a line as each job ends
    verbose: int = 0


ConfigStore.instance().store(group="hydra/launcher", name="parallel_schema", node=ParallelLauncherConf,
                             provider="ndf2hf")


class LauncherOptionError(ValueError):
    """An option of the launcher out of its range (one line: what is wrong, what is allowed)."""


def resolve_n_jobs(n_jobs: int) -> int:
    """Concurrent jobs for the ``n_jobs`` option (-1: every core); :class:`LauncherOptionError`
    for anything else."""
    n = int(n_jobs)
    if n == -1:
        return os.cpu_count() or 1
    if n < 1:
        raise LauncherOptionError(f"hydra.launcher.n_jobs must be a positive number of jobs or -1 (every core), got {n_jobs}")
    return n


#: In a worker: the sweep's shared state, unpickled once per sweep (token -> tuple).
_SHARED: dict[str, tuple] = {}


def run_in_worker(idx: int, overrides: Sequence[str], token: str, shared: bytes) -> JobReturn:
    """In a worker: job ``idx`` through the joblib plugin's ``execute_job``."""
    from hydra_plugins.hydra_joblib_launcher._core import execute_job
    import cloudpickle

    if token not in _SHARED:
        _SHARED.clear()
        _SHARED[token] = cloudpickle.loads(shared)
    hydra_context, config, task_function, singleton_state = _SHARED[token]
    return execute_job(idx, overrides, hydra_context, config, task_function, singleton_state)


class ParallelLauncher(Launcher):
    """``n_jobs`` concurrent jobs: one in this process, the others in warm loky workers."""

    def __init__(self, *, n_jobs: int = 2, verbose: int = 0) -> None:
        self.n_jobs = resolve_n_jobs(n_jobs)
        self.verbose = int(verbose)
        self.config = None
        self.task_function = None
        self.hydra_context = None

    def setup(self, *, hydra_context, task_function, config) -> None:
        self.config = config
        self.task_function = task_function
        self.hydra_context = hydra_context

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from hydra_plugins.hydra_joblib_launcher._core import execute_job
        import cloudpickle

        from pipelines import warm_workers

        setup_globals()
        assert self.config is not None and self.task_function is not None and self.hydra_context is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        jobs = [list(o) for o in job_overrides]
        n_workers = max(0, min(self.n_jobs, len(jobs)) - 1)
        log.info("Parallel launcher (n_jobs=%d) is launching %d jobs: this process and %d worker%s",
                 self.n_jobs, len(jobs), n_workers, "" if n_workers == 1 else "s")
        log.info("Launching jobs, sweep output dir : %s", sweep_dir)
        for idx, overrides in enumerate(jobs):
            log.info("\t#%d : %s", initial_job_idx + idx, " ".join(filter_overrides(overrides)))

        state = Singleton.get_state()
        common = (self.hydra_context, self.config, self.task_function, state)
        # pickled now, before a job in this process changes Hydra's singletons and caches
        shared = cloudpickle.dumps(common) if n_workers else b""
        token = uuid.uuid4().hex
        results: list[JobReturn | None] = [None] * len(jobs)
        errors: list[BaseException] = []
        pending = iter(range(len(jobs)))
        lock = threading.Lock()
        stop = threading.Event()
        t0 = time.monotonic()

        def take() -> int | None:
            with lock:
                return None if stop.is_set() else next(pending, None)

        def done(i: int, where: str) -> None:
            if self.verbose > 0:
                n_done = sum(r is not None for r in results)
                log.info("job #%d done in %s (%d of %d, %.1f s)", initial_job_idx + i, where, n_done, len(jobs),
                         time.monotonic() - t0)

        executor = warm_workers.executor(n_workers) if n_workers else None

        def worker_slot() -> None:
            while (i := take()) is not None:
                future = executor.submit(run_in_worker, initial_job_idx + i, jobs[i], token, shared)
                try:
                    results[i] = future.result()
                except BaseException as e:  # noqa: BLE001 - the job's interrupt, or a worker that died
                    errors.append(e)
                    stop.set()
                    return
                done(i, "a worker")

        slots = [threading.Thread(target=worker_slot, name=f"parallel-slot-{k + 1}", daemon=True)
                 for k in range(n_workers)]
        for t in slots:
            t.start()
        try:
            while (i := take()) is not None:
                results[i] = execute_job(initial_job_idx + i, jobs[i], *common)
                done(i, "this process")
            for t in slots:
                t.join()
        except BaseException:
            stop.set()
            _end_workers(executor, slots)
            raise
        if errors:
            raise errors[0]
        assert all(isinstance(r, JobReturn) for r in results)
        return results


def _end_workers(executor, slots: list[threading.Thread]) -> None:
    """After an interrupt in this process: let the workers' jobs record their runs (KILLED), a
    SIGTERM for any still busy after :data:`GRACE_S`, then end the workers (their pids)."""
    if executor is None:
        return
    deadline = time.monotonic() + GRACE_S
    for t in slots:
        t.join(max(0.0, deadline - time.monotonic()))
    if any(t.is_alive() for t in slots):
        pids = list(getattr(executor, "_processes", {}) or {})
        log.warning("interrupted: ending the workers' jobs (SIGTERM to %s)", pids)
        for pid in pids:
            try:
                os.kill(pid, signal.SIGTERM)
            except OSError:
                pass
        deadline = time.monotonic() + RECORD_S
        for t in slots:
            t.join(max(0.0, deadline - time.monotonic()))
    executor.shutdown(wait=False, kill_workers=True)
