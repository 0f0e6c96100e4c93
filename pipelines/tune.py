"""``python -m pipelines.tune [overrides]``: an Optuna study of the annealing settings.

Our own small driver rather than ``hydra-optuna-sweeper``: that plugin pins ``optuna<3`` and its
sqlite storage breaks with SQLAlchemy 2. The study (in memory, TPE sampler seeded by
``tune.sampler_seed``) minimises the mean ``best_mse`` over ``tune.seeds`` of the synthesis config
given on the command line, with each trial's ``schedule`` (a choice of ``tune.schedules``),
``schedule.t0`` (log-uniform in ``tune.t0``), ``schedule.gamma`` (geometric only, in
``tune.gamma``) and ``step_size`` (log-uniform in ``tune.step_size``).

MLflow: a parent run ``tune <id>`` (tag ``ndf2hf.kind=tune``) with one child run per trial (params,
``best_mse`` and per-seed values, the reproduce command). At the end the parent holds the best
trial's overrides (params ``best.*``, tag ``best_command``, ``best_overrides.yaml``) and every
trial (``trials.csv``); the best config is also printed.
"""

from __future__ import annotations

import logging
import math
import sys
import tempfile
import time
from pathlib import Path

import hydra
from hydra import compose
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from . import config as _config  # noqa: F401 - registers the schemas
from .config import TuneConfig
from .jobs import ConfigError, describe_error, load_config, prepare

logger = logging.getLogger(__name__)
PROG = "ndf2hf-tune"


def _trial_overrides(trial, opts) -> list[str]:
    sched = trial.suggest_categorical("schedule", list(opts.schedules))
    ov = [f"schedule={sched}", f"schedule.t0={trial.suggest_float('t0', *opts.t0, log=True)!r}",
          f"step_size={trial.suggest_float('step_size', *opts.step_size, log=True)!r}"]
    if sched == "geometric":
        ov.append(f"schedule.gamma={trial.suggest_float('gamma', *opts.gamma)!r}")
    return ov


def _job(base: list[str], extra: list[str]):
    cfg = compose(config_name="config", overrides=[*base, *extra])
    return cfg, prepare(load_config(cfg))


