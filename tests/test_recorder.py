"""The run recorder and the task functions, in-process: runs end FINISHED, FAILED or KILLED and
nothing computed is lost when recording fails."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from pipeline_support import Store
from pipelines import config as C
from pipelines import tracking
from pipelines.jobs import load_config
from pipelines.synthesize import ARTIFACTS, JobContext, run_job


@pytest.fixture
def store(tmp_path) -> Store:
    return Store(tmp_path)


def conf(store: Store, *overrides: str, name: str = "config"):
    with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base="1.3"):
        cfg = compose(config_name=name, overrides=[*overrides, f"mlflow.tracking_uri={store.uri}", "progress=false"])
    return load_config(cfg) if name == "config" else cfg


def test_run_job_in_process_records_every_artifact(store, tmp_path):
    best = run_job(conf(store, "iterations=300", "seed=2"), JobContext(out_dir=tmp_path / "job"))
    (run,) = store.runs()
    assert run.info.status == "FINISHED"
    assert run.data.metrics["best_mse"] == best
    names = {a.path for a in store.client().list_artifacts(run.info.run_id)}
    assert set(ARTIFACTS) <= names
    assert run.data.tags["ndf2hf.kind"] == "synthesize" and "config_hash" in run.data.tags
    env = __import__("json").loads(run.data.tags[tracking.ENV_TAG])
    assert {"python", "numpy", "numba"} <= set(env)


def test_files_from_outside_go_into_a_local_run_folder_by_copy(store, tmp_path, monkeypatch):
    """The job's Hydra files, outside the run's own folder, land under ``hydra/`` byte for byte,
    copied straight in (MLflow's ``log_artifact`` asks the store for the run's folder per file)."""
    hydra_dir = tmp_path / ".hydra"
    hydra_dir.mkdir()
    texts = {"config.yaml": "seed: 2\n", "hydra.yaml": "hydra:\n  a: 1\n", "overrides.yaml": "- seed=2\n"}
    for name, text in texts.items():
        (hydra_dir / name).write_text(text)

    def no_upload(*a, **k):
        raise AssertionError("log_artifact called for a local run folder")

    monkeypatch.setattr("mlflow.tracking.client.MlflowClient.log_artifact", no_upload)
    run_job(conf(store, "iterations=200", "seed=2"), JobContext(out_dir=tmp_path / "job", hydra_dir=hydra_dir))
    (run,) = store.runs()
    assert run.info.status == "FINISHED"
    c = store.client()
    assert {Path(a.path).name for a in c.list_artifacts(run.info.run_id, "hydra")} == set(texts)
    for name, text in texts.items():
        got = Path(c.download_artifacts(run.info.run_id, f"hydra/{name}", str(tmp_path / "dl")))
        assert got.read_text() == text
    assert not list(Path(run.info.artifact_uri.removeprefix("file://")).rglob(".*.partial"))


def test_a_read_only_run_folder_fails_the_copy_naming_the_kept_folder(store, tmp_path, monkeypatch, capsys):
    from pipelines import recorder

    def refused(path, folder):
        raise PermissionError(13, "Permission denied", str(folder))

    hydra_dir = tmp_path / ".hydra"
    hydra_dir.mkdir()
    (hydra_dir / "config.yaml").write_text("seed: 2\n")
    monkeypatch.setattr(recorder, "_copy_into", refused)
    with pytest.raises(SystemExit) as e:
        run_job(conf(store, "iterations=200"), JobContext(out_dir=tmp_path / "job", hydra_dir=hydra_dir))
    assert e.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "config.yaml" in err[0] and "kept in" in err[0]
    (run,) = store.runs()
    assert run.info.status == "FAILED"


def test_a_projection_run_logs_no_annealing_options_or_curves(store, tmp_path):
    run_job(conf(store, "strategy=projection", "target=ggx", "resolution=16", "boundary=periodic",
                 "analysis.masking=false", "analysis.render=off", "analysis.mesh=none"),
            JobContext(out_dir=tmp_path / "job"))
    (run,) = store.runs()
    assert not {"step_size", "iterations", "schedule.name", "schedule.t0"} & set(run.data.params)
    assert "strategy.projection_iters" in run.data.params
    assert "mse" in run.data.metrics and "temperature" not in run.data.metrics
    assert "acceptance_rate" not in run.data.metrics


def test_recording_failure_keeps_the_heightfield_locally(store, tmp_path, monkeypatch, capsys):
    real = tracking.log_items

    def broken(c, run_id, *, metrics=(), **k):  # the store fails once the solve is done
        if metrics:
            raise OSError("disk on fire")
        real(c, run_id, **k)

    monkeypatch.setattr(tracking, "log_items", broken)
    with pytest.raises(SystemExit) as e:
        run_job(conf(store, "iterations=200"), JobContext(out_dir=tmp_path / "job"))
    assert e.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "disk on fire" in err[0] and "kept in" in err[0]
    kept = err[0].rsplit("kept in ", 1)[1].strip()
    h = np.load(f"{kept}/heightfield.npy")
    assert h.shape == (8, 8)
    (run,) = store.runs()
    assert run.info.status == "FAILED"


def _server_gone(what: str):
    from mlflow.exceptions import MlflowException

    return MlflowException(f"API request to http://127.0.0.1:5000/api/2.0/mlflow/runs/log-batch failed with "
                           f"exception HTTPConnectionPool(host='127.0.0.1', port=5000): Max retries exceeded "
                           f"({what}: Connection refused)")


def test_a_run_whose_params_batch_is_lost_at_its_start_still_records_them(store, tmp_path, monkeypatch):
    """The server went away between creating the run and taking its params (the tracking server
    restarted mid-sweep): the job goes on, and once the store answers again the params are sent
    before anything else, so the run ends FINISHED with all of them (it was left RUNNING, the job
    "successful", with no word of where its results were: Hydra keeps a job's exception quietly)."""
    real = tracking.log_items
    lost = []

    def flaky(c, run_id, *, metrics=(), params=(), tags=()):
        if params and not lost:
            lost.append(run_id)
            raise _server_gone("the run's params")
        real(c, run_id, metrics=metrics, params=params, tags=tags)

    monkeypatch.setattr(tracking, "log_items", flaky)
    best = run_job(conf(store, "iterations=200"), JobContext(out_dir=tmp_path / "job", multirun=True))
    assert lost and best == best  # not NaN
    (run,) = store.runs()
    assert run.info.status == "FINISHED" and run.data.metrics["best_mse"] == best
    assert run.data.params["iterations"] == "200" and "schedule.t0" in run.data.params


def test_a_run_whose_params_batch_is_lost_for_good_fails_naming_the_kept_folder(store, tmp_path, monkeypatch,
                                                                                  caplog):
    """As above, but the store never takes another batch: the job computes its heightfield, names
    the folder that keeps it, and its run is not left RUNNING."""
    def gone(c, run_id, *, metrics=(), params=(), tags=()):
        if metrics or params or tags:  # (no items: no request)
            raise _server_gone("every batch")

    monkeypatch.setattr(tracking, "log_items", gone)
    with caplog.at_level("ERROR", logger="pipelines.synthesize"):
        v = run_job(conf(store, "iterations=200"), JobContext(out_dir=tmp_path / "job", multirun=True))
    assert v != v  # NaN: the sweep goes on, its parent counts this job as failed
    kept = [r.getMessage().rsplit("kept in ", 1)[1] for r in caplog.records if "everything computed is kept in" in
            r.getMessage()]
    assert kept, caplog.text
    assert np.load(f"{kept[-1]}/heightfield.npy").shape == (8, 8)
    assert Path(kept[-1], "history.csv").is_file()
    (run,) = store.runs()
    assert run.info.status == "FAILED"


def test_a_job_whose_run_cannot_be_created_says_so_in_its_own_log(store, tmp_path, monkeypatch, caplog):
    """The store refuses the run itself: no run, nothing computed, and the job's log says so in one
    error line (Hydra keeps the exception for the sweep's parent without logging it)."""
    def refused(*args, **kwargs):
        raise _server_gone("creating the run")

    monkeypatch.setattr(tracking, "create_run", refused)
    with caplog.at_level("ERROR", logger="pipelines.synthesize"), pytest.raises(Exception, match="Connection refused"):
        run_job(conf(store, "iterations=200"), JobContext(out_dir=tmp_path / "job", multirun=True, num=3))
    said = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert len(said) == 1 and said[0].startswith("job 3: could not start its run on ") and "nothing was computed" in said[0]
    assert not store.runs() and not list(tmp_path.rglob("heightfield.npy"))


def test_a_failing_job_in_a_sweep_returns_nan_and_ends_failed(store, tmp_path):
    v = run_job(conf(store, "strategy=theta", "resolution=32", "boundary=periodic", "step_size=0.05",
                     "schedule.t0=0.01", "schedule.gamma=0.9999995", "iterations=6000000",
                     "debug.fail_at_iteration=20000"),
                JobContext(out_dir=tmp_path / "job", multirun=True))
    assert v != v  # NaN
    (run,) = store.runs()
    assert run.info.status == "FAILED" and "fail_at_iteration" in run.data.tags["error"]
    names = {a.path for a in store.client().list_artifacts(run.info.run_id)}
    assert {"heightfield.npy", "error.txt", "config.yaml"} <= names


def test_a_failing_ambiguity_surface_ends_failed(store):
    from pipelines.ambiguity import explore

    common = "['target=ggx','target.alpha=0.5','resolution=16','boundary=periodic','analysis.render=off','analysis.mesh=none']"
    surfaces = ("[['strategy=projection','seed=0'],"
                "['strategy=hybrid','seed=1','iterations=400000','strategy.guard_every=1000000',"
                "'debug.fail_at_iteration=1000']]")
    with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="ambiguity", overrides=[f"common={common}", f"surfaces={surfaces}",
                                                          f"mlflow.tracking_uri={store.uri}"])
        with pytest.raises(RuntimeError, match="fail_at_iteration"):
            explore(cfg)
    runs = store.runs()
    status = {r.data.tags.get("ndf2hf.kind"): [] for r in runs}
    for r in runs:
        status[r.data.tags.get("ndf2hf.kind")].append(r.info.status)
    assert status["ambiguity"] == ["FAILED"]
    assert sorted(status["synthesize"]) == ["FAILED", "FINISHED"]
    assert all(r.info.status != "RUNNING" for r in runs)


