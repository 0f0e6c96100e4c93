"""``python -m pipelines.synthesize [overrides]``: one heightfield, one MLflow run, per Hydra job.

:func:`run_job` is the task: it takes the typed :class:`~pipelines.config.SynthesizeConfig` and a
:class:`JobContext` (where to write, which sweep) and knows nothing of Hydra, so tests call it
in-process. The ``@hydra.main`` shell :func:`task` only builds those two from Hydra's state.

Order of a job:

1. :func:`pipelines.jobs.prepare`: the target (binned once), the schedule, the strategy's options.
   Invalid input is a :class:`~pipelines.jobs.ConfigError` before anything touches MLflow (the
   command line was already checked, every sweep job included, by :func:`pipelines.cli.guard`).
2. The run starts (:class:`pipelines.recorder.RunRecorder`): params = the resolved config
   flattened, without options the strategy does not use; tags ``strategy``, ``target``,
   ``command`` (the reproduce command), ``config_hash``, ``ndf2hf.env`` (environment), ...
3. :func:`ndf2hf.synthesize` with a progress line and periodic checkpoints.
4. Curves, summary metrics and artifacts (:mod:`pipelines.analysis`); the run ends FINISHED.

Ctrl-C or SIGTERM: the best heightfield so far is recorded, the run ends KILLED, exit 130. Any
other error: ``error.txt``, tag ``error``, the best heightfield and curve so far; the run ends
FAILED. If recording itself fails, one line names the folder that keeps everything, exit 1.

The task returns ``best_mse``, so a Hydra sweeper (e.g. Optuna) can minimise it.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import sys
import time

if __name__ == "__main__":  # python -m pipelines.synthesize: what starts before this process imports the core
    from pipelines.startup import start_early

    start_early(sys.argv[1:])
from dataclasses import dataclass
from pathlib import Path

import hydra
from omegaconf import DictConfig

from . import config as _config  # noqa: F401 - registers the schemas
from .config import SynthesizeConfig
from .cli import EXIT_INTERRUPTED
from .jobs import PROG, ConfigError, Job, load_config, prepare, run_params

logger = logging.getLogger(__name__)

MODULE = "pipelines.synthesize"
#: Files every run leaves at its artifact root.
ARTIFACTS = ("heightfield.npy", "target_ndf.csv", "measured_ndf.csv", "ndf.png", "heightfield.png",
             "heightfield_3d.png", "config.yaml", "history.csv")
EXIT_CONFIG = 2
EXIT_RECORDING = 1
#: Curves that mean something for annealing only (projection has no temperature or acceptance).
ANNEAL_CURVES = ("mse", "temperature", "acceptance_rate")


@dataclass(frozen=True)
class JobContext:
    """Where a job runs: everything :func:`run_job` needs besides its config.

    Attributes:
        out_dir: the job's own folder (artifacts that cannot go straight to the store land here).
        overrides: the job's command-line overrides (for the reproduce command).
        num: the job's number in a sweep (None for a single run).
        sweep: the sweep's parent-run record (:func:`pipelines.tracking.read_sweep_info`) or None.
        preset: the ``experiment=`` preset, if any.
        hydra_dir: Hydra's ``.hydra`` folder of the job (logged under ``hydra/``), if any.
        multirun: part of a sweep: a failing job is recorded FAILED and the sweep goes on.
        figures_aside: a figure drawer (:mod:`pipelines.figure_drawer`) serves this job: a single
            run's, a sequential sweep's, a parallel sweep's forked worker's (where the figures go:
            :func:`figure_place`).
    """

    out_dir: Path
    overrides: tuple[str, ...] = ()
    num: int | None = None
    sweep: dict | None = None
    preset: str | None = None
    hydra_dir: Path | None = None
    multirun: bool = False
    figures_aside: bool = False


def reproduce_overrides(overrides, seed: int) -> list[str]:
    """The job's overrides with ``seed=`` made explicit."""
    overrides = list(overrides)
    if not any(o.lstrip("+~").split("=", 1)[0] == "seed" for o in overrides):
        overrides = [*overrides, f"seed={seed}"]
    return overrides


