"""Launcher presets (conf/hydra/launcher/) and concurrent writers on one MLflow store.

- `parallel` (2 jobs at once: the parent and one loky worker) and `slurm` (submitit) compose;
  `ray_local` composes when the optional `ray` extra is installed.
- A 4-job `hydra/launcher=parallel` sweep on a fresh sqlite store runs 2 jobs at once, in the
  parent and in a worker, and leaves 4 complete runs under one parent.
- A 2-job `hydra/launcher=submitit_local` sweep (the Slurm launcher's code path, without Slurm).
- 8 processes writing to one sqlite store at the same instant lose no run and no metric point.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from hydra import compose, initialize_config_dir

from pipeline_support import Store
from pipelines import config as C
from pipelines import tracking
from pipelines.synthesize import ARTIFACTS

LAUNCHERS = C.CONF_DIR / "hydra" / "launcher"


def compose_hydra(*overrides: str):
    with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides), return_hydra_config=True)


@pytest.fixture
def store(tmp_path) -> Store:
    return Store(tmp_path)


def _split(runs):
    parents = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "sweep"]
    children = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "synthesize"]
    return parents, children


def _check_complete_sweep(store: Store, n: int, launcher: str, iterations: int | None = 300):
    """One FINISHED parent with ``n`` FINISHED children, each with every contract artifact and
    ``iterations`` moves (None: a time budget's, at least one)."""
    parents, children = _split(store.runs())
    assert len(parents) == 1 and len(children) == n
    parent = parents[0]
    assert parent.info.status == "FINISHED"
    assert parent.data.tags["launcher"] == launcher
    assert parent.data.metrics["sweep_n_jobs"] == n and parent.data.metrics["sweep_n_failed"] == 0
    c = store.client()
    for r in children:
        assert r.info.status == "FINISHED"
        assert r.info.end_time <= parent.info.end_time  # the parent ends after its jobs (figures drawn aside too)
        assert r.data.tags["mlflow.parentRunId"] == parent.info.run_id
        assert r.data.tags["sweep_id"] == parent.data.tags["sweep_id"]
        done = int(r.data.metrics["iterations_done"])
        assert done == iterations if iterations is not None else done >= 1
        names = {Path(a.path).name for a in c.list_artifacts(r.info.run_id)}
        assert set(ARTIFACTS) <= names, set(ARTIFACTS) - names
        assert {"config.yaml", "hydra.yaml", "overrides.yaml"} <= {
            Path(a.path).name for a in c.list_artifacts(r.info.run_id, "hydra")}
        # the UI's curve is thinned (first and last kept); the full record is history.csv
        curve = c.get_metric_history(r.info.run_id, "mse")
        assert len(curve) <= tracking.MAX_CURVE_POINTS and {m.step for m in curve} >= {0, done}
        hist = np.loadtxt(c.download_artifacts(r.info.run_id, "history.csv", str(store.tmp / "h" / r.info.run_id)),
                          delimiter=",", skiprows=1)
        assert hist[-1, 0] == done and (iterations is None or hist.shape[0] == iterations + 1)
    assert sorted(r.data.params["seed"] for r in children) == [str(k) for k in range(n)]
    h = np.load(c.download_artifacts(children[0].info.run_id, "heightfield.npy", str(store.tmp / "dl")))
    assert h.dtype == np.float64 and h.shape == (8, 8)
    assert store.stray_files() == []
    return parent, children


# --- the presets compose ------------------------------------------------------------------------
def test_parallel_preset_runs_two_jobs_at_once_and_checks_its_options():
    launcher = compose_hydra("hydra/launcher=parallel").hydra.launcher
    assert launcher._target_ == "hydra_plugins.ndf2hf_launcher.parallel_launcher.ParallelLauncher"
    assert launcher.n_jobs == 2 and launcher.verbose == 0
    assert compose_hydra("hydra/launcher=parallel", "hydra.launcher.n_jobs=-1").hydra.launcher.n_jobs == -1
    with pytest.raises(Exception, match="n_jobs"):  # typed by the schema
        compose_hydra("hydra/launcher=parallel", "hydra.launcher.n_jobs=two")
    with pytest.raises(Exception, match="pre_dispatch"):  # joblib's options are hydra/launcher=joblib's
        compose_hydra("hydra/launcher=parallel", "hydra.launcher.pre_dispatch=4")
    from hydra_plugins.ndf2hf_launcher.parallel_launcher import resolve_n_jobs

    assert resolve_n_jobs(3) == 3 and resolve_n_jobs(-1) == (__import__("os").cpu_count() or 1)
    for bad in (0, -2):
        with pytest.raises(ValueError, match="n_jobs"):
            resolve_n_jobs(bad)


def test_slurm_preset_composes(tmp_path):
    cfg = compose_hydra("hydra/launcher=slurm", f"hydra.sweep.dir={tmp_path}",
                        "hydra.launcher.partition=cpu")
    launcher = cfg.hydra.launcher
    assert launcher._target_ == "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    assert launcher.partition == "cpu"
    assert launcher.timeout_min > 0 and launcher.cpus_per_task >= 1 and launcher.mem_gb > 0
    assert launcher.array_parallelism >= 1 and launcher.max_num_timeout == 0
    assert launcher.submitit_folder == f"{tmp_path}/.submitit/%j"  # resolves under the sweep dir
    assert launcher.signal_delay_s > 0  # a key only the plugin's config has


def test_ray_preset_extends_the_plugin_config():
    spec = yaml.safe_load((LAUNCHERS / "ray_local.yaml").read_text())
    assert spec["defaults"] == ["ray", "_self_"]
    assert spec["ray"]["init"]["num_cpus"] == 2


def test_ray_preset_composes_when_the_extra_is_installed():
    pytest.importorskip("hydra_plugins.hydra_ray_launcher", reason="the optional .[ray] extra is not installed")
    launcher = compose_hydra("hydra/launcher=ray_local").hydra.launcher
    assert launcher._target_ == "hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher"
    assert launcher.ray.init.num_cpus == 2 and launcher.ray.init.address is None
    assert launcher.ray.remote.num_cpus == 1


# --- real sweeps on a fresh store ---------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_parallel_sweep_on_fresh_store(store, start):
    p = store.synthesize("hydra/launcher=parallel", "hydra.launcher.verbose=1", f"hydra.launcher.start={start}", "hydra.launcher.join=start",
                         "seed=0,1,2,3", "iterations=300", multirun=True)
    assert p.returncode == 0, p.stderr
    log = p.stderr + p.stdout
    assert "Parallel launcher (n_jobs=2) is launching 4 jobs: this process and 1 worker" in log
    assert "job #0 done in this process" in log and "job #1 done in a worker" in log  # both slots ran jobs
    _, children = _check_complete_sweep(store, 4, "ParallelLauncher")
    # two jobs at once: at some instant two runs were open at once (a run whose figures the drawer
    # draws stays open until they are recorded, as in a sequential sweep, so more may be open then)
    events = sorted([(r.info.start_time, 1) for r in children] + [(r.info.end_time, -1) for r in children],
                    key=lambda e: (e[0], e[1]))
    open_runs = np.cumsum([d for _, d in events])
    assert open_runs.max() >= 2, [(r.info.start_time, r.info.end_time) for r in children]
    assert sum(" done in " in line for line in log.splitlines()) == 4, log


@pytest.mark.slow
@pytest.mark.parametrize("budget", [None, 0.5])
def test_parallel_sweeps_workers_join_when_it_pays_and_the_sweep_says_who_ran_what(store, budget):
    """join=idle, the default. Time-budgeted jobs of 0.5 s leave a core free that long, so the
    worker takes jobs at once, and both slots run some. Short jobs let it in only if the machine
    has a core to spare, which depends on the load of the machine running the tests. Either way
    every job runs once and is recorded in full, and the sweep's last line says who ran how many."""
    import re

    work = ["iterations=1000000000", f"time_budget_s={budget}"] if budget else ["iterations=300"]
    p = store.synthesize("hydra/launcher=parallel", "hydra.launcher.verbose=1", "seed=0,1,2,3", *work, multirun=True)
    assert p.returncode == 0, p.stderr
    log = p.stderr + p.stdout
    (said,) = re.findall(r"Parallel launcher: (\d+) jobs? in this process, (\d+) in 1 worker(.*)", log)
    in_parent, in_worker = int(said[0]), int(said[1])
    assert in_parent + in_worker == 4 and in_parent >= 1, said
    assert sum(" done in a worker" in line for line in log.splitlines()) == in_worker, log
    if budget:
        assert in_worker >= 1 and said[2] == "", said  # no gate: the worker took its first job at once
    elif in_worker == 0:
        assert "no worker joined" in said[2], said
    else:
        assert re.match(r"; joined \d+\.\d s in \((\d\.\d\d cores idle|beside a long job)\)", said[2]), said
    _check_complete_sweep(store, 4, "ParallelLauncher", iterations=None if budget else 300)


@pytest.mark.slow
def test_submitit_local_sweep_on_fresh_store(store):
    p = store.synthesize("hydra/launcher=submitit_local", "hydra.launcher.timeout_min=5", "seed=0,1",
                         "iterations=300", multirun=True)
    assert p.returncode == 0, p.stderr
    _check_complete_sweep(store, 2, "LocalLauncher")
    logs = list((store.tmp / "multi" / ".submitit").glob("*/*_log.out"))
    assert len(logs) == 2  # one submitit job per Hydra job, in the sweep folder


# --- concurrent writers ---------------------------------------------------------------------------
N_WRITERS = 8
N_POINTS = 200

#: 8 writer processes forked after ``import mlflow`` (paid once, not 8 times on 2 cores), each with
#: its own client and sqlite connections; a barrier releases them at the same instant. Each logs
#: a run with N_POINTS steps of two metrics, one transaction per step, through pipelines.tracking.
WRITERS = """
import json, multiprocessing as mp, sys
from pipelines import tracking

tracking._mlflow()  # imported before the fork; no client or engine exists yet

def writer(uri, k, points, barrier, results):
    c = tracking.client(uri)
    exp_id = tracking.experiment_id(uri, "ndf2hf")
    barrier.wait(timeout=120)
    run_id = tracking.start_run(c, exp_id, run_name=f"writer {k}",
                                tags={tracking.KIND_TAG: "synthesize", "writer": k},
                                params={"writer": str(k), "points": str(points)})
    for i in range(points):
        tracking.log_metrics(c, run_id, {"mse": k * 1000 + i, "aux": -i}, step=i)
    tracking.set_tags(c, run_id, {"done": "yes"})
    tracking.end_run(c, run_id, "FINISHED")
    results.put((k, run_id))

uri, n, points = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
ctx = mp.get_context("fork")
barrier, results = ctx.Barrier(n + 1), ctx.Queue()
procs = [ctx.Process(target=writer, args=(uri, k, points, barrier, results)) for k in range(n)]
for p in procs:
    p.start()
barrier.wait(timeout=120)
done = [results.get(timeout=120) for _ in procs]
for p in procs:
    p.join(timeout=60)
print(json.dumps({"exitcodes": [p.exitcode for p in procs], "runs": dict(done)}))
"""


@pytest.mark.slow
def test_concurrent_writers_lose_nothing(store):
    import json

    from pipelines import tracking

    tracking.ensure_store(store.uri, "ndf2hf")  # the store exists before the writers start
    p = store.run_code(WRITERS, store.uri, str(N_WRITERS), str(N_POINTS), timeout=240)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["exitcodes"] == [0] * N_WRITERS, p.stderr
    assert len(out["runs"]) == N_WRITERS
    runs = store.runs()
    assert len(runs) == N_WRITERS and {r.info.run_id for r in runs} == set(out["runs"].values())
    c = store.client()
    for r in runs:
        k = int(r.data.params["writer"])
        assert out["runs"][str(k)] == r.info.run_id
        assert r.info.status == "FINISHED" and r.data.tags["done"] == "yes"
        mse = sorted((m.step, m.value) for m in c.get_metric_history(r.info.run_id, "mse"))
        aux = sorted((m.step, m.value) for m in c.get_metric_history(r.info.run_id, "aux"))
        assert mse == [(i, float(k * 1000 + i)) for i in range(N_POINTS)]
        assert aux == [(i, float(-i)) for i in range(N_POINTS)]
        assert r.data.metrics["mse"] == k * 1000 + N_POINTS - 1  # latest value = last step


@pytest.mark.parametrize("overrides", [["hydra/launcher=joblib"], ["hydra/launcher=joblib", "hydra.launcher.n_jobs=3"],
                                       ["hydra/launcher=joblib", "hydra.launcher.verbose=2", "seed=1,2"]])
def test_warm_up_asks_joblib_for_the_launchers_own_workers(overrides):
    """The warm-up's Parallel arguments are those Hydra's joblib launcher passes for the same
    command line, so joblib reuses the warm workers."""
    from hydra import compose, initialize_config_dir
    from hydra_plugins.hydra_joblib_launcher._core import process_joblib_cfg
    from omegaconf import OmegaConf

    from pipelines import config as C
    from pipelines.warm_workers import joblib_arguments, parallel_workers

    plain = [o for o in overrides if "," not in o]
    with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=plain, return_hydra_config=True)
    want = OmegaConf.to_container(cfg.hydra.launcher)
    want.pop("_target_")
    want["backend"] = "loky"
    process_joblib_cfg(want)
    assert joblib_arguments(overrides) == want
    assert joblib_arguments(["seed=1,2"]) is None  # the basic launcher: nothing to warm
    assert parallel_workers(overrides) is None


