"""The default sweeper (hydra/sweeper=cached) composes a job's config the short way: field for
field what Hydra's own loader composes, hydra node included."""

from __future__ import annotations

import pytest
from hydra._internal.hydra import Hydra
from hydra._internal.utils import create_config_search_path
from hydra.core.global_hydra import GlobalHydra
from hydra.types import RunMode
from omegaconf import OmegaConf

from hydra_plugins.ndf2hf_sweeper import ndf2hf_sweeper as S
from pipelines import config as C


@pytest.fixture
def hydra():
    GlobalHydra.instance().clear()
    h = Hydra.create_main_hydra2(task_name="synthesize", config_search_path=create_config_search_path(str(C.CONF_DIR)))
    yield h
    GlobalHydra.instance().clear()


JOBS = [
    ["experiment=paper_final", "seed=3"],
    ["experiment=paper_final", "seed=4", "step_size=0.3"],
    ["strategy=projection", "target=ggx", "target.alpha=0.3", "resolution=32", "seed=1"],
    ["seed=2", "schedule.t0=5", "ndf.theta_bins=12", "hydra.job.chdir=true"],
    ["seed=5", "+target.generator_options.a=1"],   # an added key: composed whole
    ["experiment=paper_final", "seed=3"],           # the same job again, from the cache
]


@pytest.mark.parametrize("master_overrides", [[], ["hydra.verbose=true", "mlflow.experiment=x"]])
def test_short_way_equals_hydra(hydra, master_overrides):
    master = hydra.compose_config("config", overrides=master_overrides, run_mode=RunMode.MULTIRUN)
    real = hydra.config_loader
    cached = S.CachingConfigLoader.wrap(real)
    S._COMPOSED.clear()
    for job in JOBS:
        want = OmegaConf.to_container(real.load_sweep_config(master, list(job)), resolve=False)
        got = OmegaConf.to_container(cached.load_sweep_config(master, list(job)), resolve=False)
        assert got == want, job
    # paper_final's jobs shared one composition; the added key was not cached
    assert len(S._COMPOSED) == 3


def test_a_bad_value_is_refused_as_hydra_refuses_it(hydra):
    master = hydra.compose_config("config", overrides=[], run_mode=RunMode.MULTIRUN)
    cached = S.CachingConfigLoader.wrap(hydra.config_loader)
    with pytest.raises(Exception, match="itertions"):
        cached.load_sweep_config(master, ["seed=1", "itertions=5"])


def test_jobs_the_guard_checked_are_not_composed_again_to_validate_the_batch(monkeypatch, tmp_path):
    """The command-line guard composes and checks every job of a sweep; the sweeper's own check
    (a composition per job) then runs only for jobs the guard did not see."""
    from hydra.plugins.sweeper import Sweeper

    from pipelines import cli
    from pipelines.synthesize import check_job

    monkeypatch.setattr(cli, "_CHECKED_JOBS", {})
    argv = ["-m", "experiment=paper_final", "seed=1,2", "hydra/launcher=parallel", f"hydra.sweep.dir={tmp_path}"]
    cli.guard("config", "prog", check=check_job, argv=argv)
    batch = [["experiment=paper_final", "seed=1"], ["experiment=paper_final", "seed=2"]]  # hydra.* apart, as Hydra's sweeper has them
    assert cli.checked_jobs("config", batch)
    assert not cli.checked_jobs("config", [*batch, ["experiment=paper_final", "seed=3"]])
    assert not cli.checked_jobs("tune", batch)

    validated = []
    monkeypatch.setattr(Sweeper, "validate_batch_is_legal", lambda self, b: validated.append(list(b)))
    sweeper = S.CachedBasicSweeper.__new__(S.CachedBasicSweeper)
    sweeper.config = OmegaConf.create({"hydra": {"job": {"config_name": "config"}}})
    sweeper.validate_batch_is_legal(batch)
    assert validated == []
    sweeper.validate_batch_is_legal([["seed=9"]])
    assert validated == [[["seed=9"]]]


def test_a_sweep_whose_jobs_the_guard_checked_still_runs_every_job(tmp_path):
    from pipeline_support import Store

    store = Store(tmp_path)
    p = store.synthesize("iterations=100", "seed=1,2", "step_size=0.1,0.2", multirun=True)
    assert p.returncode == 0, p.stderr[-2000:]
    runs = [r for r in store.runs() if r.data.tags.get("ndf2hf.kind") == "synthesize"]
    assert sorted((r.data.params["seed"], r.data.params["step_size"]) for r in runs) == [
        ("1", "0.1"), ("1", "0.2"), ("2", "0.1"), ("2", "0.2")]
