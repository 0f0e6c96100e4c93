"""A shared tracking server: `mlflow server` on 127.0.0.1 (sqlite backend, proxied artifact store,
both in a temporary folder), started by scripts/tracking_server.sh; a 2-job sweep logs to it over
HTTP and the report reads the runs back.

The server runs in its own session (process group) and is stopped, the whole group, by its
process id, whatever the test's outcome.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline_support import ROOT, Store
from server_support import HOST, free_port, stop, wait_until_up
from pipelines.synthesize import ARTIFACTS

SCRIPT = ROOT / "scripts" / "tracking_server.sh"
STARTUP_TIMEOUT_S = 60


def server_env(base: dict[str, str]) -> dict[str, str]:
    env = dict(base)
    env.update({"MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false", "MLFLOW_DISABLE_TELEMETRY": "true",
                "PYTHON": sys.executable})  # the script runs `$PYTHON -m mlflow server`
    env["NO_PROXY"] = env["no_proxy"] = ",".join(filter(None, [HOST, "localhost", env.get("NO_PROXY")]))
    return env


@pytest.fixture
def server(tmp_path):
    """``(url, store dir)`` of a running server; stopped afterwards."""
    root = tmp_path / "server"
    root.mkdir()
    port = free_port()
    log = root / "server.log"
    # the script execs `python -m mlflow server --host 127.0.0.1 --port PORT --workers 1
    #   --backend-store-uri sqlite:///ROOT/mlflow.db --serve-artifacts --artifacts-destination ROOT/artifacts`
    cmd = ["bash", str(SCRIPT), "--host", HOST, "--port", str(port), "--workers", "1", "--dir", str(root)]
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, cwd=root, env=server_env(os.environ), stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        wait_until_up(f"http://{HOST}:{port}", proc, log, STARTUP_TIMEOUT_S)
        yield f"http://{HOST}:{port}", root
    finally:
        stop(proc)
    assert proc.poll() is not None


def _script(*args: str, tmp_path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(SCRIPT), "--dir", str(tmp_path), *args], env=server_env(os.environ),
                          capture_output=True, text=True, timeout=30)


def test_server_script_defaults_to_loopback(tmp_path):
    p = _script("--dry-run", tmp_path=tmp_path)
    assert p.returncode == 0, p.stderr
    cmd = p.stdout.split()
    assert cmd[:4] == [sys.executable, "-m", "mlflow", "server"]
    assert cmd[cmd.index("--host") + 1] == "127.0.0.1" and cmd[cmd.index("--port") + 1] == "5000"
    assert cmd[cmd.index("--workers") + 1] == "1" and "--serve-artifacts" in cmd
    assert cmd[cmd.index("--backend-store-uri") + 1] == f"sqlite:///{tmp_path}/mlflow.db"
    assert cmd[cmd.index("--artifacts-destination") + 1] == f"{tmp_path}/artifacts"
    p = _script("--dry-run", "--host", "0.0.0.0", tmp_path=tmp_path)
    assert p.returncode == 2 and "not loopback" in p.stderr and "--allow-remote" in p.stderr
    p = _script("--dry-run", "--backend-store-uri", "postgresql://mlflow@db.example.org/mlflow",
                "--artifacts-destination", "s3://bucket/ndf2hf", "--workers", "4", tmp_path=tmp_path)
    if p.returncode == 0:  # a PostgreSQL driver is installed
        assert "postgresql://mlflow@db.example.org/mlflow" in p.stdout and "s3://bucket/ndf2hf" in p.stdout
    else:
        assert p.returncode == 2 and "psycopg2-binary" in p.stderr


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["basic", "parallel"])
def test_sweep_logs_to_tracking_server_and_report_reads_it(server, tmp_path, monkeypatch, launcher):
    """Also with hydra/launcher=parallel: its worker, forked from the parent, talks to the server
    over its own HTTP session (pipelines.tracking.after_fork)."""
    from mlflow import MlflowClient

    url, root = server
    store = Store(tmp_path)
    env = server_env(store.env())
    common = [f"mlflow.tracking_uri={url}", f"mlflow.experiment=shared-{launcher}"]
    p = subprocess.run([sys.executable, "-m", "pipelines.synthesize", "-m", "seed=0,1", "iterations=300",
                        f"hydra/launcher={launcher}", *(["hydra.launcher.join=start"] if launcher == "parallel" else []), "progress=false", *common, f"hydra.sweep.dir={tmp_path / 'multi'}"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr

    monkeypatch.setenv("NO_PROXY", env["NO_PROXY"])  # this process reads the runs back directly
    monkeypatch.setenv("no_proxy", env["NO_PROXY"])
    c = MlflowClient(tracking_uri=url)
    exp = c.get_experiment_by_name(f"shared-{launcher}")
    runs = c.search_runs([exp.experiment_id])
    parents = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "sweep"]
    children = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "synthesize"]
    assert len(parents) == 1 and len(children) == 2
    assert parents[0].info.status == "FINISHED" and parents[0].data.metrics["sweep_n_jobs"] == 2
    for r in children:
        assert r.info.status == "FINISHED"
        assert r.data.tags["mlflow.parentRunId"] == parents[0].info.run_id
        assert {m.step for m in c.get_metric_history(r.info.run_id, "mse")} >= {0, 300}
        assert set(ARTIFACTS) <= {Path(a.path).name for a in c.list_artifacts(r.info.run_id)}
        # uploaded through the server into its artifact destination, not written by the client
        assert r.info.artifact_uri.startswith("mlflow-artifacts:")
        assert list((root / "artifacts").rglob(f"{r.info.run_id}/artifacts/heightfield.npy"))
    assert not (tmp_path / "mlruns").exists() and not (tmp_path / "mlflow.db").exists()

    out = tmp_path / "report"
    p = subprocess.run([sys.executable, "-m", "pipelines.report", *common, f"report.out={out}", "report.render=off",
                        f"hydra.run.dir={tmp_path / 'report_run'}"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr
    html = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    for r in children:
        assert r.info.run_id in html and r.info.run_id in md
    reports = [r for r in c.search_runs([exp.experiment_id]) if r.data.tags.get("ndf2hf.kind") == "report"]
    assert len(reports) == 1  # the report logged itself to the server too