def run_name(job: Job, ctx: JobContext) -> str:
    """``basic step_size=0.1 seed=3``: the strategy, then the keys this sweep varies, then the seed."""
    c = job.conf
    swept = [k for k in (ctx.sweep or {}).get("swept_keys", []) if k not in ("strategy", "seed")]
    values = dict(o.lstrip("+~").split("=", 1) for o in ctx.overrides if "=" in o)
    parts = [job.strategy] + [f"{k}={values[k]}" for k in swept if k in values]
    if not swept:
        parts += [c.target.name, f"n{c.resolution}"]
    return " ".join(parts + [f"seed={c.seed}"])


def run_tags(job: Job, ctx: JobContext, command: str) -> dict:
    from . import tracking

    c = job.conf
    git = tracking.git_info()
    tags = {
        tracking.KIND_TAG: "synthesize",
        "strategy": job.strategy,
        "target": c.target.name,
        "command": command,
        "hydra_output_dir": str(ctx.out_dir),
        "config_hash": tracking.config_hash(run_params(c)),
        tracking.ENV_TAG: tracking.environment_json(),
        "mlflow.note.content": (
            "Reproduce:\n\n```\n" + (f"git checkout {git['git_commit']}\n" if git.get("git_commit") else "")
            + command + "\n```\n"
        ),
    }
    if c.uses("schedule"):
        tags["schedule"] = c.schedule.name
    if getattr(job.target, "unit", None) is not None:  # a measured target
        tags["unit"] = job.target.unit  # of heights, dx and dy
        tags["target_dx"], tags["target_dy"] = job.target.dx, job.target.dy  # the measurement's own spacing
    if ctx.preset:
        tags["experiment_preset"] = ctx.preset
    if ctx.sweep is not None:
        tags.update({"sweep_id": ctx.sweep["sweep_id"], "mlflow.parentRunId": ctx.sweep["parent_run_id"],
                     "job_num": ctx.num})
    return tags


