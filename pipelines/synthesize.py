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


class Monitor:
    """The core's ``callback(state)`` for a run: progress, periodic checkpoints, a coarse curve.

    Keeps the last state's ``snapshot`` so that, should the run fail or be killed, the best
    heightfield and a checkpoint can still be logged.
    """

    def __init__(self, progress, art: Path, client, run_id: str, every_s: float | None,
                 fail_at: int | None = None):
        self.progress, self.art, self.client, self.run_id = progress, art, client, run_id
        self.every_s, self.fail_at = every_s, fail_at
        self.last_state = None
        self.curve: list[tuple[int, float, float]] = []
        self._last_ckpt = time.monotonic()
        self.n_checkpoints = 0

    def __call__(self, state):
        self.last_state = state
        self.curve.append((int(state.iteration), float(state.loss), float(state.best_loss)))
        if self.progress is not None:
            self.progress(state)
        if self.fail_at is not None and state.iteration >= self.fail_at:
            raise RuntimeError(f"debug.fail_at_iteration={self.fail_at} reached at iteration {state.iteration}")
        if (self.every_s is not None and state.snapshot is not None
                and time.monotonic() - self._last_ckpt >= self.every_s):
            self.checkpoint(state.snapshot(), state.iteration)
        return None

    def checkpoint(self, arrays: dict, iteration: int) -> Path:
        """Write ``checkpoint.npz`` (the solver state) and log it, replacing the previous one."""
        import numpy as np

        from . import tracking

        path = self.art / "checkpoint.npz"
        tmp = self.art / "checkpoint.tmp.npz"
        np.savez(tmp, iteration=np.int64(iteration), **arrays)
        tmp.replace(path)
        tracking.log_artifacts(self.client, self.run_id, [path])
        self._last_ckpt = time.monotonic()
        self.n_checkpoints += 1
        return path

    def salvage(self) -> None:
        """After a failure: log the best heightfield, a checkpoint and the coarse curve so far."""
        import numpy as np

        from . import tracking

        st = self.last_state
        if st is not None and st.snapshot is not None:
            arrays = st.snapshot()
            np.save(self.art / "heightfield.npy", np.asarray(arrays["best_h"], dtype=np.float64))
            if "rng" in arrays:
                self.checkpoint(arrays, st.iteration)
        if self.curve:
            it, cur, best = (np.array(v) for v in zip(*self.curve))
            tracking.log_series(self.client, self.run_id, {"mse": cur, "best_mse_so_far": best}, it)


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


def write_artifacts(out: Path, job: Job, result, details: dict | None = None) -> dict[str, float]:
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
    metrics.update(analyse(out, job, h, details))
    return metrics


_SAID: set[str] = set()


def _say_once(key: str, msg: str, *args) -> None:
    if key not in _SAID:
        _SAID.add(key)
        logger.info(msg, *args)


#: Mitsuba 3's scalar variant crashed here (segfault) on meshes above about 2^20 triangles; keep
#: the 3 x 3 tiling below that and render a single copy of larger heightfields (their borders
#: are then a small fraction of the view).
MAX_RENDER_TRIANGLES = 1_000_000


#: Ray-cast points per direction when ``analysis.masking_samples`` is null: one per triangle up to
#: this many (a random subset beyond; the sampling error is then about 1e-3), so a 1024^2 run's
#: masking costs about as much as a 362^2 one's.
MAX_MASKING_SAMPLES = 1 << 18


#: Incidences (theta_i, phi_i) for masking resolved by facet orientation: grazing, where Smith's
#: assumption that masking does not depend on the facet's orientation matters.
ORIENTATION_DIRECTIONS = [(t, p) for t in (60.0, 75.0, 85.0) for p in (0.0, 90.0)]


def masking_samples(a, h) -> int:
    return a.masking_samples if a.masking_samples is not None else min(2 * h.size, MAX_MASKING_SAMPLES)


def render_tiles(h) -> int:
    return 3 if 2 * 9 * h.size <= MAX_RENDER_TRIANGLES else 1


