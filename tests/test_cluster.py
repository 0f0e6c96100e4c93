"""Real distributed engines: a single-node Slurm, PostgreSQL and an MLflow tracking server on it, all
brought up once for the session by ``scripts/local_cluster.sh up`` (and down at the end), plus Ray.

- A Slurm array sweep of 6 jobs logs to the server: every job FINISHED, heightfield.npy downloadable
  through the server; the submitting process is quiet (no sacct warning per poll).
- The tracking server is stopped mid-sweep and started again: every job ends FINISHED with all its
  data, or its log names the local folder that keeps everything it computed (with heightfield.npy),
  or it never got to start a run, and the sweep says so (exit non-zero).
- ``scancel`` of a running array task: that run ends KILLED with checkpoint.npz and heightfield.npy,
  the other job FINISHED, the sweep's parent FAILED naming the killed job.
- Relaunch on Slurm: an array cancelled midway, launched again: jobs FINISHED before are skipped,
  the rest finish, no job FINISHED twice.
- 16 processes writing to the server at once: every run and every metric point arrives.
- Ray: ``hydra/launcher=ray_local`` (a private Ray for the sweep) and ``hydra/launcher=ray_cluster``
  against a ``ray start --head`` cluster on 127.0.0.1. Ray needs the ``ray`` extra (cloudpickle<3):
  the tests use $NDF2HF_RAY_PYTHON (CI: a separate venv) or this Python if it has the plugin.

Marker ``cluster``; skipped only without root or apt-get (CI runs them). Reuses a cluster that is
already up in $NDF2HF_CLUSTER_DIR (and then leaves it up); else brings one up in
/tmp/ndf2hf-cluster-pytest and down afterwards.
"""

from __future__ import annotations

import glob
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from pipeline_support import ROOT
from pipelines.synthesize import ARTIFACTS

os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
SCRIPT = ROOT / "scripts" / "local_cluster.sh"
HOST = "127.0.0.1"

pytestmark = [
    pytest.mark.cluster,
    pytest.mark.skipif(os.geteuid() != 0 or shutil.which("apt-get") is None,
                       reason="the local cluster needs root and apt-get"),
]


def _no_proxy(env: dict) -> dict:
    env["NO_PROXY"] = env["no_proxy"] = ",".join(filter(None, [HOST, "localhost", env.get("NO_PROXY")]))
    return env


class Cluster:
    def __init__(self, folder: Path, uri: str, backend: str):
        self.dir, self.uri, self.backend = folder, uri, backend

    def env(self, **extra) -> dict:
        env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
        env.update({"MLFLOW_DISABLE_TELEMETRY": "true", "PYTHONPATH": str(ROOT), **extra})
        return _no_proxy(env)

    def script(self, *args, timeout=900) -> subprocess.CompletedProcess:
        env = self.env(NDF2HF_CLUSTER_DIR=str(self.dir), PYTHON=os.environ.get("PYTHON", sys.executable))
        return subprocess.run(["bash", str(SCRIPT), *args], env=env, capture_output=True, text=True,
                              timeout=timeout)

    def client(self):
        from mlflow import MlflowClient

        _no_proxy(os.environ)
        return MlflowClient(tracking_uri=self.uri)

    def runs(self, experiment: str):
        c = self.client()
        exp = c.get_experiment_by_name(experiment)
        return [] if exp is None else c.search_runs([exp.experiment_id], max_results=5000)

    def sweep_cmd(self, tmp: Path, experiment: str, *overrides, python=sys.executable, sweep_dir=None):
        return [python, "-m", "pipelines.synthesize", "-m", *overrides, "progress=false",
                f"mlflow.tracking_uri={self.uri}", f"mlflow.experiment={experiment}",
                f"hydra.sweep.dir={sweep_dir or tmp / 'multi'}"]

    def sweep(self, tmp: Path, experiment: str, *overrides, python=sys.executable, timeout=600, sweep_dir=None):
        return subprocess.run(self.sweep_cmd(tmp, experiment, *overrides, python=python, sweep_dir=sweep_dir),
                              cwd=tmp, env=self.env(), capture_output=True, text=True, timeout=timeout)

    def popen_sweep(self, tmp: Path, experiment: str, *overrides, sweep_dir=None, env=None):
        log = open(tmp / "sweep.log", "w")
        return subprocess.Popen(self.sweep_cmd(tmp, experiment, *overrides, sweep_dir=sweep_dir), cwd=tmp,
                                env=self.env(**(env or {})), stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)