SPAWN = "hydra.launcher.start=spawn"


@pytest.mark.parametrize("overrides,n_workers", [(["hydra/launcher=parallel", SPAWN], 1),
                                                 (["hydra/launcher=parallel", SPAWN, "hydra.launcher.n_jobs=3"], 2),
                                                 (["hydra/launcher=parallel", SPAWN, "hydra.launcher.n_jobs=1"], 0),
                                                 (["hydra/launcher=parallel", "hydra.launcher.n_jobs=2,3"], None),
                                                 (["hydra/launcher=parallel"], 0),
                                                 (["hydra/launcher=parallel", "hydra.launcher.n_jobs=3"], 0),
                                                 (["seed=1,2"], None)])
def test_warm_up_starts_the_parallel_launchers_workers(overrides, n_workers):
    """With start=spawn the parallel launcher runs n_jobs - 1 fresh workers beside the parent: the
    warm-up starts as many (none when the command line sweeps the launcher's own options); with
    start=fork (the default) its workers are forked warm from the parent: nothing to warm up."""
    from pipelines.warm_workers import joblib_arguments, parallel_workers

    assert parallel_workers(overrides) == n_workers
    assert joblib_arguments(overrides) is None


@pytest.mark.parametrize("argv,slots", [(["-m", "hydra/launcher=parallel"], 2),
                                        (["-m", "hydra/launcher=parallel", "hydra.launcher.n_jobs=3"], 3),
                                        (["-m", "hydra/launcher=parallel", "hydra.launcher.n_jobs=1"], 1),  # the parent alone
                                        (["-m", "hydra/launcher=parallel", "hydra.launcher.n_jobs=1", SPAWN], 1),
                                        (["-m", "hydra/launcher=parallel", SPAWN], 0),
                                        (["-m", "hydra/launcher=parallel", "hydra.launcher.n_jobs=2,3"], 0),
                                        (["hydra/launcher=parallel"], 0),  # not a sweep
                                        (["-m", "seed=1,2"], 0)])
