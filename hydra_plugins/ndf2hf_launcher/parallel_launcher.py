"""``hydra/launcher=parallel``: a sweep's jobs on this machine's cores, the parent process one of them.

Hydra's joblib launcher leaves the parent idle while ``n_jobs`` loky workers each import the
whole pipeline (MLflow, numba, matplotlib: about 3.5 CPU-s) beside the parent's own start-up: on
two cores, 10 CPU-s before the first job. Here the parent is one of the ``n_jobs`` slots and runs
jobs in-process (it has imported everything already), and its ``n_jobs - 1`` workers run the
others. By default (``start=fork``) the workers are forked from the parent just before its first
job (:mod:`hydra_plugins.ndf2hf_launcher.forked_workers`): they have everything the parent
imported and opened, and all slots start their first job at once, as soon as a serial sweep
would start its own. With ``start=spawn`` (or when forking is not safe: a thread running) they
are loky workers, started and warmed at process start by :mod:`pipelines.warm_workers`, which
import on the second core while the parent starts up. The first job is the parent's, the next
``n_jobs - 1`` the workers'; then jobs go one at a time, in order, to whichever slot is free, so
the slots finish together.

A job runs as under Hydra's joblib launcher, through the plugin's ``execute_job`` (the job's
config composed from the sweep's, ``hydra.job.id`` and ``num`` set, Hydra's ``run_job``), in the
parent or in a worker. What every job shares (Hydra's context and config, the task function,
Hydra's singletons) is the parent's own memory in a forked worker; for loky workers it is
cloudpickled once, before the first job runs, and unpickled once per worker.

Ctrl-C reaches the whole process group: the parent's job and the workers' jobs end KILLED with
their best heightfield, and no further job starts. The parent then waits for its workers' runs to
be recorded (up to :data:`RECORD_S`; then a SIGTERM, by pid) and ends the workers, and the
interrupt goes on to Hydra and the sweep's end. A SIGTERM to the parent alone, during a job or
between jobs, is passed on to the workers at once and ends their jobs the same way.

A worker takes jobs only once the machine has a core to spare (``join=idle``, the default;
:mod:`hydra_plugins.ndf2hf_launcher.idle_cores`). A serial sweep of short jobs keeps both cores of
this machine busy already, its figures drawn beside it. There a worker's own start (its first job,
its drawer's first figures) is all it would add. The sweep's last line says who ran how many jobs.

Options (:class:`ParallelLauncherConf`): ``n_jobs`` (concurrent jobs, the parent's included; -1 =
every core), ``verbose`` (> 0: a line as each job ends), ``start`` (``fork`` or ``spawn``) and
``join`` (``idle`` or ``start``).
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

from hydra_plugins.ndf2hf_launcher.cores import cores_per_job
from hydra_plugins.ndf2hf_launcher.idle_cores import LONG_JOB_S, JoinGate, ParentPace

log = logging.getLogger(__name__)

#: Seconds the parent gives its busy workers, after an interrupt, to record their runs (Ctrl-C
#: reached them too), before it sends them a SIGTERM; then :data:`GRACE_S` more.
RECORD_S = 60.0
GRACE_S = 10.0


@dataclass
class ParallelLauncherConf:
    """The options of ``hydra/launcher=parallel`` (conf/hydra/launcher/parallel.yaml sets them)."""

    _target_: str = "hydra_plugins.ndf2hf_launcher.parallel_launcher.ParallelLauncher"
    #: concurrent jobs, the parent process's own included; -1 = every core of this machine
    n_jobs: int = 2
    #: > 0: a line as each job ends
    verbose: int = 0
    #: how the workers start: ``fork`` (from this process when its first job is about to run:
    #: warm at once) or ``spawn`` (fresh loky workers, which import the pipeline when the command
    #: starts, beside this process's start-up)
    start: str = "fork"
    #: when the workers take jobs: ``idle`` (once the machine has a core to spare: a serial sweep
    #: of short jobs keeps two busy already, its figures drawn beside it) or ``start`` (at once)
    join: str = "idle"


ConfigStore.instance().store(group="hydra/launcher", name="parallel_schema", node=ParallelLauncherConf,
                             provider="ndf2hf")


class LauncherOptionError(ValueError):
    """An option of the launcher out of its range (one line: what is wrong, what is allowed)."""


#: The values of ``hydra.launcher.start``.
STARTS = ("fork", "spawn")


def check_start(start: str) -> str:
    """``start`` if it is one of :data:`STARTS`, else :class:`LauncherOptionError`."""
    if start not in STARTS:
        raise LauncherOptionError(f"hydra.launcher.start must be one of {list(STARTS)}, got {start!r}")
    return start


#: The values of ``hydra.launcher.join`` (:mod:`hydra_plugins.ndf2hf_launcher.idle_cores`).
JOINS = ("idle", "start")


def check_join(join: str) -> str:
    """``join`` if it is one of :data:`JOINS`, else :class:`LauncherOptionError`."""
    if join not in JOINS:
        raise LauncherOptionError(f"hydra.launcher.join must be one of {list(JOINS)}, got {join!r}")
    return join


def resolve_n_jobs(n_jobs: int) -> int:
    """Concurrent jobs for the ``n_jobs`` option (-1: every core); :class:`LauncherOptionError`
    for anything else."""
    n = int(n_jobs)
    if n == -1:
        return os.cpu_count() or 1
    if n < 1:
        raise LauncherOptionError(f"hydra.launcher.n_jobs must be a positive number of jobs or -1 (every core), got {n_jobs}")
    return n


#: Seconds an idle worker waits for a next job before it leaves.
IDLE_S = 300


def executor(n_workers: int):
    """The launcher's ``n_workers`` loky workers (the warm ones when :mod:`pipelines.warm_workers`
    started them at process start): loky's reusable executor, each worker limited to the threads
    its job may use (``cores // n_jobs``, as joblib limits its workers), Python's collector held
    in it until it is warm (:func:`pipelines.cli.hold_gc`)."""
    from joblib.externals.loky import get_reusable_executor

    from pipelines.cli import hold_gc

    threads = str(cores_per_job(n_workers + 1))
    from pipelines import store_service

    env = {k: threads for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    env.update(store_service.worker_env())  # they record through the command's store service, if any
    return get_reusable_executor(max_workers=n_workers, timeout=IDLE_S, env=env, initializer=hold_gc)


#: In a worker: the sweep's shared state, unpickled (and Hydra's singletons set) once per sweep.
_SHARED: dict[str, tuple] = {}
#: Set (in the parent) when a SIGTERM arrived during :meth:`ParallelLauncher.launch`.
_GOT_SIGTERM = threading.Event()


def _execute(idx: int, overrides: Sequence[str], hydra_context, config, task_function) -> JobReturn:
    """One job as the joblib plugin's ``execute_job`` runs it, without its ``Singleton.set_state``
    (that state has no plugin registry, so setting it per job has Hydra rescan and re-import every
    ``hydra_plugins`` module, emptying the sweeper's composition cache each time) and without its
    ``HydraConfig.set_config`` (a masked copy of the job's config, which ``run_job`` makes again
    first thing)."""
    from hydra.core.utils import run_job
    from omegaconf import open_dict

    setup_globals()
    sweep_config = hydra_context.config_loader.load_sweep_config(config, list(overrides))
    with open_dict(sweep_config):
        sweep_config.hydra.job.id = f"{sweep_config.hydra.job.name}_{idx}"
        sweep_config.hydra.job.num = idx
    return run_job(hydra_context=hydra_context, config=sweep_config, task_function=task_function,
                   job_dir_key="hydra.sweep.dir", job_subdir_key="hydra.sweep.subdir")


def run_in_worker(idx: int, overrides: Sequence[str], token: str, shared: bytes) -> JobReturn:
    """In a worker: job ``idx`` (the sweep's shared state taken in on its first job)."""
    import cloudpickle

    if token not in _SHARED:
        _SHARED.clear()
        hydra_context, config, task_function, singleton_state = cloudpickle.loads(shared)
        Singleton.set_state(singleton_state)
        _SHARED[token] = (hydra_context, config, task_function)
    return _execute(idx, overrides, *_SHARED[token])


def _on_sigterm(signum, frame):
    """The parent's SIGTERM between jobs (a job installs its own): noted, then as Ctrl-C."""
    _GOT_SIGTERM.set()
    raise KeyboardInterrupt("SIGTERM")


_on_sigterm.ndf2hf_chain = True  # a job's own SIGTERM handler calls it first (pipelines.synthesize)


class ParallelLauncher(Launcher):
    """``n_jobs`` concurrent jobs: one in this process, the others in warm workers (forked or loky's)."""

    def __init__(self, *, n_jobs: int = 2, verbose: int = 0, start: str = "fork", join: str = "idle") -> None:
        self.n_jobs = resolve_n_jobs(n_jobs)
        self.verbose = int(verbose)
        self.start = check_start(start)
        self.join = check_join(join)
        self.config = None
        self.task_function = None
        self.hydra_context = None

    def setup(self, *, hydra_context, task_function, config) -> None:
        self.config = config
        self.task_function = task_function
        self.hydra_context = hydra_context

    def _workers(self, n_workers: int, common: tuple):
        """The sweep's ``n_workers`` workers: forked from this process now (``start=fork``, when
        :func:`~hydra_plugins.ndf2hf_launcher.forked_workers.fork_unsafe` allows), else loky's."""
        if self.start == "fork":
            from hydra_plugins.ndf2hf_launcher.forked_workers import ForkedWorkers, fork_unsafe

            why = fork_unsafe()
            if why is None:
                return ForkedWorkers(n_workers, lambda idx, overrides: _execute(idx, overrides, *common))
            log.info("Parallel launcher: workers started afresh, not forked: %s", why)
        return _Loky(n_workers, self.n_jobs, common)

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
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

        common = (self.hydra_context, self.config, self.task_function)
        # the workers now, before a job in this process changes Hydra's singletons and caches
        pool = self._workers(n_workers, common) if n_workers else None
        results: list[JobReturn | None] = [None] * len(jobs)
        errors: list[BaseException] = []
        taken = 0  # jobs handed out so far, in order
        ran = [0] * (n_workers + 1)  # jobs run by this process, then by each worker
        budget = _time_budget(self.config, jobs[0]) if jobs else None
        # a job that says it runs a while (time_budget_s) leaves a core idle that long: no need to look
        gate = JoinGate() if self.join == "idle" and (budget is None or budget < LONG_JOB_S) else None
        pace = ParentPace()  # this process's jobs so far: when a worker's join pays
        lock = threading.Lock()
        stop = threading.Event()
        t0 = time.monotonic()

        def worth(start: float, now: float, idle: float) -> bool:
            with lock:
                n_left = len(jobs) - taken
            return pace.worth(start, now, idle, n_left=n_left)

        def long_job(now: float) -> bool:
            from pipelines.progress import solve_ends_at

            return pace.long_job(now, solve_ends=solve_ends_at())

        def take() -> int | None:
            nonlocal taken
            with lock:
                if stop.is_set() or taken == len(jobs):
                    return None
                taken += 1
                return taken - 1

        def nothing_left() -> bool:
            with lock:
                return stop.is_set() or taken == len(jobs)

        def done(i: int, where: str) -> None:
            if self.verbose > 0:
                n_done = sum(r is not None for r in results)
                log.info("job #%d done in %s (%d of %d, %.1f s)", initial_job_idx + i, where, n_done, len(jobs),
                         time.monotonic() - t0)

        def worker_slot(k: int, finished: threading.Event) -> None:
            try:
                if gate is not None and not gate.wait(nothing_left, worth, long_job):
                    return
                while (i := take()) is not None:
                    try:
                        results[i] = pool.run(k, initial_job_idx + i, jobs[i])
                    except BaseException as e:  # noqa: BLE001 - the job's interrupt, or a worker that died
                        errors.append(e)
                        stop.set()
                        return
                    ran[k + 1] += 1
                    done(i, "a worker")
            finally:
                finished.set()

        # waited for through events: in Python 3.11 a Thread.join() interrupted by a signal's
        # exception marks the thread stopped while it still runs (and later joins return at once)
        slots = [threading.Event() for _ in range(n_workers)]
        threads = [threading.Thread(target=worker_slot, args=(k, e), name=f"parallel-slot-{k + 1}", daemon=True)
                   for k, e in enumerate(slots)]
        _GOT_SIGTERM.clear()
        old_term = signal.signal(signal.SIGTERM, _on_sigterm) if threading.current_thread() is threading.main_thread() else None
        try:
            i = take()  # the first job is this process's, the next ones the workers' (then whoever is free)
            for t in threads:
                t.start()
            while i is not None:
                pace.job_started(time.monotonic())
                results[i] = _execute(initial_job_idx + i, jobs[i], *common)
                pace.job_ended(time.monotonic())
                configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)  # as Hydra's launchers do
                ran[0] += 1
                done(i, "this process")
                i = take()
            from pipelines.recorder import POLL_S, finish_deferred

            for e in slots:  # the workers' last jobs; meanwhile this process's runs end once their figures are in
                while not e.wait(POLL_S):
                    finish_deferred()
            if pool is not None:
                pool.release()
        except BaseException as e:
            stop.set()
            _end_workers(pool, slots, sigterm=_GOT_SIGTERM.is_set())
            if isinstance(e, KeyboardInterrupt):  # between jobs: out as an interrupted job goes
                from pipelines.cli import EXIT_INTERRUPTED

                raise SystemExit(EXIT_INTERRUPTED) from None
            raise
        finally:
            if old_term is not None:
                signal.signal(signal.SIGTERM, old_term)
        if errors:
            raise errors[0]
        if n_workers:
            log.info("Parallel launcher: %s", _who_ran(ran, gate))
        assert all(isinstance(r, JobReturn) for r in results)
        return results


def _time_budget(config, overrides: Sequence[str]) -> float | None:
    """The ``time_budget_s`` of the sweep's first job (its own override, else the sweep's config),
    or None when it has none or it cannot be read."""
    value = next((o.split("=", 1)[1] for o in overrides if o.split("=", 1)[0].lstrip("+~") == "time_budget_s"), None)
    if value is None:
        value = config.get("time_budget_s") if hasattr(config, "get") else None
    try:
        return None if value is None or str(value).lower() in ("null", "none") else float(value)
    except (TypeError, ValueError):
        return None


def _who_ran(ran: list[int], gate) -> str:
    """One line: the jobs this process and its workers ran, and when and why the workers joined."""
    said = f"{ran[0]} job{'' if ran[0] == 1 else 's'} in this process, {sum(ran[1:])} in {len(ran) - 1} worker{'' if len(ran) == 2 else 's'}"
    if gate is None:
        return said
    joins = [f"{t:.1f} s in ({idle:.2f} cores idle)" if idle is not None else f"{t:.1f} s in (beside a long job)"
             for t, idle in gate.joins]
    if joins:
        return f"{said}; joined {', '.join(joins)}"
    idle = f"{gate.last_idle:.2f} cores idle at the last look; " if gate.last_idle is not None else ""
    return (f"{said}: no worker joined, the machine never had a core to spare for long enough to pay "
            f"for a worker's start ({idle}hydra.launcher.join=start takes jobs at once)")


def _end_workers(pool, slots: list[threading.Event], *, sigterm: bool) -> None:
    """After an interrupt in this process: the workers' running jobs end KILLED and are recorded,
    then the workers end (by their pids). Ctrl-C reached them too: they get :data:`RECORD_S` to
    record on their own, a SIGTERM only after that. A SIGTERM this process got is passed on at once."""
    if pool is None:
        return

    def busy() -> bool:
        return not all(e.is_set() for e in slots)

    def wait(seconds: float) -> None:
        deadline = time.monotonic() + seconds
        for e in slots:
            e.wait(max(0.0, deadline - time.monotonic()))

    def terminate() -> None:
        pids = pool.pids()
        log.warning("interrupted: ending the workers' jobs (SIGTERM to %s)", pids)
        for pid in pids:
            try:
                os.kill(pid, signal.SIGTERM)
            except OSError:
                pass

    if sigterm:
        terminate()
    wait(RECORD_S)
    if busy() and not sigterm:
        terminate()
        wait(GRACE_S)
    pool.stop()


class _Loky:
    """Loky's workers (the warm ones when :mod:`pipelines.warm_workers` started them at process
    start) as a worker pool like :class:`~hydra_plugins.ndf2hf_launcher.forked_workers.ForkedWorkers`:
    what every job shares is cloudpickled once, unpickled once per worker."""

    def __init__(self, n_workers: int, n_jobs: int, common: tuple) -> None:
        import cloudpickle

        # pickled now, before a job in this process changes Hydra's singletons and caches
        self._shared = cloudpickle.dumps((*common, Singleton.get_state()))
        self._token = uuid.uuid4().hex
        # the warm workers' executor whatever this batch's size (another size would replace them)
        self._pool = executor(n_jobs - 1)

    def run(self, k: int, idx: int, overrides) -> JobReturn:
        return self._pool.submit(run_in_worker, idx, overrides, self._token, self._shared).result()

    def pids(self) -> list[int]:
        return list(getattr(self._pool, "_processes", {}) or {})

    def release(self) -> None:
        """The workers stay, warm for the next batch (they leave when idle for :data:`IDLE_S`)."""

    def stop(self) -> None:
        self._pool.shutdown(wait=False, kill_workers=True)