def test_a_job_bins_its_target_once_per_binning_and_measures_the_result_once(store, tmp_path, monkeypatch):
    """A hybrid job needs the target at the loss bins, the polish's finer bins and the held-out bins:
    each is integrated once (it was five times), and the result's NDF at the loss bins once."""
    import ndf2hf
    from ndf2hf import targets as T

    calls, measures = [], []
    real_bins, real_measure = T.MicrofacetTarget._bin_integrals, ndf2hf.measure_ndf

    def bins(self, te, pe):
        calls.append((len(te), len(pe)))
        return real_bins(self, te, pe)

    def measure(h, **kw):
        measures.append(len(kw["theta_edges"]))
        return real_measure(h, **kw)

    monkeypatch.setattr(T.MicrofacetTarget, "_bin_integrals", bins)
    monkeypatch.setattr(ndf2hf, "measure_ndf", measure)
    run_job(conf(store, "strategy=hybrid", "target=ggx", "resolution=24", "boundary=periodic", "iterations=20000",
                 "analysis.masking=false", "analysis.render=off", "analysis.mesh=none"),
            JobContext(out_dir=tmp_path / "job"))
    assert len(calls) == len(set(calls)), calls  # no binning twice
    assert measures.count(10) <= 1, measures     # the loss bins (9 theta bins -> 10 edges): once


