"""The Hydra callback of a sweep: its store and parent run (:mod:`pipelines.tracking` records them).

:class:`TrackingCallback` (``conf/config.yaml``, ``hydra.callbacks.tracking``) opens the sweep's
parent run in ``on_multirun_start`` and writes ``mlflow_sweep.json`` for the jobs; its end
summarises the jobs on it. Apart from :mod:`pipelines.tracking`, so that the store service
(:mod:`pipelines.store_service`), which imports that module, does not import Hydra.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from .tracking import (BEFORE_SWEEP_END, KIND_TAG, SWEEP_FILE, _OPEN_SWEEPS, client, command_line, ensure_store,
                       finish_sweep, new_sweep_id, override_pairs, read_sweep_info, resolve_tracking_uri, start_run,
                       swept_keys)

logger = logging.getLogger(__name__)


class TrackingCallback(Callback):
    """Hydra callback: the MLflow store and a parent run per multirun (see the module docstring).

    Keeps no MLflow objects on the instance: Hydra's joblib launcher pickles the callbacks into
    its worker processes.
    """

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        from .cli import release_gc

        release_gc()  # the sweep's process has started up, whatever sweeper and launcher (cli.hold_gc)
        uri = resolve_tracking_uri(OmegaConf.select(config, "mlflow.tracking_uri"))
        experiment = OmegaConf.select(config, "mlflow.experiment") or "ndf2hf"
        exp_id = ensure_store(uri, experiment)
        sweep_dir = Path(str(config.hydra.sweep.dir)).resolve()
        sweep_dir.mkdir(parents=True, exist_ok=True)
        sweep_id = new_sweep_id()
        overrides = [str(o) for o in OmegaConf.to_container(config.hydra.overrides.task)]
        launcher = str(OmegaConf.select(config, "hydra.launcher._target_") or "").rsplit(".", 1)[-1]
        c = client(uri)
        run_id = start_run(
            c, exp_id, run_name=f"sweep {sweep_id}",
            tags={
                KIND_TAG: "sweep", "sweep_id": sweep_id, "launcher": launcher,
                "command": command_line("pipelines.synthesize", overrides, multirun=True),
                "sweep_dir": str(sweep_dir),
                "mlflow.note.content": "Sweep `" + " ".join(overrides) + "`; its jobs are the child runs.",
            },
            params={f"sweep.{k}": v for k, v in override_pairs(overrides).items()},
        )
        info = {"sweep_id": sweep_id, "parent_run_id": run_id, "tracking_uri": uri,
                "experiment": experiment, "experiment_id": exp_id, "sweep_dir": str(sweep_dir),
                "swept_keys": swept_keys(overrides), "threads_per_job": threads_per_job(config),
                "figures_aside": figures_aside(config), "drawer_shares_cores": drawer_shares_cores(config),
                "n_jobs_launched": n_sweep_jobs(config)}
        (sweep_dir / SWEEP_FILE).write_text(json.dumps(info, indent=2), encoding="utf-8")
        _OPEN_SWEEPS[run_id] = info
        logger.info("sweep %s: parent run %s in %s (experiment %s)", sweep_id, run_id, uri, experiment)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        for hook in BEFORE_SWEEP_END:
            hook()  # e.g. the recorder ending the last jobs' runs once their figures are in
        info = read_sweep_info(Path(str(config.hydra.sweep.dir)))
        if info is not None and info.get("parent_run_id") in _OPEN_SWEEPS:
            if finish_sweep(_OPEN_SWEEPS[info["parent_run_id"]]) == "FAILED":
                sys.exit(1)  # the other jobs ran; the listing of failed ones is logged above


def n_sweep_jobs(config: DictConfig) -> int | None:
    """The number of jobs a basic-sweeper multirun launches (None for other sweepers)."""
    target = str(OmegaConf.select(config, "hydra.sweeper._target_") or "")
    if "basic_sweeper" not in target and not target.endswith(".CachedBasicSweeper"):
        return None
    try:
        from .cli import expand_sweep

        args = [f"{k}={v}" for k, v in (OmegaConf.select(config, "hydra.sweeper.params") or {}).items()]
        args += [str(o) for o in OmegaConf.to_container(config.hydra.overrides.task)]
        return len(expand_sweep(args))
    except Exception as e:  # noqa: BLE001 - counting is a courtesy; the sweep itself decides
        logger.debug("could not count the sweep's jobs: %s", e)
        return None


def figures_aside(config: DictConfig) -> bool:
    """Whether a sweep's jobs draw their figures in a second process (:mod:`pipelines.figure_drawer`):
    jobs one after another (Hydra's basic launcher, or the parallel one with ``n_jobs=1``) with a
    second core free for it, or on the parallel launcher when the drawer listens for its forked
    workers (:func:`drawer_shares_cores`)."""
    from .figure_drawer import free_core

    target = str(OmegaConf.select(config, "hydra.launcher._target_") or "")
    one_at_a_time = target.endswith("BasicLauncher") or (
        target.endswith(".ParallelLauncher") and _parallel_n_jobs(config) == 1)
    return (one_at_a_time and free_core()) or drawer_shares_cores(config)


def _parallel_n_jobs(config: DictConfig) -> int | None:
    """The parallel launcher's concurrent jobs (``n_jobs``, -1 resolved), or None if not set or
    out of range."""
    from hydra_plugins.ndf2hf_launcher.parallel_launcher import LauncherOptionError, resolve_n_jobs

    n_jobs = OmegaConf.select(config, "hydra.launcher.n_jobs")
    try:
        return None if n_jobs is None else resolve_n_jobs(int(n_jobs))
    except (LauncherOptionError, TypeError, ValueError):
        return None


def drawer_shares_cores(config: DictConfig) -> bool:
    """Whether a sweep's figure drawers run beside jobs on every core: the parallel launcher's
    forked workers connect to the drawers :func:`pipelines.figure_drawer.start_early` started for
    them. Its jobs then draw aside, and wait for their figures when a time budget sets their
    work (:func:`pipelines.synthesize.figure_place`)."""
    from . import figure_drawer

    target = str(OmegaConf.select(config, "hydra.launcher._target_") or "")
    return (target.endswith(".ParallelLauncher") and str(OmegaConf.select(config, "hydra.launcher.start")) == "fork"
            and figure_drawer.serves_forked_workers())


def threads_per_job(config: DictConfig) -> int | None:
    """The cores one job of a sweep gets from its launcher's own resource key, so jobs that thread
    inside do not oversubscribe: ``parallel`` and joblib ``cores // n_jobs``; submitit (``slurm``)
    ``cpus_per_task``; Ray ``ray.remote.num_cpus``; None (all cores) for the serial launcher."""
    target = str(OmegaConf.select(config, "hydra.launcher._target_") or "")
    if "joblib" in target.lower() or target.endswith(".ParallelLauncher"):
        from hydra_plugins.ndf2hf_launcher.cores import cores_per_job

        return cores_per_job(int(OmegaConf.select(config, "hydra.launcher.n_jobs") or 1))
    if "submitit" in target.lower():
        v = OmegaConf.select(config, "hydra.launcher.cpus_per_task")
        return int(v) if v else None
    if "ray" in target.lower():
        v = OmegaConf.select(config, "hydra.launcher.ray.remote.num_cpus")
        return max(1, int(v)) if v else None
    return None
