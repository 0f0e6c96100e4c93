"""The store service (pipelines.store_service): a command's store operations carried out in a
process of its own, so that its jobs never import MLflow; the same records as in-process, and
nothing but speed lost when it is gone."""

from __future__ import annotations

import logging
import math
import os
import signal
import time

import numpy as np
import pytest

from pipelines import recorder, store_service, tracking


@pytest.fixture
def service():
    """The service started from this process (as ``python -m pipelines.synthesize`` does), and
    this process back to recording in-process afterwards."""
    store_service.start()
    yield store_service._SERVICE
    store_service.close()
    store_service._DEAD = None


def _record(uri: str, exp_id: str, local_dir, *, name: str) -> str:
    """One run through the recorder, as a job records it: tags and params, metrics and a curve,
    a file, FINISHED."""
    from ndf2hf.result import History

    h = History(iteration=np.array([0, 10, 20]), mse=np.array([3.0, 2.0, 1.0]), best_mse=np.array([3.0, 2.0, 1.0]),
                temperature=np.array([1.0, 0.5, 0.25]), acceptance_rate=np.array([0.9, 0.5, 0.1]))
    with recorder.RunRecorder.start(uri, exp_id, run_name=name, tags={"strategy": "theta", "seed": 3},
                                    params={"a": "1", "b": "x"}, local_dir=local_dir) as rec:
        rec.log(metrics={"best_mse": 1.0, "n": 3}, tags={"stop_status": "converged"}, history=h,
                start_ms=1_000, wall_time_s=2.0)
        rec.write_text("note.txt", "hello")
        rec.log_files()
    return rec.run_id


def _as_record(c, run_id: str) -> dict:
    r = c.get_run(run_id)
    tags = {k: v for k, v in r.data.tags.items() if k != "mlflow.runName"}
    curves = {k: [(m.step, m.value, m.timestamp) for m in c.get_metric_history(run_id, k)]
              for k in ("mse", "temperature", "acceptance_rate")}
    files = sorted(a.path for a in c.list_artifacts(run_id))
    return {"status": r.info.status, "params": r.data.params, "metrics": r.data.metrics, "tags": tags,
            "curves": curves, "files": files}


def test_a_run_recorded_through_the_service_is_the_one_recorded_here(tmp_path, service):
    uri = f"sqlite:///{tmp_path / 'store.db'}"
    exp_id = tracking.check_store(uri, "svc")  # created by the service, as a command's store is
    assert isinstance(tracking.client(uri), tracking.RemoteClient)
    remote = _record(uri, exp_id, tmp_path / "a", name="remote")
    store_service.close()  # now in this process
    assert not store_service.running() and not isinstance(tracking.client(uri), tracking.RemoteClient)
    local = _record(uri, exp_id, tmp_path / "b", name="local")
    c = tracking.mlflow_client(uri)
    a, b = _as_record(c, remote), _as_record(c, local)
    assert a == b and a["status"] == "FINISHED" and a["files"] == ["note.txt"], (a, b)
    assert len(a["curves"]["mse"]) == 3 and a["params"] == {"a": "1", "b": "x"}


def test_the_services_errors_come_back_as_they_were(tmp_path, service):
    uri = f"sqlite:///{tmp_path / 'store.db'}"
    exp_id = tracking.ensure_store(uri, "gone")
    tracking.mlflow_client(uri).delete_experiment(exp_id)
    with pytest.raises(ValueError, match="mlflow.experiment 'gone' is deleted"):
        tracking.ensure_store(uri, "gone")  # the guard's one line, as without the service
    with pytest.raises(store_service.RemoteStoreError) as e:  # an MLflow error: its name and message
        tracking.end_run(tracking.client(uri), "no-such-run", "FINISHED")
    assert type(e.value).__name__ == "MlflowException" and "no-such-run" in str(e.value)