def analyse(out: Path, job: Job, h, details: dict | None = None) -> dict[str, float]:
    """Masking against Smith G1, rendered appearance and the mesh export (``analysis.*``); writes
    ``masking.csv``/``.png``, ``brdf.csv``, ``appearance.png`` and ``heightfield.<ply|obj>``.

    ``details``, if given, receives what was measured (``masking``: the masking curves,
    ``orientation``: masking by facet orientation, ``brdf``: the BRDF table) for callers that
    compare surfaces (:mod:`pipelines.ambiguity`)."""
    details = {} if details is None else details
    import numpy as np

    from . import plotting

    c = job.conf
    a = c.analysis
    metrics: dict[str, float] = {}
    if a.mesh != "none":
        from ndf2hf.mesh import export_mesh

        export_mesh(h, out / f"heightfield.{a.mesh}", dx=c.dx, boundary=c.boundary)
    if a.masking and c.boundary != "periodic":
        _say_once("masking", "masking is measured on periodic heightfields only (boundary=%s): skipped", c.boundary)
    elif a.masking:
        from ndf2hf.masking import masking_curves, masking_curves_to_csv

        theta = np.arange(0.0, 85.0 + 1e-9, a.masking_theta_step)
        curves = masking_curves(h, job.target, theta_deg=theta, phi_deg=a.masking_phi, dx=c.dx,
                                n_samples=masking_samples(a, h), rng=c.seed)
        masking_curves_to_csv(curves, out / "masking.csv")
        plotting.save(plotting.plot_masking(curves), out / "masking.png")
        metrics["g1_rmse"] = curves["g1_rmse"]
        metrics["g1_max_abs"] = curves["g1_max_abs"]
        from ndf2hf.masking import masking_by_orientation

        orient = masking_by_orientation(h, ORIENTATION_DIRECTIONS, dx=c.dx, n_samples=masking_samples(a, h),
                                        rng=c.seed)
        metrics["g1_orientation_spread"] = orient["orientation_spread_rms"]  # 0 under Smith's assumption
        details.update(masking=curves, orientation=orient)
    if a.render != "off":
        from . import render

        if not render.mitsuba_available():
            if a.render == "on":
                raise RuntimeError("analysis.render=on but Mitsuba 3 is not installed: pip install -e '.[render]'")
            _say_once("render", "Mitsuba 3 is not installed: rendered appearance skipped (pip install -e '.[render]')")
        elif getattr(job.target, "name", None) not in ("beckmann", "ggx"):
            _say_once("render-target", "rendered appearance needs a beckmann or ggx target: skipped")
        else:
            pairs = render.render_pairs(h, job.target, dx=c.dx, boundary=c.boundary, spp=a.render_spp,
                                        pixels=a.render_pixels, seed=c.seed, tiles=render_tiles(h))
            table = render.brdf_table(pairs)
            table.to_csv(out / "brdf.csv", index=False)
            plotting.save(plotting.plot_appearance(render.appearance_figure_data(pairs=pairs)), out / "appearance.png")
            metrics["brdf_rel_error"] = render.brdf_rel_error(table)
            details["brdf"] = table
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
    resume_state = load_resume(client, c, resolved) if c.resume else None
    run_id = tracking.start_run(client, exp_id, run_name=run_name(job, num), tags=tags,
                                params=tracking.flatten(resolved))
    logger.info("MLflow run %s (experiment %s, %s)", run_id, c.mlflow.experiment, uri)

    art = out_dir / "artifacts"
    art.mkdir(parents=True, exist_ok=True)
    (art / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True), encoding="utf-8")
    label = f"[job {num}]" if num is not None else f"[{job.strategy}]"
    progress = Progress(label) if c.progress else None
    monitor = Monitor(progress, art, client, run_id, c.checkpoint_every_s, c.debug.fail_at_iteration)
    if resume_state is not None:
        tracking.set_tags(client, run_id, {"resumed_from": c.resume,
                                           "resumed_at_iteration": int(resume_state["iteration"])})
    old_term = _install_sigterm()
    try:
        start_ms = int(time.time() * 1000)
        kwargs = job.synthesize_kwargs()
        if resume_state is not None:
            kwargs["resume"] = {k: v for k, v in resume_state.items() if k != "iteration"}
        result = ndf2hf.synthesize(job.target, rng=c.seed, callback=monitor, **kwargs)
        if progress is not None:
            progress.finish(result)
        tracking.log_curves(client, run_id, result.history, start_ms=start_ms, wall_time_s=result.wall_time_s)
        metrics = summary_metrics(result)
        metrics.update(write_artifacts(art, job, result))
        tracking.log_metrics(client, run_id, metrics)
        tracking.set_tags(client, run_id, {"stop_status": result.status, "stop_message": result.message})
        if result.checkpoint is not None and result.status not in ("converged", "max_iterations"):
            monitor.checkpoint(result.checkpoint.to_arrays(), result.n_iters)  # resumable
        _log_files(client, run_id, art, out_dir)
    except BaseException as e:
        status = "KILLED" if isinstance(e, (KeyboardInterrupt, SystemExit)) else "FAILED"
        try:
            (art / "error.txt").write_text("".join(traceback.format_exception(e)), encoding="utf-8")
            tracking.set_tags(client, run_id, {"error": f"{type(e).__name__}: {e}"[:5000]})
            try:
                monitor.salvage()
            finally:
                _log_files(client, run_id, art, out_dir)
        finally:
            tracking.end_run(client, run_id, status)
            _restore_sigterm(old_term)
        if multirun and status == "FAILED" and not isinstance(e, MemoryError):
            logger.error("job %s failed (%s: %s); run %s FAILED; the sweep goes on", num, type(e).__name__, e, run_id)
            return math.nan
        raise
    _restore_sigterm(old_term)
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