def _value(lines: str, key: str) -> str:
    m = re.findall(rf"^{key}=(\S+)$", lines, re.M)
    assert m, lines
    return m[-1]


@pytest.fixture(scope="session")
def cluster():
    folder = Path(os.environ.get("NDF2HF_CLUSTER_DIR") or "/tmp/ndf2hf-cluster-pytest")
    probe = Cluster(folder, "", "")
    st = probe.script("status", timeout=60)
    reuse = st.returncode == 0
    if not reuse:
        t0 = time.monotonic()
        up = probe.script("up")
        assert up.returncode == 0, up.stdout + up.stderr
        last = up.stdout.strip().splitlines()[-1]
        assert re.fullmatch(r"MLFLOW_TRACKING_URI=http://127\.0\.0\.1:\d+", last), up.stdout
        print(f"\nlocal cluster up in {time.monotonic() - t0:.1f} s")
        st = probe.script("status", timeout=60)
        assert st.returncode == 0, st.stdout + st.stderr
    c = Cluster(folder, _value(st.stdout, "MLFLOW_TRACKING_URI"), _value(st.stdout, "BACKEND_STORE_URI"))
    assert c.backend.startswith("postgresql://mlflow@127.0.0.1:")
    yield c
    if not reuse:
        down = probe.script("down", timeout=120)
        assert down.returncode == 0, down.stderr
        st = probe.script("status", timeout=60)
        assert st.returncode == 3 and "running" not in st.stdout, st.stdout


SLURM = ("hydra/launcher=slurm", "hydra.launcher.partition=debug", "hydra.launcher.timeout_min=10",
         "hydra.launcher.mem_gb=1")


def _exp(name: str) -> str:
    return f"{name}-{uuid.uuid4().hex[:6]}"


def _split(runs):
    return ([r for r in runs if r.data.tags.get("ndf2hf.kind") == "sweep"],
            [r for r in runs if r.data.tags.get("ndf2hf.kind") == "synthesize"])


def _check_finished(c, r, tmp: Path, iterations=300):
    assert r.info.status == "FINISHED", (r.info.run_id, r.info.status)
    assert r.info.artifact_uri.startswith("mlflow-artifacts:")  # through the server
    names = {Path(a.path).name for a in c.list_artifacts(r.info.run_id)}
    assert set(ARTIFACTS) <= names, set(ARTIFACTS) - names
    assert len(c.get_metric_history(r.info.run_id, "mse")) == min(iterations + 1, 200)
    dst = tmp / "dl" / r.info.run_id
    h = np.load(c.download_artifacts(r.info.run_id, "heightfield.npy", str(dst)))
    assert h.dtype == np.float64 and h.shape == (8, 8) and np.isfinite(h).all()


def _squeue_empty(name_filter: str | None = None) -> bool:
    out = subprocess.run(["squeue", "-h", "-o", "%i %T"], capture_output=True, text=True).stdout
    return not out.strip()


def _wait(cond, timeout: float, what: str, step: float = 0.5):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(step)
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


def _array_id(sweep_dir: Path) -> str:
    dirs = _wait(lambda: glob.glob(str(sweep_dir / ".submitit" / "*_*")), 120, "the array's submitit folders")
    return Path(dirs[0]).name.split("_")[0]


# --- the script ---------------------------------------------------------------------------------
def test_status_names_every_service(cluster):
    st = cluster.script("status", timeout=60)
    assert st.returncode == 0
    for name in ("munged", "slurmctld", "slurmd", "postgres", "mlflow"):
        assert re.search(rf"^{name}: running \(pid \d+\)$", st.stdout, re.M), st.stdout
    assert (cluster.dir / "pids" / "mlflow.pid").is_file()
    up = cluster.script("up", timeout=300)  # idempotent: everything already runs
    assert up.returncode == 0 and up.stdout.strip().splitlines()[-1] == f"MLFLOW_TRACKING_URI={cluster.uri}"
    sinfo = subprocess.run(["sinfo", "-h", "-o", "%P %t"], capture_output=True, text=True).stdout
    assert "debug*" in sinfo


