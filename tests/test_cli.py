"""Every bad command line is one line on stderr and exit status 2, before any run starts, and the
tracking store is checked first: an unreachable server, a read-only store folder and an unwritable
artifact folder fail in seconds, naming the URI or path."""

from __future__ import annotations

import shutil
import subprocess
import time

import pytest

from cli_support import run_main
from pipeline_support import Store
from server_support import free_port


@pytest.fixture
def store(tmp_path) -> Store:
    return Store(tmp_path)


def _one_line_exit_2(p: subprocess.CompletedProcess, *needles: str) -> str:
    err = p.stderr.strip()
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    assert len(err.splitlines()) == 1, err
    assert err.startswith("ndf2hf-"), err
    for n in needles:
        assert n in err, (n, err)
    return err


@pytest.mark.parametrize("overrides, needles", [
    (["itertions=100"], ["'itertions'", "did you mean 'iterations'"]),
    (["+itertions=100"], ["'itertions' is not a config key", "did you mean 'iterations'"]),
    (["resolution=abc"], ["resolution", "abc"]),
    (["strategy=annealing"], ["strategy=annealing", "basic", "projection"]),
    (["experiment=paper_foo"], ["experiment=paper_foo", "paper_final", "tuned"]),
    (["target=ggx", "target.alfa=0.3"], ["'target.alfa'", "did you mean 'target.alpha'"]),
    (["step_size=-1"], ["step_size", "positive"]),
    (["strategy=projection", "strategy.projection_iters=-3"], ["strategy.projection_iters"]),
    (["seed=[1"], ["seed=[1", "override syntax"]),
    (["seed=0,1"], ["needs -m"]),
    (["-m", "seed=0,1", "resolution=1"], ["sweep job #0", "resolution"]),
    (["target.path=/nonexistent/h.npy"], ["/nonexistent/h.npy"]),
])
def test_bad_command_lines_are_one_line_exit_2(store, capsys, monkeypatch, overrides, needles):
    code, err = run_main(monkeypatch, capsys, "pipelines.synthesize", *overrides, *store.cli_args())
    _one_line_exit_2(subprocess.CompletedProcess([], code, "", err), *needles)
    assert store.runs() == []  # no run started (the store may not even exist)


@pytest.mark.parametrize("overrides, needles", [
    (["+itertions=100"], ["'itertions' is not a config key"]),
    (["strategy=annealing"], ["choose one of: basic"]),
])
def test_bad_command_lines_as_a_process(store, overrides, needles):
    _one_line_exit_2(store.synthesize(*overrides), *needles)
    assert store.runs() == []


def test_plus_is_still_allowed_for_hydra_and_free_form_mappings(store):
    p = store.synthesize("iterations=20", "+hydra.job.env_set.NDF2HF_TEST=1", "target.generator=gaussian",
                         "+target.generator_options.correlation_length=2.0", "analysis.mesh=none")
    assert p.returncode == 0, p.stderr[-3000:]
    (run,) = store.runs()
    assert run.data.params["target.generator_options.correlation_length"] == "2.0"


def test_ambiguity_and_tune_errors_are_one_line(store, capsys, monkeypatch):
    def check(module, *argv, needle):
        code, err = run_main(monkeypatch, capsys, module, *argv, *store.cli_args())
        _one_line_exit_2(subprocess.CompletedProcess([], code, "", err), needle)

    check("pipelines.ambiguity", "common=['resolution=1']", "surfaces=[['seed=0'],['seed=1']]",
          needle="surfaces[0]: resolution must be")
    check("pipelines.ambiguity", "surfaces=[[seed=0],[seed=1]]", needle="quote")
    check("pipelines.ambiguity", "surfaces=[['seed=0']", needle="surfaces=[['seed=0']")
    check("pipelines.ambiguity", "comon=[]", needle="did you mean 'common'")
    check("pipelines.tune", "tune.n_trail=3", needle="did you mean 'tune.n_trials'")
    check("pipelines.report", "report.outt=x", needle="did you mean 'report.out'")


