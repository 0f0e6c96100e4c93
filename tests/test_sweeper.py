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