def test_a_dead_service_costs_nothing_but_speed(tmp_path, service, caplog):
    uri = f"sqlite:///{tmp_path / 'store.db'}"
    exp_id = tracking.check_store(uri, "svc")
    c = tracking.client(uri)
    rid = tracking.start_run(c, exp_id, run_name="half", tags={}, params={"p": "1"})
    os.kill(service.proc.pid, signal.SIGKILL)
    service.proc.wait()
    with caplog.at_level(logging.WARNING, logger="pipelines.store_service"):
        tracking.log_metrics(c, rid, {"best_mse": 0.5})  # done here instead
        tracking.end_run(c, rid, "FINISHED")
    assert sum("store service unreachable" in r.message for r in caplog.records) == 1
    run = tracking.mlflow_client(uri).get_run(rid)
    assert run.info.status == "FINISHED" and run.data.metrics == {"best_mse": 0.5} and run.data.params == {"p": "1"}
    assert not isinstance(tracking.client(uri), tracking.RemoteClient)


def test_the_service_outlives_signals_to_the_group_and_leaves_with_its_command(tmp_path, service):
    uri = f"sqlite:///{tmp_path / 'store.db'}"
    tracking.ensure_store(uri, "svc")
    for sig in (signal.SIGINT, signal.SIGTERM):  # Ctrl-C, a scheduler's cancel: the jobs record KILLED through it
        os.kill(service.proc.pid, sig)
    time.sleep(0.2)
    assert service.proc.poll() is None
    assert "mlruns" in tracking.artifact_location(uri, tracking.ensure_store(uri, "svc"))  # still answers
    path = service.path
    store_service.close()
    assert service.proc.poll() == 0 and not os.path.exists(os.path.dirname(path))


SWEEP_PROCESS = """
import os, sys
from pipelines.startup import start_early
log = sys.argv.pop(1)
start_early(sys.argv[1:])  # as python -m pipelines.synthesize does first thing
from pipelines import synthesize
_run_job = synthesize.run_job

def run_job(conf, ctx):  # after each job, in whichever process ran it: was MLflow imported there?
    try:
        return _run_job(conf, ctx)
    finally:
        with open(log, "a") as f:
            f.write(f"{os.getpid()} {'mlflow' in sys.modules} {'sqlalchemy' in sys.modules}\\n")

synthesize.run_job = run_job
sys.argv = ["pipelines.synthesize", *sys.argv[1:]]
from pipelines.cli import run_and_exit
run_and_exit(synthesize.main)
"""


#: the parallel launcher's worker takes jobs at once (else only once the machine has a core to spare)
JOIN_AT_ONCE = {"basic": [], "parallel": ["hydra.launcher.join=start"]}


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["basic", "parallel"])
def test_a_sweeps_jobs_never_import_mlflow_and_record_everything(tmp_path, launcher):
    """A sweep on a fresh store, sequential and parallel (forked workers): no job's process
    imports MLflow or SQLAlchemy, and every run and the sweep's parent are recorded in full."""
    from pipeline_support import Store

    store = Store(tmp_path)
    log = tmp_path / "jobs.txt"
    p = store.run_code(SWEEP_PROCESS, str(log), "-m", f"hydra/launcher={launcher}", *JOIN_AT_ONCE[launcher], "seed=0,1,2,3",
                       "iterations=300", *store.cli_args(), "progress=false")
    assert p.returncode == 0, p.stderr
    jobs = [line.split() for line in log.read_text().splitlines()]
    assert len(jobs) == 4 and len({pid for pid, _, _ in jobs}) == (2 if launcher == "parallel" else 1), jobs
    assert {(m, s) for _, m, s in jobs} == {("False", "False")}, jobs
    runs = store.runs()
    children = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "synthesize"]
    (parent,) = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "sweep"]
    assert len(children) == 4 and {r.info.status for r in children} == {"FINISHED"}
    assert parent.info.status == "FINISHED" and parent.data.metrics["sweep_n_jobs"] == 4
    assert math.isclose(parent.data.metrics["sweep_best_mse"], min(r.data.metrics["best_mse"] for r in children))
    for r in children:
        assert r.data.tags["mlflow.parentRunId"] == parent.info.run_id and r.data.params["seed"] in "0123"
        assert len(store.client().get_metric_history(r.info.run_id, "mse")) > 1
        names = {a.path for a in store.client().list_artifacts(r.info.run_id)}
        assert {"ndf.png", "heightfield_3d.png", "heightfield.npy", "history.csv", "config.yaml"} <= names, names