#: Config keys that may differ between a run and its resumption.
RESUME_FREE_KEYS = ("resume", "mlflow.", "progress", "checkpoint_every_s", "time_budget_s", "debug.")


def load_resume(client, c, resolved: dict) -> dict:
    """The checkpoint of run ``c.resume`` as arrays, after checking it can be continued here:
    an annealing strategy with one chain, and the same config except :data:`RESUME_FREE_KEYS`."""
    import numpy as np

    from . import tracking

    if c.strategy.name not in ("basic", "theta", "phi") or getattr(c.strategy, "chains", 1) != 1:
        raise ConfigError("resume: only annealing runs (strategy basic, theta or phi) with strategy.chains=1 "
                          "can be resumed")
    try:
        old = client.get_run(c.resume)
    except Exception as e:  # noqa: BLE001 - mlflow raises several kinds
        raise ConfigError(f"resume: no MLflow run {c.resume!r} in {tracking.resolve_tracking_uri(c.mlflow.tracking_uri)} "
                          f"({type(e).__name__})") from None
    mine = tracking.flatten(resolved)
    diff = sorted(k for k in set(mine) | set(old.data.params)
                  if not k.startswith(RESUME_FREE_KEYS) and mine.get(k) != old.data.params.get(k))
    if diff:
        shown = ", ".join(f"{k}={old.data.params.get(k)!r} there, {mine.get(k)!r} here" for k in diff[:5])
        raise ConfigError(f"resume: the config differs from run {c.resume}'s: {shown}; resume with the same "
                          f"overrides (see its tag 'command')")
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        try:
            path = tracking.download_artifact(tracking.resolve_tracking_uri(c.mlflow.tracking_uri), c.resume,
                                              "checkpoint.npz", d)
        except Exception:  # noqa: BLE001
            raise ConfigError(f"resume: run {c.resume} has no checkpoint.npz artifact (it finished, or "
                              "checkpoint_every_s was null and it stopped before writing one)") from None
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k].copy() for k in z.files}


def _install_sigterm():
    """SIGTERM (a scheduler's or ``kill``'s) ends the run like Ctrl-C: best so far logged, KILLED."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt("SIGTERM")

    return signal.signal(signal.SIGTERM, handler)


def _restore_sigterm(old) -> None:
    import signal
    import threading

    if old is not None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, old)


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
        return run(job, cfg)  # raises ConfigError only before its MLflow run starts (resume checks)
    except ConfigError as e:
        if HydraConfig.get().mode == RunMode.MULTIRUN:
            raise  # Hydra reports the failed job (compactly) at the end of the sweep
        sys.stderr.write(f"{PROG}: error: {e}\n")
        sys.stderr.flush()
        sys.exit(EXIT_CONFIG)


def main() -> None:
    """Console script ``ndf2hf-synthesize``."""
    task()


if __name__ == "__main__":
    # Run through the package module, so that the task function pickles by reference (joblib).
    from pipelines.synthesize import main as _main

    _main()
