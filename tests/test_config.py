"""The Hydra configs: every group option and preset composes and validates; bad input fails early,
with one message naming the key or file, and leaves no MLflow run."""

from __future__ import annotations

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import ndf2hf
from pipelines import config as C
from pipelines.jobs import ConfigError, load_config, prepare
from pipeline_support import Store


@pytest.fixture
def store(tmp_path) -> Store:
    """A fresh temporary sqlite MLflow store."""
    return Store(tmp_path)


def compose_cfg(*overrides: str, name: str = "config"):
    with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


def conf_of(*overrides: str) -> C.SynthesizeConfig:
    return load_config(compose_cfg(*overrides))


def test_defaults_are_the_documented_ones():
    c = conf_of()
    assert isinstance(c, C.SynthesizeConfig)
    assert (c.resolution, c.iterations, c.step_size, c.seed) == (8, 1000, 0.5, 0)
    assert (c.boundary, c.dx, c.dy, c.tolerance, c.time_budget_s) == ("open", None, None, 0.0, None)
    assert (prepare(c).dx, prepare(c).dy) == (1.0, 1.0)  # no measured target: unit spacing
    assert (c.ndf.theta_bins, c.ndf.phi_bins, c.ndf.heldout_factor) == (9, 1, 4)
    assert (c.mlflow.tracking_uri, c.mlflow.experiment) == (None, "ndf2hf")
    assert c.progress is True and c.record_points == 2000
    assert isinstance(c.strategy, C.BasicStrategyConf)
    assert isinstance(c.schedule, C.GeometricScheduleConf) and (c.schedule.t0, c.schedule.gamma) == (1000.0, 0.99)
    t = c.target
    assert isinstance(t, C.HeightfieldTargetConf)
    assert (t.path, t.generator, t.generator_resolution, t.generator_seed, t.amplitude) == (None, "uniform", 8, 2024, 1.0)
    assert t.boundary is None and t.dx is None


@pytest.mark.parametrize("name, cls", [
    ("basic", C.BasicStrategyConf), ("theta", C.ThetaStrategyConf), ("phi", C.PhiStrategyConf),
    ("projection", C.ProjectionStrategyConf), ("hybrid", C.HybridStrategyConf),
])
def test_strategy_options(name, cls):
    """The YAML of each strategy sets its schema's (hence the core's) defaults, and the job passes
    them on unchanged."""
    from ndf2hf.options import defaults
    from ndf2hf.solvers import SOLVER_OPTIONS

    c = conf_of(f"strategy={name}")
    assert type(c.strategy) is cls and c.strategy.name == name
    core = defaults(SOLVER_OPTIONS[name])
    assert c.strategy.options() == {k: core[k] for k in c.strategy.options()}
    job = prepare(c)
    assert job.strategy == name and job.strategy_options == c.strategy.options()


@pytest.mark.parametrize("name, params", [
    ("geometric", {"t0": 1000.0, "gamma": 0.99}),
    ("linear", {"t0": 1000.0, "t_end": 0.0}),
    ("logarithmic", {"t0": 1000.0}),
    ("constant", {"t0": 1000.0}),
])
def test_schedule_options(name, params):
    c = conf_of(f"schedule={name}")
    assert c.schedule.name == name and c.schedule.params() == params
    sched = prepare(c).schedule
    assert isinstance(sched, ndf2hf.SCHEDULES[name])


@pytest.mark.parametrize("name", ["heightfield", "beckmann", "ggx"])
def test_target_options(name):
    c = conf_of(f"target={name}")
    assert c.target.name == name
    job = prepare(c)
    assert job.target.name == name
    assert job.target_ndf.shape == (9, 1)
    np.testing.assert_allclose(job.target_ndf.values.sum(), 1.0)
    if name != "heightfield":
        assert (c.target.alpha, c.target.alpha_y) == (0.5, None)


def test_default_target_is_the_papers_random_surface():
    job = prepare(conf_of())
    h = job.target_heightfield
    assert h.shape == (8, 8)
    np.testing.assert_array_equal(h, np.random.default_rng(2024).random((8, 8)))


def test_target_follows_top_level_boundary_and_dx():
    job = prepare(conf_of("boundary=periodic", "dx=2.0"))
    assert job.target.boundary == "periodic" and job.target.dx == 2.0
    job = prepare(conf_of("boundary=periodic", "target.boundary=open"))
    assert job.target.boundary == "open"