def test_a_job_imports_mitsuba_only_when_it_renders(tmp_path):
    """Importing Mitsuba costs about 1 s: a heightfield target (no BSDF) never imports it, a GGX
    target does when Mitsuba is installed (analysis.render=auto)."""
    import subprocess
    import sys

    from pipeline_support import ROOT

    code = ("import sys\n"
            "from hydra import compose, initialize_config_dir\n"
            "from pipelines import config as C\n"
            "from pipelines.jobs import load_config\n"
            "from pipelines.synthesize import JobContext, run_job\n"
            "with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base='1.3'):\n"
            f"    cfg = compose('config', overrides=sys.argv[1:] + ['mlflow.tracking_uri=sqlite:///{tmp_path}/s.db', 'progress=false'])\n"
            f"run_job(load_config(cfg), JobContext(out_dir=__import__('pathlib').Path('{tmp_path}/job')))\n"
            "print('mitsuba' in sys.modules)\n")

    def imports_mitsuba(*overrides):
        p = subprocess.run([sys.executable, "-c", code, *overrides], cwd=ROOT, capture_output=True, text=True)
        assert p.returncode == 0, p.stderr[-2000:]
        return p.stdout.strip().splitlines()[-1] == "True"

    assert not imports_mitsuba("experiment=paper_final")
    try:
        import importlib.util

        installed = importlib.util.find_spec("mitsuba") is not None
    except ValueError:
        installed = False
    if installed:
        assert imports_mitsuba("target=ggx", "resolution=8", "iterations=100", "analysis.masking=false")