def test_the_figure_drawer_gets_a_copy_per_forked_worker(argv, slots):
    """A -m sweep on the parallel launcher with forked workers (start=fork, the default, n_jobs > 1)
    has n_jobs slots, each with its own figure drawer (pipelines.figure_drawer.start_early)."""
    from pipelines.warm_workers import forked_sweep_slots

    assert forked_sweep_slots(argv) == slots


@pytest.mark.parametrize("option,says", [("n_jobs=0", "n_jobs must be a positive number of jobs or -1"),
                                         ("n_jobs=two", "hydra.launcher.n_jobs"),
                                         ("start=thread", "hydra.launcher.start must be one of ['fork', 'spawn']"),
                                         ("join=later", "hydra.launcher.join must be one of ['idle', 'start']")])
def test_parallel_n_jobs_out_of_range_is_refused_before_work_starts(store, option, says):
    p = store.synthesize("hydra/launcher=parallel", f"hydra.launcher.{option}", "seed=0,1", multirun=True)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and says in lines[0], p.stderr
    assert not store.db.exists()  # nothing was started


def test_warm_workers_open_only_a_store_that_exists_already(tmp_path):
    """The warm workers open the command line's store while the parent starts up only when it is a
    sqlite file whose tables exist: never one the parent may be creating (a new or empty file),
    nor a server's, nor a sweep over stores."""
    import sqlite3

    from pipelines import tracking
    from pipelines.warm_workers import existing_store

    uri = f"sqlite:///{tmp_path / 'store.db'}"
    assert existing_store([f"mlflow.tracking_uri={uri}"]) is None  # not there yet
    sqlite3.connect(tmp_path / "empty.db").close()
    assert existing_store([f"mlflow.tracking_uri=sqlite:///{tmp_path / 'empty.db'}"]) is None
    tracking.ensure_store(uri, "ndf2hf")
    assert existing_store(["seed=0,1", f"mlflow.tracking_uri={uri}"]) == uri
    assert existing_store([f"mlflow.tracking_uri={tmp_path / 'store.db'}"]) == uri  # a bare path
    assert existing_store([f"mlflow.tracking_uri={uri},{uri}"]) is None
    assert existing_store(["mlflow.tracking_uri=http://127.0.0.1:5000"]) is None