def test_unreachable_server_fails_fast(store):
    uri = f"http://127.0.0.1:{free_port()}"
    t = time.monotonic()
    p = store.run("pipelines.synthesize", f"mlflow.tracking_uri={uri}", f"hydra.run.dir={store.tmp / 'out'}")
    _one_line_exit_2(p, uri, "no tracking server answers")
    assert time.monotonic() - t < 60  # a generous bound on a hang, not a speed claim (was 248 s)


def _immutable(path) -> bool:
    if shutil.which("chattr") is None:
        return False
    return subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode == 0


def _mutable(path) -> None:
    subprocess.run(["chattr", "-i", str(path)], capture_output=True)


def test_read_only_store_folder_fails_fast(store):
    folder = store.tmp / "ro"
    folder.mkdir()
    if not _immutable(folder):
        pytest.skip("chattr +i is not available here")
    try:
        p = store.run("pipelines.synthesize", f"mlflow.tracking_uri=sqlite:///{folder}/x.db",
                      f"hydra.run.dir={store.tmp / 'out'}")
    finally:
        _mutable(folder)
    _one_line_exit_2(p, str(folder), "not writable")
    assert not (folder / "x.db").exists()


def test_unwritable_artifact_folder_fails_before_the_run(store):
    p = store.synthesize("iterations=10")
    assert p.returncode == 0, p.stderr
    art = store.db.parent / "mlruns"
    if not _immutable(art):
        pytest.skip("chattr +i is not available here")
    try:
        p = store.synthesize("iterations=10", "seed=1")
    finally:
        _mutable(art)
    _one_line_exit_2(p, str(art), "not writable")
    assert len(store.runs()) == 1  # no second run started


def test_sweep_jobs_composed_the_short_way_equal_whole_compositions():
    """The guard composes once per set of structural overrides and applies each job's plain values
    to a copy; every job's config equals Hydra's whole composition of it, and a bad value in one
    job is still refused with Hydra's words."""
    from hydra import initialize_config_dir
    from omegaconf import OmegaConf

    from pipelines import config as C
    from pipelines.cli import UsageError, _JobComposer, compose_checked

    jobs = [["experiment=paper_final", "seed=3"], ["experiment=paper_final", "seed=4", "step_size=0.3"],
            ["strategy=projection", "target=ggx", "target.alpha=0.3", "resolution=32", "seed=1"],
            ["seed=2", "schedule.t0=5", "ndf.theta_bins=12", "analysis.masking=false"]]
    with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base="1.3"):
        composer = _JobComposer("config")
        for job in jobs:
            short = OmegaConf.to_container(composer(job), resolve=False)
            assert short == OmegaConf.to_container(compose_checked("config", job), resolve=False), job
        assert len(composer.bases) == 3  # paper_final's two jobs shared one composition
        with pytest.raises(UsageError, match="itertions"):
            composer(["experiment=paper_final", "itertions=5"])


def test_gc_is_held_while_starting_and_released_once():
    """hold_gc/release_gc: no full collections while a process starts up, then the start-up's
    objects in the permanent generation and collection back on; a release without a hold does
    nothing (a test calling run_job in-process keeps its collector as it was)."""
    import gc

    from pipelines import cli

    assert gc.isenabled()
    frozen = gc.get_freeze_count()
    cli.release_gc()
    assert gc.isenabled() and gc.get_freeze_count() == frozen  # nothing held: nothing done
    try:
        cli.hold_gc()
        assert not gc.isenabled()
        keep = [[i] for i in range(1000)]  # objects made while held
        cli.release_gc()
        assert gc.isenabled() and gc.get_freeze_count() >= frozen + len(keep)
        cli.release_gc()  # a second release changes nothing
        assert gc.isenabled()
    finally:
        gc.unfreeze()
        gc.enable()
