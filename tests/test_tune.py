"""The Optuna driver: trials are MLflow child runs and the best trial is reported and logged."""

import math

import pytest

from pipeline_support import Store


@pytest.fixture
def store(tmp_path):
    return Store(tmp_path)


def test_tune_study_logs_trials_and_the_best_config(store):
    p = store.run("pipelines.tune", "iterations=2000", "tune.n_trials=4", "tune.seeds=[0,1]",
                  "tune.schedules=[geometric,logarithmic]", *store.cli_args(), "progress=false")
    assert p.returncode == 0, p.stderr
    runs = store.runs()
    parent = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "tune"]
    trials = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "tune_trial"]
    assert len(parent) == 1 and len(trials) == 4
    par = parent[0]
    assert all(t.data.tags["mlflow.parentRunId"] == par.info.run_id for t in trials)
    values = [t.data.metrics["mean_best_mse"] for t in trials]
    for t in trials:
        assert math.isclose(t.data.metrics["mean_best_mse"],
                            (t.data.metrics["best_mse_seed0"] + t.data.metrics["best_mse_seed1"]) / 2)
    assert par.data.metrics["tune_best_mse"] == min(values)
    best = trials[values.index(min(values))]
    assert par.data.tags["best_command"] == best.data.tags["command"]
    assert par.data.tags["best_command"] in p.stdout
    assert par.data.params["best.schedule"] == best.data.params["schedule.name"]
    arts = {f.path for f in store.client().list_artifacts(par.info.run_id)}
    assert {"best_overrides.yaml", "trials.csv"} <= arts


def test_tune_rejects_bad_ranges(store):
    p = store.run("pipelines.tune", "tune.gamma=[0.5,1.5]", *store.cli_args())
    assert p.returncode != 0 and "tune.gamma" in p.stderr and "Traceback" not in p.stderr
