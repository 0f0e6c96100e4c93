"""``python -m pipelines.synthesize [overrides]``: one heightfield, one MLflow run, per Hydra job.

Order of a job:

1. ``OmegaConf.to_object(cfg)`` and :func:`pipelines.jobs.prepare` (target, binned NDF, schedule,
   strategy options). Invalid input ends a single run with one line on stderr and exit status 2,
   before anything touches MLflow (in a sweep the parent has already checked every job).
2. The MLflow run starts: params = the resolved config flattened (``schedule.t0``, ...), tags
   ``strategy``, ``target``, ``sweep_id`` (sweeps only), ``git_commit``, ``git_dirty``, ``command``.
3. :func:`ndf2hf.synthesize` runs with a throttled progress line on stderr.
4. Curves (``mse``, ``temperature``, ``acceptance_rate`` against step = iteration), summary metrics
   and the artifacts (at the artifact root) are logged; the run ends FINISHED.

Ctrl-C: the core returns the best heightfield so far; everything is logged, the run ends KILLED and
the process exits 130. Any other error after the run started: the config, ``error.txt`` and tag
``error`` are logged, the run ends FAILED and the error propagates (Hydra reports the job failed).

The task function returns ``best_mse``, so a Hydra sweeper (e.g. Optuna) can minimise it.
"""

from __future__ import annotations

import logging
import math
import sys
import time
import traceback
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from . import config as _config  # noqa: F401 - registers the schemas
from .jobs import PROG, ConfigError, Job, prepare_from_dictconfig

logger = logging.getLogger(__name__)

MODULE = "pipelines.synthesize"
#: Files every run leaves at its artifact root (besides the Hydra config).
ARTIFACTS = ("heightfield.npy", "target_ndf.csv", "measured_ndf.csv", "ndf.png", "heightfield.png",
             "heightfield_3d.png", "mse_curve.png", "config.yaml")
EXIT_CONFIG = 2
EXIT_INTERRUPTED = 130


