"""End to end: a single run and a sweep leave every contract item in MLflow; the report names them.

All CLIs run in subprocesses on one temporary sqlite store per module (a single run, then a
3-job sweep, then the report), so MLflow's import and store creation are paid a few times only.
"""

from __future__ import annotations

import html as html_lib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import ndf2hf
from pipeline_support import Store, ctrl_c_reaches_child, html_body_text
from pipelines.synthesize import ARTIFACTS

CONTRACT_METRICS = ("best_mse", "initial_mse", "iterations_done", "wall_time_s", "iterations_per_s")
EXTRA_METRICS = ("n_accepted", "best_over_initial", "heldout_mse", "heldout_rel_error",
                 "wasserstein_theta_deg", "rel_error", "autocorrelation_length", "height_rms")


@pytest.fixture
def store(tmp_path) -> Store:
    """A fresh temporary sqlite MLflow store."""
    return Store(tmp_path)


@pytest.fixture(scope="module")
def shared(tmp_path_factory) -> Store:
    return Store(tmp_path_factory.mktemp("pipeline"))


@pytest.fixture(scope="module")
def single(shared):
    p = shared.synthesize("iterations=300", "seed=3")
    assert p.returncode == 0, p.stderr
    runs = shared.runs()
    assert len(runs) == 1
    return runs[0]


@pytest.fixture(scope="module")
def sweep(shared, single):
    before = {r.info.run_id for r in shared.runs()}
    p = shared.synthesize("strategy=basic,theta,phi", "iterations=200", multirun=True)
    assert p.returncode == 0, p.stderr
    new = [r for r in shared.runs() if r.info.run_id not in before]
    return new


def _artifact_names(c, run_id, path=None):
    return {Path(a.path).name for a in c.list_artifacts(run_id, path)}


def test_single_run_params_tags_metrics(shared, single):
    r = single
    assert r.info.status == "FINISHED"
    p = r.data.params
    assert p["schedule.t0"] == "1000.0" and p["schedule.gamma"] == "0.99"
    assert p["strategy.name"] == "basic" and p["iterations"] == "300" and p["seed"] == "3"
    assert p["target.name"] == "heightfield" and p["target.path"] == "None"
    assert p["ndf.theta_bins"] == "9" and p["mlflow.experiment"] == "ndf2hf"
    t = r.data.tags
    assert t["strategy"] == "basic" and t["target"] == "heightfield" and t["ndf2hf.kind"] == "synthesize"
    assert t["command"].startswith("python -m pipelines.synthesize ") and "seed=3" in t["command"]
    assert "iterations=300" in t["command"]
    assert "mlflow.parentRunId" not in t and "sweep_id" not in t
    m = r.data.metrics
    for k in CONTRACT_METRICS + EXTRA_METRICS:
        assert k in m, k
    assert m["iterations_done"] == 300
    assert m["best_mse"] <= m["initial_mse"]
    assert m["best_over_initial"] == pytest.approx(m["best_mse"] / m["initial_mse"])
    hist = shared.client().get_metric_history(r.info.run_id, "mse")
    steps = sorted(h.step for h in hist)
    # the UI's curves are thinned (first and last kept), the full record is history.csv
    from pipelines.tracking import MAX_CURVE_POINTS

    assert steps[0] == 0 and steps[-1] == 300 and len(steps) == len(set(steps)) <= MAX_CURVE_POINTS
    first = min(hist, key=lambda h: h.step)
    assert first.value == pytest.approx(m["initial_mse"])
    for key in ("temperature", "acceptance_rate"):
        assert len(shared.client().get_metric_history(r.info.run_id, key)) == len(steps)
    full = np.loadtxt(shared.client().download_artifacts(r.info.run_id, "history.csv", str(shared.tmp / "hc")),
                      delimiter=",", skiprows=1)
    assert full.shape == (301, 5) and list(full[:, 0]) == list(range(301))
    on_ui = {h.step: h.value for h in hist}
    assert all(full[int(k), 1] == v for k, v in on_ui.items())  # the UI's points are the record's