def study(conf, base: list[str], *, command_overrides: list[str] | None = None) -> dict:
    """Run the study for the typed :class:`~pipelines.config.TuneConfig` ``conf`` whose synthesis
    part is given by the overrides ``base`` (Hydra's compose API must be initialised: the
    ``@hydra.main`` shell is, and tests use ``hydra.initialize_config_dir``).

    Returns ``{"best_value", "best_overrides", "parent_run_id", "n_trials", "best_command"}``.
    """
    import optuna

    import ndf2hf

    from . import tracking
    from .jobs import run_params
    from .recorder import RunRecorder

    opts = conf.tune
    schedules = []
    for s in opts.schedules:  # a preset may pin keys another schedule does not have
        try:
            _job(base, [f"schedule={s}"])
            schedules.append(s)
        except ConfigError as e:
            logger.warning("tune: dropping schedule %s: %s", s, e)
        except Exception as e:  # noqa: BLE001 - Hydra/OmegaConf composition errors
            logger.warning("tune: dropping schedule %s: %s", s, describe_error(e))
    if not schedules:
        raise ConfigError(f"tune.schedules: none of {list(opts.schedules)} composes with {base}")
    opts.schedules = schedules

    uri = tracking.resolve_tracking_uri(conf.mlflow.tracking_uri)
    try:
        exp_id = tracking.check_store(uri, conf.mlflow.experiment)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    client = tracking.client(uri)
    tune_id = time.strftime("%Y%m%d-%H%M%S")
    scratch = Path(tempfile.mkdtemp(prefix="ndf2hf-tune-"))
    parent = RunRecorder.start(
        uri, exp_id, run_name=f"tune {tune_id}", source="pipelines.tune", client=client,
        local_dir=scratch / "parent",
        tags={tracking.KIND_TAG: "tune", "tune_id": tune_id,
              "command": tracking.command_line("pipelines.tune", command_overrides or base)},
        params={**{f"base.{k}": v for k, v in run_params(_job(base, [])[1].conf).items()},
                **{f"tune.{k}": str(v) for k, v in vars(opts).items()}},
    )
    logger.info("tune %s: parent run %s, %d trials over %s", tune_id, parent.run_id, opts.n_trials, schedules)

    def objective(trial):
        ov = _trial_overrides(trial, opts)
        tcfg, job = _job(base, ov)
        with RunRecorder.start(
            uri, exp_id, run_name=f"tune {tune_id} trial {trial.number}", source="pipelines.tune", client=client,
            local_dir=scratch / f"trial{trial.number}",
            tags={tracking.KIND_TAG: "tune_trial", "mlflow.parentRunId": parent.run_id, "tune_id": tune_id,
                  "trial": trial.number, "strategy": job.strategy,
                  "command": tracking.command_line("pipelines.synthesize", [*base, *ov])},
            params=run_params(job.conf),
        ) as rec:
            values, walls = [], []
            for seed in opts.seeds:
                r = ndf2hf.synthesize(job.target, rng=seed, **job.synthesize_kwargs())
                values.append(float(r.loss))
                walls.append(r.wall_time_s)
            value = float(sum(values) / len(values))
            metrics = {"mean_best_mse": value, "wall_time_s": sum(walls)}
            metrics.update({f"best_mse_seed{s}": v for s, v in zip(opts.seeds, values)})
            rec.log_metrics(metrics)
        return value

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    st = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=opts.sampler_seed))
    with parent:
        st.optimize(objective, n_trials=opts.n_trials)
        best = st.best_trial
        best_ov = _trial_overrides(optuna.trial.FixedTrial(best.params), opts)
        best_cmd = tracking.command_line("pipelines.synthesize", [*base, *best_ov])
        parent.log_metrics({"tune_best_mse": best.value, "tune_n_trials": len(st.trials)})
        parent.log_params({f"best.{k}": str(v) for k, v in best.params.items()})
        parent.set_tags({"best_command": best_cmd, "best_trial": best.number})
        parent.write_text("best_overrides.yaml", OmegaConf.to_yaml(
            {"overrides": [*base, *best_ov], "best_mse": best.value, "command": best_cmd}))
        st.trials_dataframe().to_csv(parent.path("trials.csv"), index=False)
        parent.log_files()
    return {"best_value": best.value, "best_overrides": [*base, *best_ov], "parent_run_id": parent.run_id,
            "n_trials": len(st.trials), "best_command": best_cmd}


@hydra.main(config_path=str(_config.CONF_DIR), config_name="tune", version_base="1.3")
def task(cfg: DictConfig) -> float:
    overrides = [str(o) for o in HydraConfig.get().overrides.task]
    base = [o for o in overrides if not o.startswith(("tune.", "hydra."))]
    try:
        out = study(load_config(cfg, TuneConfig), base, command_overrides=overrides)
    except ConfigError as e:
        sys.stderr.write(f"{PROG}: error: {e}\n")
        sys.exit(2)
    sys.stdout.write(
        f"best mean best_mse {out['best_value']:.6g} after {out['n_trials']} trials "
        f"(MLflow run {out['parent_run_id']}):\n  {out['best_command']}\n")
    sys.stdout.flush()
    return out["best_value"] if math.isfinite(out["best_value"]) else math.nan


def check(cfg: DictConfig) -> None:
    load_config(cfg, TuneConfig)


def main() -> None:
    """Console script ``ndf2hf-tune``: the command line checked (one line, exit 2), then Hydra."""
    from .cli import guard

    guard("tune", PROG, check=check)
    task()


if __name__ == "__main__":
    from pipelines.cli import run_and_exit
    from pipelines.tune import main as _main

    run_and_exit(_main)