# --- Slurm --------------------------------------------------------------------------------------
def test_slurm_sweep_logs_to_the_server(cluster, tmp_path):
    exp = _exp("slurm")
    p = cluster.sweep(tmp_path, exp, *SLURM, "iterations=300", "seed=0,1,2,3,4,5")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "Bypassing sacct" not in p.stdout + p.stderr  # quiet polling
    parents, children = _split(cluster.runs(exp))
    assert len(parents) == 1 and len(children) == 6
    assert parents[0].info.status == "FINISHED" and parents[0].data.tags["launcher"] == "SlurmLauncher"
    assert parents[0].data.metrics["sweep_n_jobs"] == 6 and parents[0].data.metrics["sweep_n_failed"] == 0
    c = cluster.client()
    for r in children:
        _check_finished(c, r, tmp_path)
        assert r.data.tags["mlflow.parentRunId"] == parents[0].info.run_id
    assert sorted(int(r.data.params["seed"]) for r in children) == list(range(6))
    # each job ran as a task of one Slurm array
    assert len({Path(d).name.split("_")[0] for d in glob.glob(str(tmp_path / "multi/.submitit/*_*"))}) == 1


def _job_logs(sweep_dir: Path) -> dict[int, str]:
    """Job number -> everything that job wrote (its Hydra log and its submitit logs)."""
    out: dict[int, str] = {}
    for d in sorted(glob.glob(str(sweep_dir / ".submitit" / "*_*"))):
        task = int(Path(d).name.split("_")[1])
        out[task] = "".join(Path(f).read_text(errors="replace") for f in sorted(glob.glob(d + "/*_log.*")))
    return out


@pytest.mark.parametrize("retries", ["default", "patient"])
def test_tracking_server_restarted_mid_sweep(cluster, tmp_path, retries):
    """default: the client gives up after ~7 s (3 retries); patient: MLFLOW_HTTP_REQUEST_MAX_RETRIES=6
    (~63 s) rides out the outage, and every job FINISHES."""
    exp = _exp("restart")
    n = 4
    env = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "6"} if retries == "patient" else {}
    proc = cluster.popen_sweep(tmp_path, exp, *SLURM, "iterations=300", f"seed=range({n})", env=env)
    try:
        _wait(lambda: len(_split(cluster.runs(exp))[1]) >= 1, 180, "the first run on the server")
        pid = int((cluster.dir / "pids" / "mlflow.pid").read_text().split()[0])
        os.killpg(pid, signal.SIGTERM)  # the server's own process group (setsid), by its pid
        _wait(lambda: not Path(f"/proc/{pid}").exists(), 30, "the server to stop")
        time.sleep(15)  # longer than the client's retries (3, backoff 1 s)
        up = cluster.script("up", timeout=300)
        assert up.returncode == 0, up.stderr
        assert up.stdout.strip().splitlines()[-1] == f"MLFLOW_TRACKING_URI={cluster.uri}"  # same port
        rc = proc.wait(timeout=400)
    finally:
        if proc.poll() is None:
            proc.kill()
    sweep_log = (tmp_path / "sweep.log").read_text()
    array = _array_id(tmp_path / "multi")
    _wait(lambda: not subprocess.run(["squeue", "-h", "-j", array], capture_output=True, text=True).stdout.strip(),
          300, "the array to drain")
    _, children = _split(cluster.runs(exp))
    c = cluster.client()
    by_num = {}
    for r in children:
        by_num.setdefault(int(r.data.tags["job_num"]), []).append(r)
    logs = _job_logs(tmp_path / "multi")
    assert sorted(logs) == list(range(n))
    outcome = {}
    for k in range(n):
        finished = [r for r in by_num.get(k, []) if r.info.status == "FINISHED"]
        kept = re.findall(r"everything computed is kept in (\S+)", logs[k])
        if finished:
            _check_finished(c, finished[0], tmp_path)
            outcome[k] = "finished"
        elif by_num.get(k):
            # its run started, the server went away: the job names the folder that keeps it all
            assert kept, logs[k][-3000:]
            h = np.load(Path(kept[-1]) / "heightfield.npy")  # the heightfield, kept locally
            assert h.shape == (8, 8) and np.isfinite(h).all()
            assert (Path(kept[-1]) / "history.csv").is_file()
            outcome[k] = f"{by_num[k][0].info.status} on the server, kept locally"
        else:
            # it could not even start its run (the relaunch check or the run's creation failed):
            # the server was down at its start (refused), or stopped while the run's creation was
            # on the wire (the connection cut: a POST MLflow does not send again, as the server may
            # have made the run); nothing was computed, and the job's log says why
            refused = "Connection refused" in logs[k]
            assert refused or re.search(r"Connection (aborted|reset)", logs[k]), logs[k][-3000:]
            assert not list((tmp_path / "multi" / str(k)).rglob("heightfield.npy"))
            outcome[k] = "no run (server down at its start)" if refused else "no run (its creation cut by the stop)"
    print(f"\njobs across a server restart ({retries} retries):", outcome)
    if retries == "patient":  # the retries ride out a server that is down; a request it cut is not sent again
        assert "finished" in outcome.values() and set(outcome.values()) <= {
            "finished", "no run (its creation cut by the stop)"}, outcome
    if set(outcome.values()) != {"finished"}:
        assert rc != 0, sweep_log[-3000:]  # not silent
    else:
        assert rc == 0, sweep_log[-3000:]


