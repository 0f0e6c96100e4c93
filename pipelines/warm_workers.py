"""The parallel launcher's workers, made ready while the parent process is still starting up.

``hydra/launcher=parallel`` (:mod:`hydra_plugins.ndf2hf_launcher.forkserver_joblib`) forks its
workers from a multiprocessing forkserver that has imported and warmed the pipeline once
(:data:`PRELOAD`: MLflow, numba's cached kernels, matplotlib's fonts). :func:`start`, called
first thing by ``python -m pipelines.synthesize -m``, starts that server at once, so its imports
run while the parent imports MLflow, checks the store, composes the config and creates the
sweep's parent run; the launcher's workers are then forks of a warm process.

``hydra/launcher=joblib`` is Hydra's own joblib launcher on loky, whose workers are fresh
interpreters: :func:`start` asks joblib for the same workers at once (the same ``Parallel``
arguments Hydra's launcher will pass, so joblib reuses the executor and its warm workers) and
has each import the pipeline (:func:`warm`), in a background thread, while the parent goes on.
Each warm loky worker also leaves without Python's teardown when the sweep ends
(:func:`pipelines.cli.run_and_exit` does the same for the parent).

Only speed depends on this: should the arguments differ in the end (say an override this does
not see), joblib starts fresh workers (the forkserver imports on first use), as without it. A
command line the guard refuses :func:`cancel`\\ s the warm-up, so it still fails in a second or so.
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

logger = logging.getLogger(__name__)

_THREAD: threading.Thread | None = None
_LAUNCHERS = {"parallel", "joblib"}
#: What the forkserver imports before it forks a worker (its preload list): a module whose import
#: runs :func:`preload`.
PRELOAD = ("pipelines.worker_preload",)


def joblib_arguments(overrides: list[str]) -> dict | None:
    """The ``Parallel`` arguments the ``hydra/launcher=parallel|joblib`` launcher will use for this
    command line (its choice and ``hydra.launcher.*`` values; ``backend`` "forkserver" or "loky",
    as each launcher sets it), or None when the sweep does not use either."""
    from omegaconf import OmegaConf

    from .config import CONF_DIR

    choice = next((o.split("=", 1)[1] for o in overrides if o.startswith("hydra/launcher=")), None)
    if choice not in _LAUNCHERS:
        return None
    from hydra_plugins.hydra_joblib_launcher._core import process_joblib_cfg
    from hydra_plugins.hydra_joblib_launcher.config import JobLibLauncherConf

    cfg = OmegaConf.structured(JobLibLauncherConf)
    if choice == "parallel":
        preset = OmegaConf.load(Path(CONF_DIR) / "hydra" / "launcher" / "parallel.yaml")
        preset.pop("defaults", None)
        cfg = OmegaConf.merge(cfg, preset)
    values = [o[len("hydra.launcher."):] for o in overrides if o.startswith("hydra.launcher.")]
    if any("," in v for v in values):
        return None  # a sweep over launcher settings: nothing to guess
    cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(values))
    args = {k: v for k, v in OmegaConf.to_container(cfg).items() if k != "_target_"}
    args["backend"] = "forkserver" if choice == "parallel" else "loky"
    process_joblib_cfg(args)
    return args


def start(argv: list[str]) -> None:
    """Start the forkserver (``parallel``) or warming loky's workers (``joblib``) of a ``-m``
    sweep, else nothing."""
    global _THREAD
    from .cli import split_argv

    multirun, overrides, leave = split_argv(argv)
    if not multirun or leave or _THREAD is not None:
        return
    try:
        args = joblib_arguments(overrides)
    except Exception as e:  # noqa: BLE001 - the guard will say what is wrong
        logger.debug("no worker warm-up: %s", e)
        return
    if not args:
        return
    n = int(args["n_jobs"]) if int(args["n_jobs"]) > 0 else (os.cpu_count() or 1)
    if args["backend"] == "forkserver":
        if n > 1:  # else joblib runs the jobs in this process
            start_forkserver()
        return
    _THREAD = threading.Thread(target=_warm_up, args=(args, n), name="warm-workers", daemon=True)
    _THREAD.start()


def forkserver_context():
    """The multiprocessing context of the ``parallel`` launcher: workers forked from a server that
    preloaded :data:`PRELOAD` (started here on first use, unless :func:`start_forkserver` did)."""
    import multiprocessing

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(PRELOAD))
    return ctx


def start_forkserver() -> None:
    """Start the forkserver now; it imports while this process goes on. It is stopped (by its pid)
    when this process exits, or by :func:`cancel`."""
    import atexit
    from multiprocessing import forkserver

    forkserver_context()
    try:
        forkserver.ensure_running()
    except Exception as e:  # noqa: BLE001 - the launcher starts it on first use then
        logger.debug("could not start the forkserver: %s", e)
        return
    atexit.register(stop_forkserver)


def stop_forkserver() -> None:
    """End this process's forkserver (its pid only), reap it and forget it (so a second call
    signals nothing). A refused command line must not wait for the server's imports: it holds the
    standard streams until it exits, and it would notice this process gone only after them."""
    import signal
    from multiprocessing import forkserver

    server = forkserver._forkserver
    pid = getattr(server, "_forkserver_pid", None)
    if not pid:
        return
    try:
        os.kill(pid, signal.SIGTERM)
        server._stop()  # closes its "alive" pipe, reaps it, removes its socket, forgets the pid
    except (OSError, AttributeError) as e:
        logger.debug("forkserver %s: %s", pid, e)


def _warm_up(args: dict, n: int) -> None:
    try:
        from joblib import Parallel, delayed

        Parallel(**args)(delayed(warm)() for _ in range(n))
    except Exception as e:  # noqa: BLE001 - only speed is at stake
        logger.debug("worker warm-up failed: %s", e)


def wait() -> None:
    """Wait for the loky warm-up (the launcher then finds every worker ready)."""
    if _THREAD is not None:
        _THREAD.join()


def cancel() -> None:
    """Stop the forkserver or the warm workers (the command line was refused): their pids,
    nothing else."""
    stop_forkserver()
    if _THREAD is None:
        return
    try:
        from joblib.externals.loky import reusable_executor

        ex = getattr(reusable_executor, "_executor", None)
        if ex is not None:
            ex.shutdown(wait=False, kill_workers=True)
    except Exception as e:  # noqa: BLE001
        logger.debug("could not stop the warm workers: %s", e)


def preload() -> None:
    """Import what a job imports, and load the annealing kernels from numba's cache and
    matplotlib's fonts (a tiny solve and a figure drawn to memory). Starts no thread and does not
    touch the tracking store (the parent may be creating it right now; a forked worker must open
    its own), so the forkserver may run it before forking."""
    import warnings

    # A forked worker re-runs the parent's ``-m`` module as ``__mp_main__`` (multiprocessing's
    # spawn.prepare), which runpy then finds imported here already: harmless, and not news.
    warnings.filterwarnings("ignore", r".* found in sys\.modules after import of package", RuntimeWarning)
    try:
        import joblib.parallel  # noqa: F401  (a worker unpickles joblib's batches)
        import mlflow  # noqa: F401
        from hydra_plugins.hydra_joblib_launcher import _core  # noqa: F401  (execute_job)

        import ndf2hf
        from ndf2hf.targets import GGXTarget

        from . import analysis, jobs, plotting, recorder, synthesize, tracking  # noqa: F401  (a job's modules)

        r = ndf2hf.synthesize(GGXTarget(0.5), strategy="basic", resolution=4, iterations=10, rng=0)
        ndf = ndf2hf.measure_ndf(r.heightfield)
        plotting.to_png_bytes(plotting.plot_ndf(ndf, ndf))
    except Exception as e:  # noqa: BLE001 - only speed is at stake: the job imports what it lacks
        logger.debug("preload failed: %s", e)


def warm() -> int:
    """In a loky worker: :func:`preload`, and leave without teardown at the end."""
    import atexit

    preload()
    atexit.register(_leave)
    return os.getpid()


def _leave() -> None:
    """The worker's last atexit handler to run (registered after the libraries' own): flush the
    logs and streams, then exit without the interpreter's teardown."""
    from .cli import exit_now

    logging.shutdown()
    exit_now(0)
