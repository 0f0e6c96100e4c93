"""Faults and bad input: failed, interrupted and terminated runs keep what they had; checkpoints
resume to the uninterrupted result bit for bit; every bad input gets one clear message."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from pipeline_support import Store, ctrl_c_reaches_child

LONG = ["strategy=theta", "resolution=32", "boundary=periodic", "step_size=0.05", "schedule.t0=0.01",
        "schedule.gamma=0.9999995", "iterations=6000000"]


@pytest.fixture
def store(tmp_path):
    return Store(tmp_path)


def _synth(store, *overrides, run_dir):
    """store.synthesize with our own hydra.run.dir (given last, so it wins)."""
    return store.run("pipelines.synthesize", *overrides, *store.cli_args(), f"hydra.run.dir={run_dir}",
                     "progress=false")


def _heightfield(store, run, dst):
    return np.load(store.client().download_artifacts(run.info.run_id, "heightfield.npy", str(dst)))


def _artifacts(store, run):
    return {f.path for f in store.client().list_artifacts(run.info.run_id)}


def test_resume_from_a_checkpoint_equals_the_uninterrupted_run(store, tmp_path):
    full = _synth(store, *LONG, run_dir=tmp_path / "full")
    assert full.returncode == 0, full.stderr
    part = _synth(store, *LONG, "time_budget_s=0.3", run_dir=tmp_path / "part")
    assert part.returncode == 0, part.stderr
    runs = {r.data.tags["hydra_output_dir"].rsplit("/", 1)[-1]: r for r in store.runs()}
    stopped = runs["part"]
    assert stopped.data.metrics["iterations_done"] < 6_000_000
    assert "checkpoint.npz" in _artifacts(store, stopped)
    res = _synth(store, *LONG, f"resume={stopped.info.run_id}", run_dir=tmp_path / "resumed")
    assert res.returncode == 0, res.stderr
    resumed = [r for r in store.runs() if r.data.tags.get("resumed_from") == stopped.info.run_id]
    a = _heightfield(store, runs["full"], tmp_path / "a")
    b = _heightfield(store, resumed[0], tmp_path / "b")
    assert np.array_equal(a, b)
    assert len(resumed) == 1 and resumed[0].data.metrics["best_mse"] == runs["full"].data.metrics["best_mse"]


def test_resume_refuses_a_different_config(store, tmp_path):
    part = store.synthesize(*LONG, "time_budget_s=0.2")
    rid = store.runs()[0].info.run_id
    p = store.synthesize(*LONG, "step_size=0.04", f"resume={rid}")
    assert p.returncode == 2 and "step_size" in p.stderr and "Traceback" not in p.stderr
    assert len(store.runs()) == 1 and part.returncode == 0


def test_a_failing_run_ends_failed_and_keeps_its_best_heightfield(store):
    p = store.synthesize(*LONG, "debug.fail_at_iteration=20000")
    assert p.returncode != 0
    (run,) = store.runs()
    assert run.info.status == "FAILED"
    arts = _artifacts(store, run)
    assert {"heightfield.npy", "checkpoint.npz", "error.txt", "config.yaml"} <= arts
    assert "fail_at_iteration" in run.data.tags["error"]
    curve = store.client().get_metric_history(run.info.run_id, "mse")
    assert len(curve) >= 1 and curve[0].step >= 16384


def test_a_sweep_goes_on_after_a_failed_job_and_reports_it(store):
    p = store.synthesize("iterations=100,300000", "debug.fail_at_iteration=20000", multirun=True)
    assert p.returncode == 1 and "did not finish: job 1" in p.stdout + p.stderr
    runs = store.runs()
    kids = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "synthesize"]
    parent = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "sweep"]
    assert sorted(r.info.status for r in kids) == ["FAILED", "FINISHED"], p.stderr
    assert parent and parent[0].info.status == "FAILED" and parent[0].data.metrics["sweep_n_failed"] == 1


@pytest.mark.slow
@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 130), (signal.SIGINT, 130)])
def test_terminated_run_ends_killed_with_artifacts(store, sig, code):
    args = [sys.executable, "-m", "pipelines.synthesize", *LONG[:-1], "iterations=2000000000",
            *store.cli_args(), "progress=false", "checkpoint_every_s=0.5"]
    proc = subprocess.Popen(args, cwd=store.tmp, env=store.env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, preexec_fn=ctrl_c_reaches_child)
    try:
        deadline = time.monotonic() + 60
        def started():  # config.yaml is written once the MLflow run exists (no client here: it would
            return list((store.db.parent / "mlruns").glob("*/artifacts/config.yaml"))  # race the child)

        while time.monotonic() < deadline and not started():
            time.sleep(0.2)
        assert started()
        time.sleep(1.5)
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, out
    (run,) = store.runs()
    assert run.info.status == "KILLED"
    assert {"heightfield.npy", "checkpoint.npz", "ndf.png"} <= _artifacts(store, run)
    assert run.data.metrics["iterations_done"] > 0


@pytest.mark.slow
def test_ctrl_c_in_a_sequential_sweep_keeps_the_finished_jobs_whole(store):
    """Job 0 finished (its figures drawn aside, pipelines.figure_drawer), job 1 is interrupted:
    job 0 is FINISHED with every artifact, job 1 KILLED with its best so far."""
    from pipelines.synthesize import ARTIFACTS

    args = [sys.executable, "-m", "pipelines.synthesize", "-m", *LONG[:-1], "iterations=1000,2000000000",
            *store.cli_args(), "progress=false", "checkpoint_every_s=0.5"]
    proc = subprocess.Popen(args, cwd=store.tmp, env=store.env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, preexec_fn=ctrl_c_reaches_child)
    try:
        deadline = time.monotonic() + 90

        def started():  # job 1's run exists once its second config.yaml is written
            return len([p for p in (store.db.parent / "mlruns").rglob("config.yaml") if p.parent.name == "artifacts"]) >= 2

        while time.monotonic() < deadline and not started():
            time.sleep(0.2)
        assert started()
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, out
    kids = sorted((r for r in store.runs() if r.data.tags.get("ndf2hf.kind") == "synthesize"),
                  key=lambda r: r.info.start_time)
    assert [r.info.status for r in kids] == ["FINISHED", "KILLED"], out
    assert set(ARTIFACTS) <= _artifacts(store, kids[0])
    assert {"heightfield.npy", "ndf.png", "heightfield_3d.png"} <= _artifacts(store, kids[1])


def _group_alive(pgid: int) -> list[int]:
    """Pids of the process group ``pgid`` still running (zombies aside)."""
    from pathlib import Path

    alive = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == pgid and fields[0] != "Z":
                alive.append(int(d.name))
    return [p for p in alive if p != os.getpid()]


@pytest.mark.slow
@pytest.mark.parametrize("how,start", [("ctrl-c", "fork"), ("sigterm to the parent", "fork"),
                                       ("sigterm to the parent between jobs", "fork"), ("ctrl-c", "spawn"),
                                       ("sigterm to the parent", "spawn")])
def test_interrupted_parallel_sweep_ends_every_job_killed_and_leaves_no_process(store, how, start):
    """hydra/launcher=parallel, two jobs running (one in the parent, one in a worker, forked or
    fresh): Ctrl-C (to
    the whole group, as a terminal sends it) or a SIGTERM to the parent alone ends both runs
    KILLED with their best heightfield, starts no further job, and leaves no process behind.
    "Between jobs": the parent's job (the first) is short and done, it waits for the worker's."""
    between = how.endswith("between jobs")
    sweep = ["iterations=1000,2000000000", "seed=0"] if between else ["iterations=2000000000", "seed=0,1,2,3"]
    args = [sys.executable, "-m", "pipelines.synthesize", "-m", "hydra/launcher=parallel", f"hydra.launcher.start={start}", "hydra.launcher.join=start", *LONG[:-1],
            *sweep, *store.cli_args(), "progress=false", "checkpoint_every_s=0.5"]
    proc = subprocess.Popen(args, cwd=store.tmp, env=store.env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, preexec_fn=ctrl_c_reaches_child,
                            process_group=0)
    try:
        deadline = time.monotonic() + 120

        def started():  # both running jobs have written their config.yaml
            return len([p for p in (store.db.parent / "mlruns").rglob("config.yaml") if p.parent.name == "artifacts"]) >= 2

        while time.monotonic() < deadline and not started():
            time.sleep(0.2)
        assert started()
        time.sleep(1.5)
        if between:  # the parent's short job is recorded, the worker's still runs (it has no end of its own)
            while time.monotonic() < deadline and not any(r.info.status == "FINISHED" for r in store.runs()):
                time.sleep(0.2)
            assert any(r.info.status == "FINISHED" for r in store.runs()), \
                "the parent's done job stayed RUNNING while it waited for the worker's"
        if how == "ctrl-c":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=90)
        time.sleep(0.5)
        left = _group_alive(proc.pid)
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in _group_alive(proc.pid):
            os.kill(pid, signal.SIGKILL)
    assert proc.returncode == 130, out
    assert left == [], out
    runs = store.runs()
    kids = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "synthesize"]
    parent = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "sweep"]
    assert sorted(r.info.status for r in kids) == (["FINISHED", "KILLED"] if between else ["KILLED", "KILLED"]), out
    for r in kids:
        if r.info.status == "KILLED":
            assert {"heightfield.npy", "checkpoint.npz"} <= _artifacts(store, r)
            assert r.data.metrics["iterations_done"] > 0
        else:
            assert r.data.params["iterations"] == "1000" and r.data.metrics["iterations_done"] == 1000
    assert len(parent) == 1 and parent[0].info.status in ("KILLED", "FAILED"), parent


# --- the table of bad inputs ---------------------------------------------------------------------
def _bad_files(d):
    np.save(d / "nan.npy", np.full((4, 4), np.nan))
    np.save(d / "neg_ok_heights.npy", -np.ones((4, 4)))
    np.save(d / "pickled.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    np.save(d / "wrong_shape.npy", np.zeros((2, 3, 4)))
    (d / "empty.npy").write_bytes(b"")
    (d / "random.npy").write_bytes(np.random.default_rng(0).bytes(4096))
    (d / "empty.csv").write_text("")
    hdr = "theta_lo_deg,theta_hi_deg,phi_lo_deg,phi_hi_deg,value\n"
    (d / "negative.csv").write_text(hdr + "0,45,0,360,0.7\n45,90,0,360,-0.1\n")
    (d / "nan.csv").write_text(hdr + "0,45,0,360,nan\n45,90,0,360,0.5\n")
    (d / "gap.csv").write_text(hdr + "0,40,0,360,0.5\n45,90,0,360,0.5\n")
    (d / "short.csv").write_text(hdr + "0,45,0,360,0.5\n45,80,0,360,0.5\n")
    (d / "zeros.csv").write_text(hdr + "0,45,0,360,0\n45,90,0,360,0\n")


BAD = [
    # (overrides, text the one message must contain)
    (["strategy=annealing"], "choose one of: basic"),
    (["schedule.t0=0"], "schedule.t0"),
    (["schedule.t0=-5"], "schedule.t0"),
    (["schedule.gamma=0"], "schedule.gamma"),
    (["schedule.gamma=1.01"], "schedule.gamma"),
    (["resolution=1"], "resolution"),
    (["step_size=0"], "step_size"),
    (["step_size=-0.1"], "step_size"),
    (["target=heightfield", "target.path={d}/missing.npy"], "missing.npy"),
    (["target=heightfield", "target.path={d}/empty.npy"], "empty.npy"),
    (["target=heightfield", "target.path={d}/nan.npy"], "nan.npy"),
    (["target=heightfield", "target.path={d}/pickled.npy"], "pickled.npy"),
    (["target=heightfield", "target.path={d}/wrong_shape.npy"], "wrong_shape.npy"),
    (["target=heightfield", "target.path={d}/random.npy"], "header"),          # not "pickled"
    (["target=tabulated", "target.path={d}/nan.csv"], "data row 1"),         # names the row ...
    (["target=tabulated", "target.path={d}/nan.csv"], "value"),              # ... and the column
    (["target=tabulated", "target.path={d}/empty.csv"], "empty.csv"),
    (["target=tabulated", "target.path={d}/negative.csv"], "negative.csv"),
    (["target=tabulated", "target.path={d}/nan.csv"], "nan.csv"),
    (["target=tabulated", "target.path={d}/zeros.csv"], "zeros.csv"),
    (["target=tabulated", "target.path={d}/gap.csv"], "gap.csv"),          # bins skip 40-45 deg
    (["target=tabulated", "target.path={d}/short.csv"], "short.csv"),      # bins stop at 80 deg
    (["target=tabulated", "target.path={d}/missing.csv"], "missing.csv"),
    (["target=beckmann", "target.alpha=0"], "alpha"),
    (["target=ggx", "target.alpha_y=-1"], "alpha_y"),
    (["strategy=phi", "strategy.phi_sectors=0"], "phi_sectors"),
    (["strategy=basic", "strategy.chains=0"], "chains"),
]


def _message(overrides) -> str:
    """The one-line error a run with these overrides stops with, before any MLflow run (in process:
    Hydra composition, the structured config's checks, and building the target)."""
    from hydra import initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from pipelines import config as C
    from pipelines.cli import UsageError, compose_checked
    from pipelines.jobs import ConfigError, describe_error, load_config, prepare

    try:
        with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base="1.3"):
            cfg = compose_checked("config", list(overrides))
        prepare(load_config(cfg))
    except (ConfigError, UsageError) as e:
        return str(e)
    except (HydraException, OmegaConfBaseException) as e:
        return describe_error(e)
    raise AssertionError(f"no error for {overrides}")