def test_scancel_of_a_running_task_ends_its_run_killed_with_checkpoint(cluster, tmp_path):
    exp = _exp("scancel")
    # job 0 runs long (stopped by scancel), job 1 is short
    proc = cluster.popen_sweep(tmp_path, exp, *SLURM, "iterations=1000000000,300", "time_budget_s=200",
                               "checkpoint_every_s=1")
    try:
        array = _array_id(tmp_path / "multi")

        def running_with_checkpoint():
            runs = [r for r in _split(cluster.runs(exp))[1] if r.data.tags.get("job_num") == "0"]
            if runs and runs[0].info.status == "RUNNING":
                names = {a.path for a in cluster.client().list_artifacts(runs[0].info.run_id)}
                return "checkpoint.npz" in names and runs[0]
            return False

        run0 = _wait(running_with_checkpoint, 240, "job 0 running with a checkpoint")
        t0 = time.monotonic()
        subprocess.run(["scancel", f"{array}_0"], check=True)
        rc = proc.wait(timeout=300)
        print(f"\nscancel -> sweep over in {time.monotonic() - t0:.1f} s")
    finally:
        if proc.poll() is None:
            proc.kill()
    log = (tmp_path / "sweep.log").read_text()
    assert rc != 0, log[-3000:]  # the sweep reports the killed job
    assert "Bypassing sacct" not in log
    c = cluster.client()
    runs = {r.data.tags["job_num"]: r for r in _split(cluster.runs(exp))[1]}
    killed = c.get_run(run0.info.run_id)
    assert killed.info.status == "KILLED", killed.info.status
    names = {a.path for a in c.list_artifacts(killed.info.run_id)}
    assert {"checkpoint.npz", "heightfield.npy"} <= names, names
    z = np.load(c.download_artifacts(killed.info.run_id, "checkpoint.npz", str(tmp_path / "ck")))
    assert len(z.files) > 0
    _check_finished(c, runs["1"], tmp_path)
    parent = _split(cluster.runs(exp))[0][0]
    assert parent.info.status == "FAILED"
    assert f"run {killed.info.run_id}, KILLED" in parent.data.tags["failed_jobs"]
    assert "job 0" in parent.data.tags["failed_jobs"]