def run_job(conf: SynthesizeConfig, ctx: JobContext) -> float:
    """Run one job as an MLflow run; returns ``best_mse`` (NaN for a failed job of a sweep).

    Raises:
        ConfigError: invalid input, before any run starts.
    """
    from . import tracking
    from .progress import Monitor, Progress
    from .recorder import RecordingError, RunRecorder

    from .recorder import finish_deferred

    job = prepare(conf)
    c = job.conf
    finish_deferred()  # the runs of earlier jobs whose figures are drawn by now
    from ndf2hf.threads import set_max_threads

    set_max_threads(c.threads if c.threads is not None else (ctx.sweep or {}).get("threads_per_job"))
    uri = tracking.resolve_tracking_uri(c.mlflow.tracking_uri)
    sweep = ctx.sweep
    if sweep is not None and (sweep.get("tracking_uri") != uri or sweep.get("experiment") != c.mlflow.experiment):
        sweep = None  # this job logs elsewhere than the sweep's parent
        ctx = JobContext(**{**ctx.__dict__, "sweep": None})
    try:
        exp_id = sweep["experiment_id"] if sweep else tracking.check_store(uri, c.mlflow.experiment)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    client = tracking.client(uri)
    resume_state = None
    if c.resume:
        from .resume import load_resume

        resume_state = load_resume(client, c)
    elif ctx.multirun and c.relaunch == "skip_finished":
        done, resume_state, resume_from = _relaunch(client, exp_id, job, ctx)
        if done is not None:
            return done
        if resume_from is not None:
            c = dataclasses.replace(c, resume=resume_from)
            job = dataclasses.replace(job, conf=c)
    command = tracking.command_line(MODULE, reproduce_overrides(ctx.overrides, c.seed))
    try:
        rec = RunRecorder.start(uri, exp_id, run_name=run_name(job, ctx), tags=run_tags(job, ctx, command),
                                params=run_params(c), local_dir=Path(ctx.out_dir) / "artifacts", client=client)
    except Exception as e:
        # no run exists and nothing was computed; said here, since Hydra keeps a job's error quietly
        logger.error("job %s: could not start its run on %s (%s: %s); nothing was computed", ctx.num, uri,
                     type(e).__name__, tracking.first_line(e))
        raise
    logger.info("MLflow run %s (experiment %s, %s)", rec.run_id, c.mlflow.experiment, uri)
    label = f"[job {ctx.num}]" if ctx.num is not None else f"[{job.strategy}]"
    progress = Progress(label) if c.progress else None
    monitor = Monitor(progress, rec, c.checkpoint_every_s, c.debug.fail_at_iteration, c.time_budget_s)
    old_term = _install_sigterm()
    try:
        with rec:
            rec.write_text("config.yaml", _config_yaml(c))
            if resume_state is not None:
                rec.set_tags({"resumed_from": c.resume, "resumed_at_iteration": int(resume_state["iteration"])})
            kwargs = {}
            if resume_state is not None:
                kwargs["resume"] = {k: v for k, v in resume_state.items() if k != "iteration"}
            result, _ = solve_and_record(job, rec, monitor=monitor, progress=progress,
                                         figures=figure_place(c, ctx), **kwargs)
            if ctx.hydra_dir is not None and Path(ctx.hydra_dir).is_dir():
                rec.log_files(sorted(Path(ctx.hydra_dir).iterdir()), artifact_path="hydra")
            if result.status == "interrupted":
                rec.end("KILLED")
            elif result.status == "failed":
                rec.end("FAILED")
    except RecordingError as e:
        _restore_sigterm(old_term)
        logger.error("%s", e)
        if ctx.multirun:
            return math.nan
        sys.stderr.write(f"{PROG}: error: {e}\n")
        sys.exit(EXIT_RECORDING)
    except BaseException as e:
        _restore_sigterm(old_term)
        if ctx.multirun and not isinstance(e, (KeyboardInterrupt, SystemExit, MemoryError)):
            logger.error("job %s failed (%s: %s); run %s FAILED; the sweep goes on", ctx.num, type(e).__name__,
                         e, rec.run_id)
            return math.nan
        raise
    _restore_sigterm(old_term)
    if not ctx.multirun:
        finish_deferred(block=True)  # a single run ends with its figures recorded
    if result.status == "interrupted":
        logger.warning("interrupted: recorded the best heightfield so far (MSE %.6g); run %s KILLED",
                       result.loss, rec.run_id)
        sys.exit(EXIT_INTERRUPTED)
    if result.status == "failed":
        raise RuntimeError(f"solver failed: {result.message}")
    logger.info("best MSE %.6g (initial %.6g) after %d iterations in %.2f s (%s)", result.loss,
                result.initial_loss, result.n_iters, result.wall_time_s, result.message)
    return float(result.loss)


#: Where a job's per-run figures are drawn (:func:`figure_place`): in the job's own process; by
#: the figure drawer while the job goes on (the run ends once they are in); by the figure drawer
#: while the job waits for them.
FIGURES_HERE, FIGURES_BESIDE, FIGURES_HANDED = "here", "beside", "handed"


def figure_place(conf: SynthesizeConfig, ctx: JobContext) -> str:
    """Where this job's figures are drawn (:data:`FIGURES_HERE`, ...; :mod:`pipelines.figure_drawer`).

    On a sequential sweep the drawer has a core of its own: beside the job. Beside a parallel
    sweep's jobs (``drawer_shares_cores``) a drawer drawing while its job goes on takes CPU from
    the other jobs' solves, so a job whose work a time budget sets (``time_budget_s``) hands its
    figures to the drawer and waits: the same CPU as drawing them itself, without the figures'
    first-time cost in each slot (importing matplotlib, building the figures: about 0.7 s), which
    the drawer paid while the sweep started up. There the drawer is used only where it runs (a
    forked worker connected to it)."""
    from . import figure_drawer

    if not ctx.figures_aside:
        return FIGURES_HERE
    if not (ctx.sweep or {}).get("drawer_shares_cores"):
        return FIGURES_BESIDE
    if not figure_drawer.started():
        return FIGURES_HERE
    return FIGURES_BESIDE if conf.time_budget_s is None else FIGURES_HANDED