@pytest.mark.parametrize("overrides,needle", BAD, ids=[" ".join(o) for o, _ in BAD])
def test_bad_input_gets_one_clear_message(tmp_path, overrides, needle):
    d = tmp_path / "files"
    d.mkdir()
    _bad_files(d)
    msg = _message([o.format(d=d) for o in overrides])
    assert needle in msg, msg
    assert "\n" not in msg.strip() and "Traceback" not in msg


@pytest.mark.parametrize("overrides,needle", [
    (["target=heightfield", "target.path={d}/pickled.npy"], "pickled.npy"),
    (["target=tabulated", "target.path={d}/gap.csv"], "gap.csv"),
    (["schedule.t0=0"], "schedule.t0"),
    (["resume=nonexistent-run"], "nonexistent-run"),
])
def test_bad_input_on_the_command_line(store, tmp_path, overrides, needle):
    """The same through the CLI: exit 2, that one line on stderr, no synthesis run."""
    d = tmp_path / "files"
    d.mkdir()
    _bad_files(d)
    p = store.synthesize(*[o.format(d=d) for o in overrides])
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1 and needle in lines[0], p.stderr
    assert all(r.data.tags.get("ndf2hf.kind") != "synthesize" for r in store.runs())


def test_negative_heights_are_fine(store, tmp_path):
    np.save(tmp_path / "h.npy", -np.random.default_rng(0).random((5, 5)))
    p = store.synthesize("target=heightfield", f"target.path={tmp_path / 'h.npy'}", "iterations=100")
    assert p.returncode == 0, p.stderr
