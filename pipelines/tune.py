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


def study(cfg: DictConfig) -> dict:
    """Run the study; returns ``{"best_value", "best_overrides", "parent_run_id", "n_trials"}``."""
    import optuna

    import ndf2hf

    from . import tracking

    conf = load_config(cfg)
    opts = conf.tune
    base = [str(o) for o in HydraConfig.get().overrides.task if not str(o).startswith(("tune.", "hydra."))]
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
    exp_id = tracking.ensure_store(uri, conf.mlflow.experiment)
    client = tracking.client(uri)
    tune_id = time.strftime("%Y%m%d-%H%M%S")
    parent = tracking.start_run(
        client, exp_id, run_name=f"tune {tune_id}", source="pipelines.tune",
        tags={tracking.KIND_TAG: "tune", "tune_id": tune_id,
              "command": tracking.command_line("pipelines.tune", [str(o) for o in HydraConfig.get().overrides.task])},
        params={**{f"base.{k}": v for k, v in tracking.flatten(OmegaConf.to_container(cfg, resolve=True)).items()
                   if not k.startswith("tune.")},
                **{f"tune.{k}": str(v) for k, v in vars(opts).items()}},
    )
    logger.info("tune %s: parent run %s, %d trials over %s", tune_id, parent, opts.n_trials, schedules)

    def objective(trial):
        ov = _trial_overrides(trial, opts)
        tcfg, job = _job(base, ov)
        values, walls = [], []
        for seed in opts.seeds:
            r = ndf2hf.synthesize(job.target, rng=seed, **job.synthesize_kwargs())
            values.append(float(r.loss))
            walls.append(r.wall_time_s)
        value = float(sum(values) / len(values))
        run_id = tracking.start_run(
            client, exp_id, run_name=f"tune {tune_id} trial {trial.number}", source="pipelines.tune",
            tags={tracking.KIND_TAG: "tune_trial", "mlflow.parentRunId": parent, "tune_id": tune_id,
                  "trial": trial.number, "strategy": job.strategy,
                  "command": tracking.command_line("pipelines.synthesize", [*base, *ov])},
            params=tracking.flatten(OmegaConf.to_container(tcfg, resolve=True)),
        )
        metrics = {"best_mse": value, "wall_time_s": sum(walls)}
        metrics.update({f"best_mse_seed{s}": v for s, v in zip(opts.seeds, values)})
        tracking.log_metrics(client, run_id, metrics)
        tracking.end_run(client, run_id, "FINISHED")
        return value

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    st = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=opts.sampler_seed))
    try:
        st.optimize(objective, n_trials=opts.n_trials)
    except BaseException:
        tracking.end_run(client, parent, "KILLED" if len(st.trials) else "FAILED")
        raise
    best = st.best_trial
    best_ov = _trial_overrides(optuna.trial.FixedTrial(best.params), opts)
    best_cmd = tracking.command_line("pipelines.synthesize", [*base, *best_ov])
    tracking.log_metrics(client, parent, {"best_mse": best.value, "n_trials": len(st.trials)})
    from mlflow.entities import Param

    client.log_batch(parent, params=[Param(f"best.{k}", str(v)) for k, v in best.params.items()])
    tracking.set_tags(client, parent, {"best_command": best_cmd, "best_trial": best.number})
    with tempfile.TemporaryDirectory() as d:
        p1 = Path(d) / "best_overrides.yaml"
        p1.write_text(OmegaConf.to_yaml({"overrides": [*base, *best_ov], "best_mse": best.value,
                                         "command": best_cmd}), encoding="utf-8")
        p2 = Path(d) / "trials.csv"
        st.trials_dataframe().to_csv(p2, index=False)
        tracking.log_artifacts(client, parent, [p1, p2])
    tracking.end_run(client, parent, "FINISHED")
    return {"best_value": best.value, "best_overrides": [*base, *best_ov], "parent_run_id": parent,
            "n_trials": len(st.trials), "best_command": best_cmd}


@hydra.main(config_path=str(_config.CONF_DIR), config_name="tune", version_base="1.3")
def task(cfg: DictConfig) -> float:
    try:
        out = study(cfg)
    except ConfigError as e:
        sys.stderr.write(f"{PROG}: error: {e}\n")
        sys.exit(2)
    sys.stdout.write(
        f"best mean best_mse {out['best_value']:.6g} after {out['n_trials']} trials "
        f"(MLflow run {out['parent_run_id']}):\n  {out['best_command']}\n")
    sys.stdout.flush()
    return out["best_value"] if math.isfinite(out["best_value"]) else math.nan


def main() -> None:
    """Console script ``ndf2hf-tune``."""
    task()


if __name__ == "__main__":
    from pipelines.tune import main as _main

    _main()