def test_single_run_artifacts_reproduce_best_mse(shared, single, tmp_path):
    c = shared.client()
    rid = single.info.run_id
    names = _artifact_names(c, rid)
    for a in ARTIFACTS:
        assert a in names, a
    assert {"config.yaml", "hydra.yaml", "overrides.yaml"} <= _artifact_names(c, rid, "hydra")
    h = np.load(c.download_artifacts(rid, "heightfield.npy", str(tmp_path)), allow_pickle=False)
    assert h.dtype == np.float64 and h.shape == (8, 8)
    target = ndf2hf.NDF.from_csv(c.download_artifacts(rid, "target_ndf.csv", str(tmp_path)))
    measured = ndf2hf.measure_ndf(h, theta_bins=9, phi_bins=1, boundary="open", dx=1.0)
    assert ndf2hf.mse(measured, target) == pytest.approx(single.data.metrics["best_mse"], rel=1e-9, abs=1e-12)
    logged = ndf2hf.NDF.from_csv(c.download_artifacts(rid, "measured_ndf.csv", str(tmp_path)))
    np.testing.assert_allclose(logged.values, measured.values, rtol=1e-12, atol=1e-15)
    with open(c.download_artifacts(rid, "target_ndf.csv", str(tmp_path))) as f:
        assert f.readline().strip() == "theta_lo_deg,theta_hi_deg,phi_lo_deg,phi_hi_deg,value"


def test_sweep_groups_runs_under_one_parent(shared, sweep):
    parents = [r for r in sweep if r.data.tags.get("ndf2hf.kind") == "sweep"]
    children = [r for r in sweep if r.data.tags.get("ndf2hf.kind") == "synthesize"]
    assert len(parents) == 1 and len(children) == 3
    parent = parents[0]
    sid = parent.data.tags["sweep_id"]
    assert parent.info.status == "FINISHED"
    assert parent.data.metrics["sweep_n_jobs"] == 3 and parent.data.metrics["sweep_n_failed"] == 0
    assert parent.data.metrics["sweep_best_mse"] == min(r.data.metrics["best_mse"] for r in children)
    assert "best_mse" not in parent.data.metrics  # parents sort apart from their jobs
    assert sorted(r.data.tags["strategy"] for r in children) == ["basic", "phi", "theta"]
    for r in children:
        assert r.info.status == "FINISHED"
        assert r.info.end_time <= parent.info.end_time  # its figures (drawn aside) were in before the parent ended
        names = {a.path for a in shared.client().list_artifacts(r.info.run_id)}
        assert {"ndf.png", "heightfield_3d.png"} <= names
        assert r.data.tags["mlflow.parentRunId"] == parent.info.run_id
        assert r.data.tags["sweep_id"] == sid
        assert r.data.metrics["iterations_done"] == 200
        assert f"strategy={r.data.tags['strategy']}" in r.data.tags["command"]
    info = json.loads((shared.tmp / "multi" / "mlflow_sweep.json").read_text())
    assert info["parent_run_id"] == parent.info.run_id and info["sweep_id"] == sid
    from pipelines.figure_drawer import free_core

    assert info["figures_aside"] == free_core()  # so on two cores this sweep drew its figures aside


def test_report_names_every_run(shared, single, sweep):
    out = shared.tmp / "report"
    p = shared.run("pipelines.report", f"mlflow.tracking_uri={shared.uri}", "mlflow.experiment=ndf2hf",
                   f"report.out={out}")
    assert p.returncode == 0, p.stderr
    html = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    children = [r for r in sweep if r.data.tags.get("ndf2hf.kind") == "synthesize"] + [single]
    for r in children:
        for doc in (html, md):
            assert r.info.run_id in doc
            assert r.data.tags["command"] in html_lib.unescape(doc)
    parent = next(r for r in sweep if r.data.tags.get("ndf2hf.kind") == "sweep")
    assert parent.info.run_id not in md
    assert "data:image/png;base64," in html and "<script" not in html
    assert "http" not in html_body_text(html)  # no external link or resource
    for line in md.splitlines():
        if line.startswith("!["):
            assert (out / line.split("](", 1)[1].rstrip(")")).is_file()
    assert shared.stray_files() == []
    reports = [r for r in shared.runs() if r.data.tags.get("ndf2hf.kind") == "report"]
    assert len(reports) == 1 and reports[0].info.run_name == "report"
    names = _artifact_names(shared.client(), reports[0].info.run_id)
    assert {"report.html", "report.md"} <= names


