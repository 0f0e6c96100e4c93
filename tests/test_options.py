"""One source of truth per option: the core's option dataclasses hold every default and range; the
solvers' signatures and the Hydra schemas take them from there; solvers reject unknown options; a
run logs only the options its strategy uses."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

import ndf2hf
from ndf2hf import options as O
from ndf2hf import solvers as S_
from ndf2hf.solvers import RUN_ARGUMENTS, SOLVER_OPTIONS, SOLVERS
from ndf2hf.targets import GGXTarget
from pipelines import config as C


@pytest.mark.parametrize("strategy", sorted(SOLVERS))
def test_solver_signature_defaults_are_the_options_defaults(strategy):
    sig = inspect.signature(SOLVERS[strategy])
    params = {k: p.default for k, p in sig.parameters.items()
              if p.kind is p.KEYWORD_ONLY and k not in RUN_ARGUMENTS and k != "strategy"}
    want = {**O.defaults(O.CommonOptions), **O.defaults(SOLVER_OPTIONS[strategy])}
    assert set(params) == set(want), set(params) ^ set(want)
    assert params == want
    assert not any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()), "no **unused"


@pytest.mark.parametrize("strategy", sorted(C.STRATEGY_SCHEMAS))
def test_strategy_schema_fields_and_defaults_come_from_the_core(strategy):
    schema = C.STRATEGY_SCHEMAS[strategy]
    own = {f.name: f.default for f in dataclasses.fields(schema) if f.name != "name"}
    core = O.defaults(SOLVER_OPTIONS[strategy])
    assert set(own) <= set(core), set(own) - set(core)
    assert own == {k: core[k] for k in own}
    # every core option of the strategy is settable: in its group, at the top level, or ndf.*
    top = {"iterations", "step_size", "schedule", "heldout_factor"}
    used = set(S_.used_options(strategy)) - set(O.defaults(O.CommonOptions))
    assert used <= set(own) | top, used - set(own) - top


def test_top_level_schema_defaults_come_from_the_core():
    s = {f.name: f.default for f in dataclasses.fields(C.SynthesizeConfig)}
    for k, v in O.defaults(O.CommonOptions).items():
        if k in ("theta_bins", "phi_bins", "theta_max"):
            assert getattr(C.NDFConf(), k) == v
        else:
            assert s[k] == v, k
    assert s["iterations"] == O.AnnealOptions.iterations == O.HybridOptions.iterations
    assert s["step_size"] == O.AnnealOptions.step_size
    assert C.NDFConf().heldout_factor == O.HybridOptions.heldout_factor
    sched = ndf2hf.make_schedule(O.AnnealOptions.schedule)
    assert (C.GeometricScheduleConf().t0, C.GeometricScheduleConf().gamma) == (sched.t0, sched.gamma)


def test_unknown_or_unused_options_are_rejected():
    with pytest.raises(ValueError, match="does not take.*'step_size'"):
        ndf2hf.synthesize(GGXTarget(0.5), strategy="projection", resolution=16, step_size=0.1)
    with pytest.raises(ValueError, match="did you mean 'iterations'"):
        ndf2hf.synthesize(GGXTarget(0.5), strategy="basic", resolution=8, itertions=10)
    with pytest.raises(ValueError, match="phi_sectors"):
        ndf2hf.synthesize(GGXTarget(0.5), strategy="basic", resolution=8, phi_sectors=3)
    with pytest.raises(ValueError, match="relaxation"):
        ndf2hf.synthesize(GGXTarget(0.5), strategy="projection", resolution=16, relaxation=3.0)


def test_constant_schedule_allows_greedy_t0_zero_everywhere():
    from hydra import compose, initialize_config_dir

    from pipelines.jobs import load_config, prepare

    with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=["schedule=constant", "schedule.t0=0"])
    job = prepare(load_config(cfg))
    assert job.schedule.t0 == 0.0
    with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=["schedule=geometric", "schedule.t0=0"])
    with pytest.raises(ValueError, match="schedule.t0"):
        load_config(cfg)


def test_hybrid_guard_follows_ndf_heldout_factor():
    from hydra import compose, initialize_config_dir

    from pipelines.jobs import load_config, prepare

    with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=["strategy=hybrid", "ndf.heldout_factor=8", "target=ggx"])
    kw = prepare(load_config(cfg)).synthesize_kwargs()
    assert kw["heldout_factor"] == 8
    assert "step_size" not in kw and "schedule" not in kw and kw["iterations"] == 1000


@pytest.mark.parametrize("strategy, absent, present", [
    ("projection", ["iterations", "step_size", "schedule.name", "schedule.t0"], ["strategy.projection_iters"]),
    ("hybrid", ["step_size", "schedule.name"], ["iterations", "strategy.polish_refine"]),
    ("basic", ["strategy.phi_sectors"], ["iterations", "step_size", "schedule.t0"]),
])
def test_params_hold_only_the_options_the_strategy_uses(strategy, absent, present):
    from hydra import compose, initialize_config_dir

    from pipelines.jobs import load_config, run_params

    with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=[f"strategy={strategy}", "target=ggx"])
    params = run_params(load_config(cfg))
    assert not set(absent) & set(params)
    assert set(present) <= set(params)


def test_a_new_strategy_needs_only_its_module_and_a_registry_line(monkeypatch):
    """A solver registered in ndf2hf.solvers with its own options class gets a command-line schema
    derived from that class: no edit of pipelines/ or conf/."""
    import ndf2hf.solvers as S

    @dataclasses.dataclass(frozen=True)
    class ToyOptions:
        iterations: int = 7
        sharpness: float = 2.5
        mode: str = "soft"

    monkeypatch.setitem(S.SOLVERS, "toy", lambda target, **kw: None)
    monkeypatch.setitem(S.SOLVER_OPTIONS, "toy", ToyOptions)
    schema = C.derived_strategy_schema("toy")
    conf = schema()
    assert conf.name == "toy" and conf.options() == {"sharpness": 2.5, "mode": "soft"}  # iterations: top level
    assert S_.used_options("toy")[-3:] == ("iterations", "sharpness", "mode")


def test_a_new_analytic_target_gets_a_schema(monkeypatch):
    import ndf2hf.targets as T

    class Toy(T.BeckmannTarget):
        name = "toy"

    monkeypatch.setitem(T.TARGETS, "toy", Toy)
    schema = C.derived_target_schema("toy")
    assert schema().name == "toy" and schema().alpha == C.MicrofacetTargetConf.alpha


def test_threads_per_job_follow_the_launchers_resource_key():
    from omegaconf import OmegaConf

    from ndf2hf import threads
    from pipelines.sweep_callback import threads_per_job

    def cfg(**launcher):
        return OmegaConf.create({"hydra": {"launcher": launcher}})

    cores = __import__("os").cpu_count() or 1
    assert threads_per_job(cfg(_target_="hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher",
                               n_jobs=2)) == max(1, cores // 2)
    assert threads_per_job(cfg(_target_="hydra_plugins.ndf2hf_launcher.parallel_launcher.ParallelLauncher",
                               n_jobs=-1)) == 1
    assert threads_per_job(cfg(_target_="x.submitit_launcher.SlurmLauncher", cpus_per_task=3)) == 3
    assert threads_per_job(cfg(_target_="hydra._internal.core_plugins.basic_launcher.BasicLauncher")) is None
    # the one rule, also the parallel launcher's worker limits (BLAS, OpenMP)
    from hydra_plugins.ndf2hf_launcher.cores import cores_per_job

    assert [cores_per_job(n) for n in (1, 2, -1)] == [cores, max(1, cores // 2), 1]
    threads.set_max_threads(1)
    try:
        assert threads.max_threads() == 1
    finally:
        threads.set_max_threads(None)
    assert threads.max_threads() >= 1
    with pytest.raises(ValueError, match="threads"):
        threads.set_max_threads(0)
