"""A synthetic MLflow store for the report's tests and benchmark: runs made cheaply through
``MlflowClient`` (one ``log_batch`` per run, a tiny ``heightfield.npy`` and NDF tables), with the
params, tags and metrics the recorder logs after its redesign (only the options a strategy uses).

The mix: two targets (beckmann, ggx) x two resolutions (8, 16), strategies basic (two step sizes),
phi and projection (two projection_iters), several seeds; plus one old-style projection run that
still logged every option (its annealing options must come out blank).
"""

from __future__ import annotations

import itertools
import json
import tempfile
import zlib
from pathlib import Path

import numpy as np

EXPERIMENT = "ndf2hf"
ENV = json.dumps({"python": "3.11.2", "numpy": "2.x", "cpu": "test cpu", "isa": "avx2"})


def _common(target: str, resolution: int, seed: int) -> dict[str, str]:
    return {"resolution": str(resolution), "seed": str(seed), "boundary": "periodic", "dx": "1.0",
            "tolerance": "0.0", "ndf.theta_bins": "9", "ndf.phi_bins": "1", "target.name": target,
            "target.alpha": "0.3"}


def _anneal(strategy: str, step: float) -> dict[str, str]:
    return {"strategy.name": strategy, "iterations": "400", "step_size": str(step), "schedule.name": "geometric",
            "schedule.t0": "0.1", "schedule.gamma": "0.99", "strategy.chains": "1"}


def _projection(iters: int) -> dict[str, str]:
    return {"strategy.name": "projection", "strategy.projection_iters": str(iters), "strategy.rtol": "0.001"}


def designs(seeds: int = 3):
    """``(strategy, params)`` of every run of the mixed store."""
    out = []
    for target, res, seed in itertools.product(("beckmann", "ggx"), (8, 16), range(seeds)):
        c = _common(target, res, seed)
        for step in (0.1, 0.2):
            out.append(("basic", {**c, **_anneal("basic", step)}))
        out.append(("phi", {**c, **_anneal("phi", 0.1), "strategy.phi_sectors": "4"}))
        for iters in (20, 50):
            out.append(("projection", {**c, **_projection(iters)}))
    return out


def old_style_projection() -> tuple[str, dict[str, str]]:
    """A projection run from before the redesign: it logged the annealing options too."""
    c = _common("beckmann", 8, 99)
    return "projection", {**c, **_projection(20), "iterations": "1000", "step_size": "0.5",
                          "schedule.name": "geometric", "schedule.t0": "1000.0", "schedule.gamma": "0.99",
                          "strategy.chains": "1", "mlflow.experiment": EXPERIMENT, "progress": "False"}


def _fake_metrics(strategy: str, params: dict[str, str]) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
    rng = np.random.default_rng(zlib.crc32(json.dumps(params, sort_keys=True).encode()))
    initial = 1000.0 + 100 * rng.random()
    best = float(np.exp(rng.normal(0.0 if strategy != "projection" else -1.0, 1.0)))
    n = int(params.get("strategy.projection_iters", params.get("iterations", "100")))
    steps = np.unique(np.linspace(0, n, 40).astype(int))
    curve = initial * np.exp(-np.linspace(0, 1, steps.size) * np.log(initial / best)) * (1 + 0.05 * rng.random(steps.size))
    curve[-1] = best
    m = {"best_mse": best, "initial_mse": initial, "heldout_rel_error": float(0.1 + 0.3 * rng.random()),
         "heldout_mse": float(best * (1 + rng.random())), "wall_time_s": float(0.01 + rng.random()),
         "iterations_done": float(n), "iterations_per_s": float(n / 0.5)}
    return m, steps, curve


def make_store(root: Path, runs=None, *, seeds: int = 3, artifacts: bool = True, extra_tags=None) -> str:
    """Create ``root/store.db`` with the runs of :func:`designs` (or ``runs``); return its URI.

    Made as the pipeline makes its stores (:func:`pipelines.tracking.ensure_store`: a new file in
    write-ahead mode) and writes its runs (:func:`pipelines.tracking.log_items`: curves in one bulk
    insert): 300 runs took 11.6-13.5 s here against 15.7-17.9 s with a ``log_batch`` each on a
    rollback journal."""
    from mlflow.entities import Metric, Param

    import ndf2hf
    from pipelines import tracking

    root.mkdir(parents=True, exist_ok=True)
    uri = f"sqlite:///{root / 'store.db'}"
    exp_id = tracking.ensure_store(uri, EXPERIMENT)
    c = tracking.client(uri)
    runs = designs(seeds) + [old_style_projection()] if runs is None else runs
    ndf_cache: dict[tuple, tuple] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for i, (strategy, params) in enumerate(runs):
            metrics, steps, curve = _fake_metrics(strategy, params)
            overrides = " ".join(f"{k}={v}" for k, v in params.items() if not k.startswith(("mlflow.", "progress")))
            tags = {"strategy": strategy, "target": params["target.name"], "ndf2hf.kind": "synthesize",
                    "command": f"python -m pipelines.synthesize {overrides}", "git_commit": "0" * 40,
                    "ndf2hf.env": ENV, "sweep_id": "fake", **(extra_tags or {})}
            run = c.create_run(exp_id, run_name=f"{strategy} {i}", tags=tags)
            rid = run.info.run_id
            ms = [Metric(k, v, 0, 0) for k, v in metrics.items()]
            ms += [Metric("mse", float(v), 0, int(s)) for s, v in zip(steps, curve)]
            tracking.log_items(c, rid, metrics=ms, params=[Param(k, v) for k, v in params.items()])
            if artifacts:
                res = int(params["resolution"])
                h = np.random.default_rng(i).normal(0, 0.3, (res, res))
                np.save(tmp / "heightfield.npy", h)
                key = (params["target.name"], res)
                if key not in ndf_cache:
                    t = ndf2hf.measure_ndf(np.random.default_rng(7).normal(0, 0.3, (res, res)), theta_bins=9)
                    ndf_cache[key] = (t, ndf2hf.measure_ndf(h, theta_bins=9))
                ndf_cache[key][0].to_csv(tmp / "target_ndf.csv")
                ndf_cache[key][1].to_csv(tmp / "measured_ndf.csv")
                for name in ("heightfield.npy", "target_ndf.csv", "measured_ndf.csv"):
                    c.log_artifact(rid, str(tmp / name))
            c.set_terminated(rid, "FINISHED")
    return uri


def many(n: int, seeds_per_config: int = 10):
    """``n`` runs for the scale test: the designs' configurations with more seeds, cut at ``n``."""
    base = designs(1)
    out = []
    seed = 0
    while len(out) < n:
        for strategy, params in base:
            out.append((strategy, {**params, "seed": str(seed)}))
            if len(out) == n:
                break
        seed += 1
    return out