def test_tabulated_target_and_heightfield_file(tmp_path):
    h = np.random.default_rng(1).random((6, 6))
    np.save(tmp_path / "h.npy", h)
    ndf2hf.measure_ndf(h).to_csv(tmp_path / "t.csv")
    job = prepare(conf_of("target=tabulated", f"target.path={tmp_path / 't.csv'}"))
    np.testing.assert_allclose(job.target_ndf.values, ndf2hf.measure_ndf(h).values, rtol=1e-12)
    job = prepare(conf_of(f"target.path={tmp_path / 'h.npy'}"))
    np.testing.assert_array_equal(job.target_heightfield, h)


@pytest.mark.parametrize("preset, expected", [
    ("paper_basic", dict(strategy="basic", iterations=1000, t0=1000.0, gamma=0.99, step_size=0.5)),
    ("paper_theta", dict(strategy="theta", iterations=1000, t0=1000.0, gamma=0.99, step_size=0.5)),
    ("paper_phi", dict(strategy="phi", iterations=1000, t0=1000.0, gamma=0.999, step_size=0.5)),
    ("paper_final", dict(strategy="phi", iterations=5000, t0=1500.0, gamma=0.999, step_size=0.1)),
    ("tuned", dict(strategy="basic", iterations=5000, t0=0.1, gamma=0.9975, step_size=0.2)),
])
def test_experiment_presets(preset, expected):
    c = conf_of(f"experiment={preset}")
    got = dict(strategy=c.strategy.name, iterations=c.iterations, t0=c.schedule.t0, gamma=c.schedule.gamma,
               step_size=c.step_size)
    assert got == expected
    assert c.schedule.name == "geometric" and c.target.name == "heightfield"
    assert (c.resolution, c.boundary, c.ndf.theta_bins) == (8, "open", 9)
    assert c.iterations <= 5000
    prepare(c)


def test_command_line_wins_over_preset():
    c = conf_of("experiment=paper_final", "strategy=theta", "iterations=7", "target=beckmann")
    assert (c.strategy.name, c.iterations, c.target.name, c.schedule.t0) == ("theta", 7, "beckmann", 1500.0)


def test_report_config_composes():
    r = OmegaConf.to_object(compose_cfg("report.out=x", name="report"))
    assert isinstance(r, C.ReportConfig)
    assert (r.report.out, r.report.filter, r.report.sweep_id, r.report.threshold) == ("x", "", None, 1.0)


@pytest.mark.parametrize("override, key", [
    ("resolution=1", "resolution"),
    ("step_size=0", "step_size"),
    ("schedule.gamma=1.5", "schedule.gamma"),
    ("schedule.t0=-1", "schedule.t0"),
    ("ndf.theta_bins=0", "ndf.theta_bins"),
    ("iterations=-5", "iterations"),
    ("boundary=foo", "boundary"),
    ("ndf.heldout_factor=1", "ndf.heldout_factor"),
    ("dx=0", "dx"),
])
def test_out_of_range_in_process(override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        prepare(conf_of(override))


# --- the CLI: one clean message, non-zero exit, and no MLflow run -------------------------------
@pytest.mark.parametrize("overrides, needle", [
    (["resolution=1"], "resolution"),
    (["step_size=0"], "step_size"),
    (["schedule.gamma=1.5"], "schedule.gamma"),
    (["schedule.t0=-1"], "schedule.t0"),
    (["ndf.theta_bins=0"], "ndf.theta_bins"),
    (["iterations=-5"], "iterations"),
    (["boundary=foo"], "boundary"),
    (["resolution=abc"], "resolution"),
    (["strategy=nope"], "choose one of: basic"),
    (["target=heightfield", "target.path=/nonexistent.npy"], "/nonexistent.npy"),
    (["target=tabulated"], "target.path"),
])
def test_cli_rejects_bad_input(store, capsys, monkeypatch, overrides, needle):
    from cli_support import run_main

    code, err = run_main(monkeypatch, capsys, "pipelines.synthesize", *overrides, *store.cli_args())
    assert code == 2 and len(err.splitlines()) == 1
    assert needle in err
    assert store.runs() == []


def test_cli_single_line_for_our_checks(store):
    p = store.synthesize("schedule.gamma=1.5")
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "(0, 1]" in lines[0], p.stderr
    assert not store.db.exists()


def test_sweep_is_validated_before_any_run(store):
    p = store.synthesize("strategy=basic,theta", "schedule.gamma=0.5,1.5", multirun=True)
    assert p.returncode == 2
    assert "schedule.gamma" in p.stderr and "Traceback" not in p.stderr
    assert store.runs() == []
    p = store.synthesize("strategy=basic,nope", multirun=True)
    assert p.returncode == 2 and "choose one of: basic" in p.stderr
    assert "Traceback" not in p.stderr
    assert store.runs() == []