def test_relaunch_after_a_cancelled_array_skips_finished_jobs(cluster, tmp_path):
    exp = _exp("relaunch")
    n = 6
    args = (*SLURM, "iterations=20000000", "time_budget_s=6", "checkpoint_every_s=1", f"seed=range({n})")
    proc = cluster.popen_sweep(tmp_path, exp, *args, sweep_dir=tmp_path / "first")
    try:
        array = _array_id(tmp_path / "first")
        def midway():  # two jobs FINISHED, and one in its solve for 2 s (so it has a checkpoint)
            runs = _split(cluster.runs(exp))[1]
            now_ms = time.time() * 1000
            return (sum(r.info.status == "FINISHED" for r in runs) >= 2
                    and any(r.info.status == "RUNNING" and now_ms - r.info.start_time > 2500 for r in runs))

        _wait(midway, 300, "two finished jobs and one midway")
        subprocess.run(["scancel", array], check=True)  # the whole array, midway
        rc = proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc != 0
    _wait(lambda: not subprocess.run(["squeue", "-h", "-j", array], capture_output=True, text=True).stdout.strip(),
          120, "the cancelled array to drain")
    first = _split(cluster.runs(exp))[1]
    done_before = {r.data.params["seed"]: r.info.run_id for r in first if r.info.status == "FINISHED"}
    broken = [r for r in first if r.info.status in ("KILLED", "FAILED")]  # stopped mid-run by scancel
    assert 2 <= len(done_before) < n, [(r.data.params["seed"], r.info.status) for r in first]

    p = cluster.sweep(tmp_path, exp, *args, sweep_dir=tmp_path / "second", timeout=600)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    parents, children = _split(cluster.runs(exp))
    second = [q for q in parents if q.data.tags["sweep_dir"] == str(tmp_path / "second")][0]
    assert second.info.status == "FINISHED"
    assert second.data.metrics["sweep_n_skipped"] == len(done_before)
    new = [r for r in children if r.data.tags["sweep_id"] == second.data.tags["sweep_id"]]
    assert sorted(r.data.params["seed"] for r in new) == sorted(set(map(str, range(n))) - set(done_before))
    assert all(r.info.status == "FINISHED" for r in new)
    m = second.data.metrics
    assert m.get("sweep_n_resumed", 0) + m.get("sweep_n_rerun", 0) == len(broken)
    assert any(r.info.status == "KILLED" for r in broken), [(r.data.params["seed"], r.info.status) for r in first]
    assert m.get("sweep_n_resumed", 0) >= 1  # the job killed midway continued from its checkpoint
    resumed = [r for r in new if "resumed_from" in r.data.tags]
    assert {r.data.tags["resumed_from"] for r in resumed} <= {r.info.run_id for r in broken}
    finished_per_seed = {}
    for r in children:
        if r.info.status == "FINISHED":
            finished_per_seed[r.data.params["seed"]] = finished_per_seed.get(r.data.params["seed"], 0) + 1
    assert finished_per_seed == {str(k): 1 for k in range(n)}  # every job done, none twice
    print(f"\nrelaunch: {len(done_before)} skipped, "
          f"{int(second.data.metrics.get('sweep_n_resumed', 0))} resumed, "
          f"{int(second.data.metrics.get('sweep_n_rerun', 0))} rerun")


# --- concurrent writers ---------------------------------------------------------------------------
N_WRITERS = 16
N_POINTS = 100