def _relaunch(client, exp_id: str, job: Job, ctx: JobContext):
    """A relaunched sweep: ``(best_mse, None, None)`` when this job FINISHED before with the same
    ``config_hash`` (skipped); ``(None, checkpoint, run_id)`` when it FAILED or was KILLED with a
    checkpoint to resume; ``(None, None, None)`` to run it (again). Records what was done in the
    sweep folder, for the parent's counts."""
    from . import tracking
    from .resume import load_resume

    c = job.conf
    prev = tracking.previous_runs(client, exp_id, tracking.config_hash(run_params(c)))
    sweep_dir = (ctx.sweep or {}).get("sweep_dir")
    for r in prev:
        if r["status"] == "FINISHED":
            logger.info("job %s: FINISHED before with the same config (run %s): skipped", ctx.num, r["run_id"])
            if sweep_dir:
                tracking.record_relaunch(sweep_dir, ctx.num, "skipped", r["run_id"])
            return r["best_mse"], None, None
    broken = [r for r in prev if r["status"] in ("FAILED", "KILLED")]
    if not broken:
        return None, None, None
    rid = broken[0]["run_id"]
    try:
        state = load_resume(client, dataclasses.replace(c, resume=rid))
    except ConfigError as e:
        logger.info("job %s: run %s %s before; running it again (%s)", ctx.num, rid, broken[0]["status"], e)
        if sweep_dir:
            tracking.record_relaunch(sweep_dir, ctx.num, "rerun", rid)
        return None, None, None
    logger.info("job %s: run %s %s before: resuming its checkpoint (iteration %d)", ctx.num, rid,
                broken[0]["status"], int(state["iteration"]))
    if sweep_dir:
        tracking.record_relaunch(sweep_dir, ctx.num, "resumed", rid)
    return None, state, rid


def solve_and_record(job: Job, rec, *, monitor=None, progress=None, details: dict | None = None,
                     figures: str = FIGURES_HERE, **kwargs):
    """Solve ``job`` and record everything a synthesis run leaves (curves, summary and evaluation
    metrics, artifacts) through the recorder ``rec``; returns ``(result, metrics)``.

    ``details``, if given, receives what the per-run analyses measured (:func:`analysis.analyse`).
    ``figures``: where the per-run figures are drawn (:func:`figure_place`): by
    :mod:`pipelines.figure_drawer`, the run ending once they are recorded
    (:meth:`RunRecorder.finish_later`), or waited for.
    On an exception the best heightfield and curve so far are recorded (``monitor.salvage``)."""
    import ndf2hf

    from . import analysis

    c = job.conf
    start_ms = int(time.time() * 1000)
    # the target's reference renders depend on nothing the solve makes: beside it, on a core it leaves
    references = analysis.start_references(job) if not kwargs else None
    try:
        result = ndf2hf.synthesize(job.target, rng=c.seed, callback=monitor, **job.synthesize_kwargs(), **kwargs)
    except BaseException:
        if monitor is not None:
            monitor.salvage()
        raise
    finally:
        if references is not None:
            references.solved()
    if progress is not None:
        progress.finish(result)
    curves = ANNEAL_CURVES if job.strategy in ndf2hf.ANNEAL_STRATEGIES else ("mse",)
    metrics = analysis.summary_metrics(result)
    # files first, then the network: should the store fail now, local_dir holds the heightfield
    draw = None
    if figures != FIGURES_HERE:
        from . import figure_drawer

        def draw(requests):
            batch = figure_drawer.shared().submit(requests)
            if figures == FIGURES_HANDED:
                batch.wait()
            else:
                rec.finish_later(batch)

    metrics.update(analysis.write_artifacts(rec.local_dir, job, result, details, draw=draw, references=references))
    rec.log(metrics=metrics, tags={"stop_status": result.status, "stop_message": result.message},
            history=result.history, start_ms=start_ms, wall_time_s=result.wall_time_s, keys=curves)
    if monitor is not None and result.checkpoint is not None and result.status not in ("converged", "max_iterations"):
        monitor.checkpoint(result.checkpoint.to_arrays(), result.n_iters)  # resumable
    rec.log_files()
    return result, metrics