class Progress:
    """``callback(state)`` for the core: a one-line progress report on ``stream``, at most once per
    ``interval`` seconds (``\\r``-rewritten on a terminal; plain lines, less often, otherwise)."""

    def __init__(self, label: str, stream=None, interval: float | None = None):
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = interval if interval is not None else (1.0 if self.tty else 5.0)
        self.label = label
        self._last = -math.inf
        self._written = False

    def line(self, iteration: int, iterations: int, best: float, rate: float) -> str:
        return (f"{self.label} {iteration}/{iterations} it  best MSE {best:.5g}  "
                f"{rate:,.0f} it/s")

    def __call__(self, state) -> None:
        now = time.monotonic()
        if state.iteration >= state.iterations or now - self._last < self.interval:
            return None
        self._last = now
        rate = state.iteration / state.elapsed_s if state.elapsed_s > 0 else float("nan")
        self._write(self.line(state.iteration, state.iterations, state.best_loss, rate))
        return None

    def _write(self, text: str) -> None:
        if self.tty:
            self.stream.write("\r\033[K" + text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        self._written = True

    def finish(self, result) -> None:
        """The final line (always written), ending the ``\\r`` line on a terminal."""
        self._write(self.line(result.n_iters, result.n_iters, result.loss, result.iterations_per_s)
                    + f"  ({result.status}, {result.wall_time_s:.2f} s)")
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _hydra_context() -> tuple[bool, int | None, Path | None, list[str], dict]:
    """(multirun?, job number, sweep dir, task overrides, choices) of the running Hydra job."""
    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    num = hc.job.get("num") if multirun else None
    sweep_dir = Path(str(hc.sweep.dir)).resolve() if multirun else None
    overrides = [str(o) for o in hc.overrides.task]
    choices = {str(k): str(v) for k, v in hc.runtime.choices.items() if not str(k).startswith("hydra/")}
    return multirun, num, sweep_dir, overrides, choices


def reproduce_overrides(overrides: list[str], seed: int) -> list[str]:
    """The job's overrides with ``seed=`` made explicit."""
    if not any(o.lstrip("+~").split("=", 1)[0] == "seed" for o in overrides):
        overrides = [*overrides, f"seed={seed}"]
    return overrides


def run_name(job: Job, num: int | None) -> str:
    c = job.conf
    name = f"{job.strategy} {c.target.name} n{c.resolution} seed{c.seed}"
    return name if num is None else f"#{num} {name}"


def write_artifacts(out: Path, job: Job, result) -> dict[str, float]:
    """Write every artifact into ``out``; return the evaluation metrics."""
    import numpy as np

    import ndf2hf
    from ndf2hf.surfaces import autocorrelation_length, height_rms
    from ndf2hf.targets import save_heightfield_png

    from . import plotting

    c = job.conf
    out.mkdir(parents=True, exist_ok=True)
    h = np.asarray(result.heightfield, dtype=np.float64)
    np.save(out / "heightfield.npy", h)
    measured = ndf2hf.measure_ndf(h, theta_edges=job.theta_edges, phi_edges=job.phi_edges,
                                  boundary=c.boundary, dx=c.dx)
    job.target_ndf.to_csv(out / "target_ndf.csv")
    measured.to_csv(out / "measured_ndf.csv")
    png_lo, png_hi = save_heightfield_png(h, out / "heightfield.png")  # 0 and 65535 stand for these
    plotting.save(plotting.plot_ndf(job.target_ndf, measured, mse=result.loss,
                                    title=f"{job.strategy}: target beside measured NDF"), out / "ndf.png")
    plotting.save(plotting.plot_heightfield_3d(h, reference=job.target_heightfield, dx=c.dx),
                  out / "heightfield_3d.png")
    plotting.save(plotting.plot_run_curve(result.history), out / "mse_curve.png")
    if job.target_heightfield is not None:
        np.save(out / "target_heightfield.npy", job.target_heightfield)
    hist = result.history
    np.savetxt(out / "history.csv",
               np.column_stack([hist.iteration, hist.mse, hist.best_mse, hist.temperature, hist.acceptance_rate]),
               delimiter=",", header="iteration,mse,best_mse,temperature,acceptance_rate", comments="",
               fmt=["%d", "%.17g", "%.17g", "%.17g", "%.17g"])
    metrics = ndf2hf.evaluate(h, job.target, theta_edges=job.theta_edges, phi_edges=job.phi_edges,
                              boundary=c.boundary, dx=c.dx, heldout_factor=c.ndf.heldout_factor)
    metrics.pop("mse", None)  # == best_mse; the name "mse" is the curve
    metrics["autocorrelation_length"] = autocorrelation_length(h, dx=c.dx)
    metrics["height_rms"] = height_rms(h)
    metrics["height_min"], metrics["height_max"] = png_lo, png_hi
    return metrics


def summary_metrics(result) -> dict[str, float]:
    init = float(result.initial_loss)
    return {
        "best_mse": float(result.loss),
        "initial_mse": init,
        "iterations_done": int(result.n_iters),
        "wall_time_s": float(result.wall_time_s),
        "iterations_per_s": float(result.iterations_per_s),
        "n_accepted": int(result.n_accepted),
        "best_over_initial": float(result.loss) / init if init > 0 else float("nan"),
    }


def run(job: Job, cfg: DictConfig) -> float:
    """Run one prepared job as an MLflow run; returns ``best_mse``."""
    import ndf2hf

    from . import tracking

    c = job.conf
    multirun, num, sweep_dir, overrides, choices = _hydra_context()
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    uri = tracking.resolve_tracking_uri(c.mlflow.tracking_uri)
    sweep = tracking.read_sweep_info(sweep_dir) if multirun else None
    if sweep is not None and (sweep.get("tracking_uri") != uri or sweep.get("experiment") != c.mlflow.experiment):
        sweep = None  # this job logs elsewhere than the sweep's parent
    exp_id = sweep["experiment_id"] if sweep else tracking.ensure_store(uri, c.mlflow.experiment)
    client = tracking.client(uri)

    resolved = OmegaConf.to_container(cfg, resolve=True)
    command = tracking.command_line(MODULE, reproduce_overrides(overrides, c.seed))
    git = tracking.git_info()
    tags = {
        tracking.KIND_TAG: "synthesize",
        "strategy": job.strategy,
        "target": c.target.name,
        "schedule": c.schedule.name,
        "command": command,
        "hydra_output_dir": str(out_dir),
        "mlflow.note.content": (
            "Reproduce:\n\n```\n" + (f"git checkout {git['git_commit']}\n" if git.get("git_commit") else "")
            + command + "\n```\n"
        ),
    }
    if "experiment" in choices and choices["experiment"] not in ("None", "null"):
        tags["experiment_preset"] = choices["experiment"]
    if sweep is not None:
        tags.update({"sweep_id": sweep["sweep_id"], "mlflow.parentRunId": sweep["parent_run_id"], "job_num": num})
    run_id = tracking.start_run(client, exp_id, run_name=run_name(job, num), tags=tags,
                                params=tracking.flatten(resolved))
    logger.info("MLflow run %s (experiment %s, %s)", run_id, c.mlflow.experiment, uri)

    art = out_dir / "artifacts"
    art.mkdir(parents=True, exist_ok=True)
    (art / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True), encoding="utf-8")
    label = f"[job {num}]" if num is not None else f"[{job.strategy}]"
    progress = Progress(label) if c.progress else None
    try:
        start_ms = int(time.time() * 1000)
        result = ndf2hf.synthesize(job.target, rng=c.seed, callback=progress, **job.synthesize_kwargs())
        if progress is not None:
            progress.finish(result)
        tracking.log_curves(client, run_id, result.history, start_ms=start_ms, wall_time_s=result.wall_time_s)
        metrics = summary_metrics(result)
        metrics.update(write_artifacts(art, job, result))
        tracking.log_metrics(client, run_id, metrics)
        tracking.set_tags(client, run_id, {"stop_status": result.status, "stop_message": result.message})
        _log_files(client, run_id, art, out_dir)
    except BaseException as e:
        status = "KILLED" if isinstance(e, KeyboardInterrupt) else "FAILED"
        try:
            (art / "error.txt").write_text("".join(traceback.format_exception(e)), encoding="utf-8")
            tracking.set_tags(client, run_id, {"error": f"{type(e).__name__}: {e}"[:5000]})
            _log_files(client, run_id, art, out_dir)
        finally:
            tracking.end_run(client, run_id, status)
        raise
    if result.status == "interrupted":
        tracking.end_run(client, run_id, "KILLED")
        logger.warning("interrupted: logged the best heightfield so far (MSE %.6g); run %s KILLED",
                       result.loss, run_id)
        sys.exit(EXIT_INTERRUPTED)
    if result.status == "failed":
        tracking.end_run(client, run_id, "FAILED")
        raise RuntimeError(f"solver failed: {result.message}")
    tracking.end_run(client, run_id, "FINISHED")
    logger.info("best MSE %.6g (initial %.6g) after %d iterations in %.2f s (%s)", result.loss,
                result.initial_loss, result.n_iters, result.wall_time_s, result.message)
    return float(result.loss)


