"""The parallel launchers' worker processes, started while the parent process is still starting up.

``hydra/launcher=parallel`` (:mod:`hydra_plugins.ndf2hf_launcher.parallel_launcher`) runs jobs in
the parent and in ``n_jobs - 1`` workers, forked warm from the parent by default (nothing to do
here) or, with ``hydra.launcher.start=spawn``, loky workers (its ``executor``); ``hydra/launcher=joblib``
(Hydra's own) in ``n_jobs`` loky workers, which Hydra starts only once the parent has imported
MLflow, checked the store, composed the config and created the sweep's parent run. Each worker
imports the pipeline (MLflow, numba, matplotlib: about 3.5 CPU-s) before its first job.
:func:`start`, called first thing by ``python -m pipelines.synthesize -m``, starts those workers
at once and has each import the pipeline and load the kernels (:func:`warm`) while the parent
goes on: for ``parallel`` the launcher's own executor, for ``joblib`` the same ``Parallel``
arguments Hydra's launcher will pass (so joblib reuses the executor and its warm workers), in a
background thread. Each warm worker leaves without Python's teardown when the sweep ends
(:func:`pipelines.cli.run_and_exit` does the same for the parent).

Only speed depends on this: should the arguments differ in the end (say an override this does
not see), the launcher starts fresh workers, as without it. A command line the guard refuses
:func:`cancel`\\ s the warm-up, so it still fails in a second or so.
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

logger = logging.getLogger(__name__)

_THREAD: threading.Thread | None = None  # the joblib warm-up
_STARTED = False
_PARALLEL = "parallel"
_JOBLIB = "joblib"


def _launcher_values(overrides: list[str], schema, preset: str | None) -> dict | None:
    """The launcher's options for this command line (its schema, the preset file, the command
    line's ``hydra.launcher.*`` values), or None when they cannot be known here."""
    from omegaconf import OmegaConf

    from .paths import CONF_DIR

    cfg = OmegaConf.structured(schema)
    if preset is not None:
        spec = OmegaConf.load(Path(CONF_DIR) / "hydra" / "launcher" / f"{preset}.yaml")
        spec.pop("defaults", None)
        cfg = OmegaConf.merge(cfg, spec)
    values = [o[len("hydra.launcher."):] for o in overrides if o.startswith("hydra.launcher.")]
    if any("," in v for v in values):
        return None  # a sweep over launcher settings: nothing to guess
    cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(values))
    return {k: v for k, v in OmegaConf.to_container(cfg).items() if k != "_target_"}


def joblib_arguments(overrides: list[str]) -> dict | None:
    """The ``Parallel`` arguments Hydra's joblib launcher (``hydra/launcher=joblib``) will use for
    this command line, or None when the sweep does not use it."""
    from .cli import launcher_choice

    if launcher_choice(overrides) != _JOBLIB:
        return None
    from hydra_plugins.hydra_joblib_launcher._core import process_joblib_cfg
    from hydra_plugins.hydra_joblib_launcher.config import JobLibLauncherConf

    args = _launcher_values(overrides, JobLibLauncherConf, None)
    if args is None:
        return None
    args["backend"] = "loky"  # as the launcher sets it
    process_joblib_cfg(args)
    return args


def _parallel_options(overrides: list[str]) -> tuple[str, int] | None:
    """``(start, n_jobs)`` of this command line's ``hydra/launcher=parallel`` (``n_jobs`` resolved,
    both checked), or None when the sweep does not use it or its options cannot be known here.
    Raises ``LauncherOptionError`` for an option out of range."""
    from .cli import launcher_choice

    if launcher_choice(overrides) != _PARALLEL:
        return None
    from hydra_plugins.ndf2hf_launcher.parallel_launcher import (ParallelLauncherConf, check_join, check_start,
                                                                 resolve_n_jobs)

    args = _launcher_values(overrides, ParallelLauncherConf, _PARALLEL)
    if args is None:
        return None
    n = resolve_n_jobs(args["n_jobs"])
    check_join(args["join"])
    return check_start(args["start"]), n


def parallel_workers(overrides: list[str]) -> int | None:
    """The number of loky workers ``hydra/launcher=parallel`` will use for this command line
    (``n_jobs - 1``: the parent runs jobs too) when they start afresh (``start=spawn``); 0 when
    they are forked from the parent (``start=fork``, the default: warm already); None when the
    sweep does not use it. Raises ``LauncherOptionError`` for an option out of range."""
    options = _parallel_options(overrides)
    if options is None:
        return None
    start, n = options
    return n - 1 if start == "spawn" else 0


def forked_slots(overrides: list[str]) -> int:
    """The concurrent jobs of a ``parallel`` sweep that run in this process and workers forked
    from it: ``n_jobs`` with ``start=fork``, 1 for ``n_jobs=1`` (every job in this process, as on
    the basic launcher, whatever ``start`` says), and 0 when this command line's sweep runs no job
    here (another launcher, ``spawn`` workers, options that cannot be known here)."""
    options = _parallel_options(overrides)
    if options is None:
        return 0
    start, n = options
    return 1 if n == 1 else (n if start == "fork" else 0)


def forked_sweep_slots(argv: list[str]) -> int:
    """:func:`forked_slots` of a ``-m`` command line (0 for anything else). Raises
    ``LauncherOptionError`` for a ``parallel`` option out of range."""
    from hydra_plugins.ndf2hf_launcher.parallel_launcher import LauncherOptionError

    from .cli import split_argv

    multirun, overrides, leave = split_argv(argv)
    if not multirun or leave:
        return 0
    try:
        return forked_slots(overrides)
    except LauncherOptionError:
        raise
    except Exception as e:  # noqa: BLE001 - the guard will say what is wrong
        logger.debug("no forked slots known: %s", e)
        return 0