def test_16_concurrent_writers_against_the_server(cluster, tmp_path):
    from test_launchers import WRITERS  # the same writer processes as on sqlite

    from pipelines import tracking

    exp = _exp("writers")
    code = WRITERS.replace('"ndf2hf"', repr(exp))
    tracking.ensure_store(cluster.uri, exp)
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-c", code, cluster.uri, str(N_WRITERS), str(N_POINTS)], cwd=tmp_path,
                       env=cluster.env(), capture_output=True, text=True, timeout=400)
    wall = time.monotonic() - t0
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["exitcodes"] == [0] * N_WRITERS and len(out["runs"]) == N_WRITERS
    runs = cluster.runs(exp)
    assert {r.info.run_id for r in runs} == set(out["runs"].values())
    c = cluster.client()
    for r in runs:
        k = int(r.data.params["writer"])
        assert r.info.status == "FINISHED" and r.data.tags["done"] == "yes"
        mse = sorted((m.step, m.value) for m in c.get_metric_history(r.info.run_id, "mse"))
        aux = sorted((m.step, m.value) for m in c.get_metric_history(r.info.run_id, "aux"))
        assert mse == [(i, float(k * 1000 + i)) for i in range(N_POINTS)]
        assert aux == [(i, float(-i)) for i in range(N_POINTS)]
    start = min(r.info.start_time for r in runs) / 1000
    end = max(r.info.end_time for r in runs) / 1000
    busy = end - start
    points = N_WRITERS * N_POINTS * 2
    requests = N_WRITERS * (N_POINTS + 4)  # create, params, N_POINTS batches, tags, end
    print(f"\n{N_WRITERS} writers: {points} metric points in {N_POINTS * N_WRITERS} log_batch calls, "
          f"first start to last end {busy:.1f} s: {points / busy:.0f} points/s, {requests / busy:.0f} requests/s, "
          f"{N_WRITERS / busy:.2f} runs/s (process wall {wall:.1f} s)")


# --- Ray ----------------------------------------------------------------------------------------
def _ray_python() -> str:
    py = os.environ.get("NDF2HF_RAY_PYTHON")
    if py:
        return py
    try:
        import hydra_plugins.hydra_ray_launcher  # noqa: F401
    except ImportError:
        pytest.skip("no Python with the ray extra: set NDF2HF_RAY_PYTHON (CI makes .venv-ray)")
    return sys.executable


def _check_ray_sweep(cluster, exp, tmp_path, n):
    parents, children = _split(cluster.runs(exp))
    assert len(parents) == 1 and len(children) == n
    assert parents[0].info.status == "FINISHED" and parents[0].data.tags["launcher"] == "RayLauncher"
    c = cluster.client()
    for r in children:
        _check_finished(c, r, tmp_path)


def test_ray_local_sweep_logs_to_the_server(cluster, tmp_path):
    py = _ray_python()
    exp = _exp("ray-local")
    p = cluster.sweep(tmp_path, exp, "hydra/launcher=ray_local", "iterations=300", "seed=0,1,2,3", python=py)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    _check_ray_sweep(cluster, exp, tmp_path, 4)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def test_ray_cluster_sweep_on_a_head_node(cluster, tmp_path):
    py = _ray_python()
    ray_cli = Path(py).parent / "ray"
    port = _free_port()
    temp = tempfile.mkdtemp(prefix="ndf2hf-ray-", dir="/tmp")  # short: Ray's unix sockets live here
    log = open(tmp_path / "ray_head.log", "w")
    head = subprocess.Popen([str(ray_cli), "start", "--head", "--block", f"--node-ip-address={HOST}",
                             f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
                             "--disable-usage-stats", f"--temp-dir={temp}"],
                            env=cluster.env(RAY_USAGE_STATS_ENABLED="0"), stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True, cwd=tmp_path)
    try:
        def head_up():
            assert head.poll() is None, (tmp_path / "ray_head.log").read_text()[-3000:]
            try:
                with socket.create_connection((HOST, port), timeout=1):
                    return True
            except OSError:
                return False

        _wait(head_up, 120, "the Ray head node")
        exp = _exp("ray-cluster")
        p = cluster.sweep(tmp_path, exp, "hydra/launcher=ray_cluster", f"hydra.launcher.ray.init.address={HOST}:{port}",
                          "iterations=300", "seed=0,1,2,3", python=py)
        assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
        assert f"{HOST}:{port}" in p.stdout + p.stderr  # it joined the head node, no private cluster
        _check_ray_sweep(cluster, exp, tmp_path, 4)
    finally:
        _stop_session(head)
        shutil.rmtree(temp, ignore_errors=True)


def _stop_session(proc: subprocess.Popen) -> None:
    """Stop the Ray head: its process group (its pid), then any process still in its session."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            continue
    time.sleep(1)
    for d in Path("/proc").iterdir():  # Ray's own daemons, started in that session
        if d.name.isdigit():
            try:
                if os.getsid(int(d.name)) == proc.pid:
                    os.kill(int(d.name), signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