def _log_files(client, run_id: str, art: Path, out_dir: Path) -> None:
    from . import tracking

    tracking.log_artifacts(client, run_id, sorted(p for p in art.iterdir() if p.is_file()))
    hydra_dir = out_dir / ".hydra"
    if hydra_dir.is_dir():
        tracking.log_artifacts(client, run_id, sorted(hydra_dir.iterdir()), artifact_path="hydra")
    tracking.log_artifacts(client, run_id, sorted(out_dir.glob("*.log")), artifact_path="hydra")


@hydra.main(config_path=str(_config.CONF_DIR), config_name="config", version_base="1.3")
def task(cfg: DictConfig) -> float:
    """The Hydra task: validate, then :func:`run`."""
    try:
        job = prepare_from_dictconfig(cfg)
    except ConfigError as e:
        if HydraConfig.get().mode == RunMode.MULTIRUN:
            raise  # Hydra reports the failed job (compactly) at the end of the sweep
        sys.stderr.write(f"{PROG}: error: {e}\n")
        sys.stderr.flush()
        sys.exit(EXIT_CONFIG)
    return run(job, cfg)


def main() -> None:
    """Console script ``ndf2hf-synthesize``."""
    task()


if __name__ == "__main__":
    # Run through the package module, so that the task function pickles by reference (joblib).
    from pipelines.synthesize import main as _main

    _main()