def _config_yaml(conf: SynthesizeConfig) -> str:
    import dataclasses

    import yaml

    return yaml.safe_dump(dataclasses.asdict(conf), sort_keys=False)


def _install_sigterm():
    """SIGTERM (a scheduler's or ``kill``'s) ends the run like Ctrl-C: best so far logged, KILLED."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    old = signal.getsignal(signal.SIGTERM)

    def handler(signum, frame):
        if getattr(old, "ndf2hf_chain", False):
            old(signum, frame)  # the parallel launcher's, which notes it (and raises as we do)
        raise KeyboardInterrupt("SIGTERM")

    return signal.signal(signal.SIGTERM, handler)


def _restore_sigterm(old) -> None:
    import signal
    import threading

    if old is not None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, old)


# --- the Hydra shell ------------------------------------------------------------------------------
def context_from_hydra() -> JobContext:
    """The :class:`JobContext` of the running Hydra job."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    from . import figure_drawer, tracking

    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    out_dir = Path(hc.runtime.output_dir)
    sweep = tracking.read_sweep_info(Path(str(hc.sweep.dir)).resolve()) if multirun else None
    choices = {str(k): str(v) for k, v in hc.runtime.choices.items() if not str(k).startswith("hydra/")}
    preset = choices.get("experiment")
    return JobContext(
        out_dir=out_dir,
        overrides=tuple(str(o) for o in hc.overrides.task),
        num=hc.job.get("num") if multirun else None,
        sweep=sweep,
        preset=None if preset in (None, "None", "null") else preset,
        hydra_dir=out_dir / hc.output_subdir if hc.output_subdir else None,
        multirun=multirun,
        figures_aside=bool((sweep or {}).get("figures_aside")) if multirun else figure_drawer.started(),
    )


@hydra.main(config_path=str(_config.CONF_DIR), config_name="config", version_base="1.3")
def task(cfg: DictConfig) -> float:
    """The Hydra task: the typed config and the job's context, then :func:`run_job`."""
    from .cli import release_gc

    release_gc()  # started up: Hydra, MLflow and the pipeline are in (pipelines.cli.hold_gc)
    ctx = context_from_hydra()
    try:
        return run_job(load_config(cfg), ctx)
    except ConfigError as e:
        if ctx.multirun:
            raise  # Hydra reports the failed job (compactly) at the end of the sweep
        sys.stderr.write(f"{PROG}: error: {e}\n")
        sys.stderr.flush()
        sys.exit(EXIT_CONFIG)


def check_job(cfg: DictConfig) -> None:
    """One composed job config, checked as the job will check it (raises ConfigError)."""
    prepare(load_config(cfg))


def check_stores(cfgs) -> None:
    """Every (store, experiment) the jobs log to can be recorded to (raises ValueError)."""
    from omegaconf import OmegaConf

    from . import tracking

    seen = set()
    for cfg in cfgs:
        key = (tracking.resolve_tracking_uri(OmegaConf.select(cfg, "mlflow.tracking_uri")),
               OmegaConf.select(cfg, "mlflow.experiment"))
        if key not in seen:
            seen.add(key)
            tracking.check_store(*key)


def main() -> None:
    """Console script ``ndf2hf-synthesize``: the command line checked (one line, exit 2), then Hydra."""
    from . import figure_drawer, warm_workers
    from .cli import guard

    try:
        warm_workers.start(sys.argv[1:])  # a parallel sweep's workers start importing now
        slots = warm_workers.forked_sweep_slots(sys.argv[1:])
    except ValueError as e:  # the parallel launcher's n_jobs out of range
        sys.stderr.write(f"{PROG}: error: {e}\n")
        sys.exit(EXIT_CONFIG)
    figure_drawer.start_early(sys.argv[1:], forked_slots=slots)  # the figure drawer, on the second core
    try:
        guard("config", PROG, check=check_job, store=check_stores)
    except SystemExit:
        warm_workers.cancel()
        raise
    task()


if __name__ == "__main__":
    # Run through the package module, so that the task function pickles by reference (joblib).
    from pipelines.cli import run_and_exit
    from pipelines.synthesize import main as _main

    run_and_exit(_main)