def start(argv: list[str]) -> None:
    """Start the workers of a ``-m`` sweep on the ``parallel`` or ``joblib`` launcher, and have
    them import the pipeline (else nothing). Raises ``LauncherOptionError`` (a ValueError, one
    line) for a ``parallel`` ``n_jobs`` out of range, before anything starts."""
    global _THREAD, _STARTED
    from .cli import split_argv

    multirun, overrides, leave = split_argv(argv)
    if not multirun or leave or _STARTED:
        return
    from hydra_plugins.ndf2hf_launcher.parallel_launcher import LauncherOptionError

    try:
        n_parallel = parallel_workers(overrides)
        args = joblib_arguments(overrides)
    except LauncherOptionError:
        raise  # hydra.launcher.n_jobs out of range: the caller refuses the command line
    except Exception as e:  # noqa: BLE001 - the guard will say what is wrong
        logger.debug("no worker warm-up: %s", e)
        return
    uri = existing_store(overrides)
    if n_parallel:
        from hydra_plugins.ndf2hf_launcher.parallel_launcher import executor

        _STARTED = True
        ex = executor(n_parallel)
        for _ in range(n_parallel):
            ex.submit(warm, uri)
        return
    if not args:
        return
    n = int(args["n_jobs"]) if int(args["n_jobs"]) > 0 else (os.cpu_count() or 1)
    _STARTED = True
    _THREAD = threading.Thread(target=_warm_up, args=(args, n, uri), name="warm-workers", daemon=True)
    _THREAD.start()


def start_early(argv: list[str]) -> None:
    """:func:`start`, first thing in the process, before it imports the core (numba) and the rest
    of the pipeline (:mod:`pipelines.paths` is all this needs of it), so the workers boot while
    the parent imports. A refused ``n_jobs`` is left to the command line's own :func:`start` call,
    which reports it (one line, exit 2)."""
    try:
        start(argv)
    except ValueError:
        pass


def _warm_up(args: dict, n: int, uri: str | None) -> None:
    try:
        from joblib import Parallel, delayed

        Parallel(**args)(delayed(warm)(uri) for _ in range(n))
    except Exception as e:  # noqa: BLE001 - only speed is at stake
        logger.debug("worker warm-up failed: %s", e)


def wait() -> None:
    """Wait for the ``joblib`` warm-up (Hydra's launcher then finds every worker ready)."""
    if _THREAD is not None:
        _THREAD.join()


def cancel() -> None:
    """Stop the warm workers (the command line was refused): their pids, nothing else."""
    if not _STARTED:
        return
    try:
        from joblib.externals.loky import reusable_executor

        ex = getattr(reusable_executor, "_executor", None)
        if ex is not None:
            ex.shutdown(wait=False, kill_workers=True)
    except Exception as e:  # noqa: BLE001
        logger.debug("could not stop the warm workers: %s", e)


def existing_store(overrides: list[str]) -> str | None:
    """The command line's tracking store (``mlflow.tracking_uri``, or the default) when it is a
    sqlite file whose tables exist already (read with the standard library, read-only, without
    MLflow), so a worker may open it while the parent starts up; else None (a store the parent
    may be creating right now, another kind of store, a sweep over stores)."""
    import sqlite3

    from .tracking import command_line_store, sqlite_path

    uri = command_line_store(overrides)
    path = sqlite_path(uri) if uri is not None else None
    if path is None or not path.is_file():
        return None
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=1.0)
        try:
            ok = con.execute("SELECT count(*) FROM alembic_version").fetchone()[0] > 0
        finally:
            con.close()
    except sqlite3.Error:
        return None
    return uri if ok else None


def warm(uri: str | None = None) -> int:
    """In a loky worker: import what a job imports, load the annealing kernels from numba's cache
    (a tiny solve), build the per-run figures' kept layouts with matplotlib's fonts loaded (drawn
    to nowhere), open the tracking store ``uri`` (an existing one, :func:`existing_store`; MLflow
    keeps it for the jobs: about 0.7 s on sqlite that the worker's first job would spend) unless
    the command's store service (:mod:`pipelines.store_service`) records for it, and leave
    without teardown at the end."""
    import atexit

    from . import store_service

    if not store_service.running():  # else the command's store service records for this worker
        import mlflow  # noqa: F401

    import ndf2hf
    from ndf2hf.targets import GGXTarget

    from hydra_plugins.hydra_joblib_launcher import _core  # noqa: F401  (the joblib launcher's execute_job)

    from . import analysis, jobs, plotting, recorder, tracking  # noqa: F401  (what a job's module imports)

    from .cli import release_gc

    r = ndf2hf.synthesize(GGXTarget(0.5), strategy="basic", resolution=4, iterations=10, rng=0)
    m = ndf2hf.measure_ndf(r.heightfield)
    plotting.write_ndf_png(os.devnull, m, m, mse=0.0)
    plotting.write_heightfield_3d_png(os.devnull, r.heightfield)
    if uri is not None and not store_service.running():  # else the store service has it open
        try:
            tracking.client(uri).search_experiments(max_results=1)
        except Exception as e:  # noqa: BLE001 - the job will say what is wrong with the store
            logger.debug("worker could not open %s: %s", uri, e)
    release_gc()  # held since the worker began (the parallel launcher's initializer)
    atexit.register(_leave)
    return os.getpid()


def _leave() -> None:
    """The worker's last atexit handler to run (registered after the libraries' own): flush the
    logs and streams, then exit without the interpreter's teardown."""
    from .cli import exit_now

    logging.shutdown()
    exit_now(0)
