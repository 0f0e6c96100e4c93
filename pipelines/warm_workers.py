"""The parallel launcher's workers, started while the parent process is still starting up.

``hydra/launcher=parallel`` (or ``joblib``) runs a sweep's jobs in joblib's loky worker
processes, which Hydra starts only once the parent has imported MLflow, checked the store,
composed the config and created the sweep's parent run; each worker then imports the pipeline
(MLflow, numba, matplotlib: about 3 s) before its first job. :func:`start`, called first thing
by ``python -m pipelines.synthesize -m``, asks joblib for the same workers at once (the same
``Parallel`` arguments Hydra's launcher will pass, so joblib reuses the executor and its warm
workers) and has each import the pipeline, in a background thread, while the parent goes on.
Each warm worker also leaves without Python's teardown when the sweep ends
(:func:`pipelines.cli.run_and_exit` does the same for the parent).

Only speed depends on this: should the arguments differ in the end (say an override this does
not see), joblib starts fresh workers, as without it. A command line the guard refuses
:func:`cancel`\\ s the warm-up, so it still fails in a second or so.
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

logger = logging.getLogger(__name__)

_THREAD: threading.Thread | None = None
_LAUNCHERS = {"parallel", "joblib"}


def joblib_arguments(overrides: list[str]) -> dict | None:
    """The ``Parallel`` arguments Hydra's joblib launcher will use for this command line (its
    ``hydra/launcher=parallel|joblib`` choice and ``hydra.launcher.*`` values), or None when the
    sweep does not use it."""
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
    args["backend"] = "loky"  # as the launcher sets it
    process_joblib_cfg(args)
    return args


def start(argv: list[str]) -> None:
    """Start warming the workers of a ``-m`` sweep on the joblib launcher (else nothing)."""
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
    _THREAD = threading.Thread(target=_warm_up, args=(args, n), name="warm-workers", daemon=True)
    _THREAD.start()


def _warm_up(args: dict, n: int) -> None:
    try:
        from joblib import Parallel, delayed

        Parallel(**args)(delayed(warm)() for _ in range(n))
    except Exception as e:  # noqa: BLE001 - only speed is at stake
        logger.debug("worker warm-up failed: %s", e)


def wait() -> None:
    """Wait for the warm-up (the launcher then finds every worker ready)."""
    if _THREAD is not None:
        _THREAD.join()


def cancel() -> None:
    """Stop the warm workers (the command line was refused): their pids, nothing else."""
    if _THREAD is None:
        return
    try:
        from joblib.externals.loky import reusable_executor

        ex = getattr(reusable_executor, "_executor", None)
        if ex is not None:
            ex.shutdown(wait=False, kill_workers=True)
    except Exception as e:  # noqa: BLE001
        logger.debug("could not stop the warm workers: %s", e)


def warm() -> int:
    """In a worker: import what a job imports, load the annealing kernels from numba's cache and
    matplotlib's fonts (a tiny solve and a figure drawn to memory), and leave without teardown at
    the end. The tracking store is not touched: the parent may be creating it right now."""
    import atexit

    import mlflow  # noqa: F401

    import ndf2hf
    from ndf2hf.targets import GGXTarget

    from . import analysis, jobs, plotting, recorder, tracking  # noqa: F401  (what a job's module imports)

    r = ndf2hf.synthesize(GGXTarget(0.5), strategy="basic", resolution=4, iterations=10, rng=0)
    plotting.to_png_bytes(plotting.plot_ndf(ndf2hf.measure_ndf(r.heightfield), ndf2hf.measure_ndf(r.heightfield)))
    atexit.register(_leave)
    return os.getpid()


def _leave() -> None:
    """The worker's last atexit handler to run (registered after the libraries' own): flush the
    logs and streams, then exit without the interpreter's teardown."""
    from .cli import exit_now

    logging.shutdown()
    exit_now(0)