def test_report_on_empty_selection_fails_cleanly(shared, single):
    p = shared.run("pipelines.report", f"mlflow.tracking_uri={shared.uri}", "report.sweep_id=nope",
                   f"report.out={shared.tmp / 'empty'}")
    assert p.returncode == 1
    assert "no synthesis runs" in p.stderr and "Traceback" not in p.stderr
    p = shared.run("pipelines.report", f"mlflow.tracking_uri=sqlite:///{shared.tmp / 'absent.db'}",
                   f"report.out={shared.tmp / 'empty'}")
    assert p.returncode == 1 and "does not exist" in p.stderr
    assert not (shared.tmp / "absent.db").exists()


@pytest.mark.slow
def test_ctrl_c_logs_best_so_far_and_ends_killed(store):
    args = [sys.executable, "-m", "pipelines.synthesize", "iterations=2000000000", "schedule=constant",
            "schedule.t0=1.0", "progress=true", *store.cli_args()]
    proc = subprocess.Popen(args, cwd=store.tmp, env=store.env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=ctrl_c_reaches_child)
    deadline = time.monotonic() + 120
    line = ""
    while time.monotonic() < deadline:  # the first progress line means the solver is running
        line = proc.stderr.readline()
        if line.startswith("[basic]") or not line:
            break
    assert line.startswith("[basic]"), line
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    (r,) = store.runs()
    assert r.info.status == "KILLED"
    assert r.data.tags["stop_status"] == "interrupted"
    assert 0 < r.data.metrics["iterations_done"] < 2000000000
    assert set(ARTIFACTS) <= _artifact_names(store.client(), r.info.run_id)


@pytest.mark.slow
def test_joblib_sweep_on_fresh_store(store):
    p = store.synthesize("hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "strategy=theta,phi",
                         "iterations=300", multirun=True)
    assert p.returncode == 0, p.stderr
    runs = store.runs()
    parent = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "sweep"]
    children = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "synthesize"]
    assert len(parent) == 1 and len(children) == 2
    assert parent[0].data.tags["launcher"] == "JoblibLauncher"
    assert all(r.data.tags["mlflow.parentRunId"] == parent[0].info.run_id for r in children)
    assert all(r.info.status == "FINISHED" for r in runs)


FAILING_SOLVER = """
import sys
import ndf2hf.solvers

def boom(*args, **kwargs):
    raise RuntimeError("injected failure")

ndf2hf.solvers.SOLVERS["theta"] = boom
sys.argv = ["ndf2hf-synthesize", *sys.argv[1:]]
from pipelines.synthesize import main
main()
"""


def test_failed_job_ends_failed_and_so_does_its_sweep(store):
    args = ["-m", "strategy=basic,theta", "iterations=100", "progress=false", *store.cli_args()]
    p = store.run_code(FAILING_SOLVER, *args)
    assert p.returncode != 0  # the other jobs ran, then the sweep reports failure
    assert "injected failure" in p.stdout + p.stderr
    assert "did not finish: job 1" in p.stdout + p.stderr
    runs = {r.data.tags.get("strategy", r.data.tags.get("ndf2hf.kind")): r for r in store.runs()}
    assert runs["basic"].info.status == "FINISHED"
    failed = runs["theta"]
    assert failed.info.status == "FAILED"
    assert "injected failure" in failed.data.tags["error"]
    assert {"error.txt", "config.yaml"} <= _artifact_names(store.client(), failed.info.run_id)
    parent = runs["sweep"]
    assert parent.info.status == "FAILED"
    assert parent.data.metrics["sweep_n_jobs"] == 2 and parent.data.metrics["sweep_n_failed"] == 1
