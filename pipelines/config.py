"""Structured config schemas of the pipelines, registered in Hydra's ConfigStore.

Every config group has a base dataclass (``StrategyConf``, ``ScheduleConf``, ``TargetConf``) with a
``name`` and one subclass per option adding that option's keys. The YAML files in ``conf/`` extend
these schemas (``defaults: [/schema/<group>/<option>@_here_, _self_]``), so Hydra checks types at
composition time (``resolution=abc`` is rejected naming the key) and ``OmegaConf.to_object`` runs the
range checks in each ``__post_init__`` (raising :class:`ValueError` naming the full key and what is
allowed). Every pipeline calls ``OmegaConf.to_object(cfg)`` first.

Schemas are stored under the group ``schema/...`` so they do not appear as options of the real groups.

To add a strategy (e.g. ``projection``): subclass :class:`StrategyConf` with its options as fields
(they are passed to :func:`ndf2hf.synthesize` as keyword arguments), add it to
:data:`STRATEGY_SCHEMAS`, and write ``conf/strategy/projection.yaml``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Dict, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from ndf2hf.options import (MAX_RESOLUTION, AnnealOptions, CommonOptions, HybridOptions, ProjectionOptions,
                            check_choice, check_float, check_int)
from ndf2hf.schedules import Geometric, Linear, Schedule

from .render import REPORT_PIXELS, REPORT_SPP

from .paths import CONF_DIR, PROJECT_ROOT  # noqa: E402,F401 - one home (pipelines.paths), used here too

from ndf2hf.options import BOUNDARIES  # noqa: E402


# --- checks: the core's (ndf2hf.options), so the library and the command line word them alike ---------
_check_int = check_int
_check_choice = check_choice


def _check_float(key: str, value, *, positive: bool = False, nonneg: bool = False, upper: float | None = None,
                 what: str = "") -> None:
    """Raise ValueError unless ``value`` is a finite number in the stated range."""
    check_float(key, value, lo=0.0 if (positive or nonneg) else None, lo_open=positive, hi=upper, what=what)


# --- strategy -----------------------------------------------------------------------------------
# Every default below is read from the core's options (ndf2hf.options), and every range check is
# the core's: :func:`_core_check` builds the core dataclass and names the failing key in full.
def _core_check(prefix: str, cls, values: dict[str, Any]) -> None:
    """Validate ``values`` with the core options class ``cls``; errors name ``prefix.<option>``."""
    try:
        cls(**values)
    except ValueError as e:
        raise ValueError(f"{prefix}{e}") from None


@dataclass
class StrategyConf:
    """A solver of :data:`ndf2hf.SOLVERS` by ``name``; subclasses add the solver's own options."""

    name: str = MISSING

    def __post_init__(self):
        from ndf2hf import SOLVERS

        _check_choice("strategy.name", self.name, sorted(SOLVERS))
        from ndf2hf.solvers import SOLVER_OPTIONS

        _core_check("strategy.", SOLVER_OPTIONS[self.name], self.options())

    def options(self) -> dict[str, Any]:
        """The strategy's own keyword options for :func:`ndf2hf.synthesize` (every field but ``name``)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "name"}


@dataclass
class AnnealStrategyConf(StrategyConf):
    """Options shared by the annealing strategies: parallel chains (``ndf2hf.parallel``)."""

    chains: int = AnnealOptions.chains
    chain_mode: str = AnnealOptions.chain_mode
    swap_every: int = AnnealOptions.swap_every
    ladder_ratio: float = AnnealOptions.ladder_ratio


@dataclass
class BasicStrategyConf(AnnealStrategyConf):
    """Paper 2.2: a random point changes by a uniform amount."""

    name: str = "basic"


@dataclass
class ThetaStrategyConf(AnnealStrategyConf):
    """Paper 2.3: steer a facet toward the most under-filled theta bin."""

    name: str = "theta"


@dataclass
class PhiStrategyConf(AnnealStrategyConf):
    """Paper 2.4: as theta, within the phi sector of the point around the centre."""

    name: str = "phi"
    phi_sectors: int = AnnealOptions.phi_sectors


@dataclass
class ProjectionStrategyConf(StrategyConf):
    """Rank matching + least-squares integration (``ndf2hf.projection``)."""

    name: str = "projection"
    projection_iters: int = ProjectionOptions.projection_iters
    rtol: float = ProjectionOptions.rtol
    patience: int = ProjectionOptions.patience
    correlation_length: float = ProjectionOptions.correlation_length
    relaxation: float = ProjectionOptions.relaxation
    stretched_sectors: int = ProjectionOptions.stretched_sectors
    theta_res_deg: float = ProjectionOptions.theta_res_deg
    phi_sectors_fine: int = ProjectionOptions.phi_sectors_fine
    empirical_sectors: int = ProjectionOptions.empirical_sectors
    lattice_max_levels: float = ProjectionOptions.lattice_max_levels
    lattice_sweeps: int = ProjectionOptions.lattice_sweeps
    lattice_anneal_sweeps: int = ProjectionOptions.lattice_anneal_sweeps
    lattice_t_start: float = ProjectionOptions.lattice_t_start
    lattice_t_end: float = ProjectionOptions.lattice_t_end


@dataclass
class HybridStrategyConf(ProjectionStrategyConf):
    """Projection, then a guarded annealing polish of ``iterations`` moves (``ndf2hf.hybrid``);
    the guard's held-out bins are ``ndf.heldout_factor`` times finer, as the logged metrics'."""

    name: str = "hybrid"
    projection_iters: int = HybridOptions.projection_iters
    polish_strategy: str = HybridOptions.polish_strategy
    polish_refine: int = HybridOptions.polish_refine
    guard_patience: int = HybridOptions.guard_patience
    guard_every: Optional[int] = HybridOptions.guard_every
    polish_step: Optional[float] = HybridOptions.polish_step
    polish_schedule: Optional[str] = HybridOptions.polish_schedule  # a schedule name (null: greedy)


#: Option name -> schema. The YAML ``conf/strategy/<name>.yaml`` extends ``schema/strategy/<name>``.
STRATEGY_SCHEMAS: dict[str, type[StrategyConf]] = {
    "basic": BasicStrategyConf,
    "theta": ThetaStrategyConf,
    "phi": PhiStrategyConf,
    "projection": ProjectionStrategyConf,
    "hybrid": HybridStrategyConf,
}

#: Top-level keys that belong to some strategies only (logged and passed only for those).
STRATEGY_TOP_LEVEL_KEYS = ("iterations", "step_size", "schedule")


# --- schedule -----------------------------------------------------------------------------------
@dataclass
class ScheduleConf:
    """A temperature schedule of :data:`ndf2hf.SCHEDULES`; ``t0`` is the starting temperature
    (``constant`` allows 0: greedy descent). Defaults and checks are :mod:`ndf2hf.schedules`'."""

    name: str = MISSING
    t0: float = Schedule.t0

    def __post_init__(self):
        from ndf2hf import SCHEDULES, make_schedule

        _check_choice("schedule.name", self.name, sorted(SCHEDULES))
        try:
            make_schedule(self.name, **self.params())
        except ValueError as e:
            raise ValueError(f"schedule.{e}") from None

    def params(self) -> dict[str, Any]:
        """The keyword parameters for :func:`ndf2hf.make_schedule` (every field but ``name``)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "name"}


@dataclass
class GeometricScheduleConf(ScheduleConf):
    """``T_k = t0 * gamma**k``."""

    name: str = "geometric"
    gamma: float = Geometric.gamma


@dataclass
class LinearScheduleConf(ScheduleConf):
    """``T_k = t0 + (t_end - t0) * k / iterations``."""

    name: str = "linear"
    t_end: float = Linear.t_end


@dataclass
class LogarithmicScheduleConf(ScheduleConf):
    """``T_k = t0 * ln 2 / ln(k + 2)``."""

    name: str = "logarithmic"


@dataclass
class ConstantScheduleConf(ScheduleConf):
    """``T_k = t0`` (0: greedy)."""

    name: str = "constant"


SCHEDULE_SCHEMAS: dict[str, type[ScheduleConf]] = {
    "geometric": GeometricScheduleConf,
    "linear": LinearScheduleConf,
    "logarithmic": LogarithmicScheduleConf,
    "constant": ConstantScheduleConf,
}


# --- target -------------------------------------------------------------------------------------
@dataclass
class TargetConf:
    """A target kind of :data:`ndf2hf.targets.TARGETS`; subclasses add its parameters."""

    name: str = MISSING

    def __post_init__(self):
        from ndf2hf.targets import TARGETS

        _check_choice("target.name", self.name, sorted(TARGETS))


@dataclass
class HeightfieldTargetConf(TargetConf):
    """The NDF measured on a heightfield: read from ``path`` (``.npy`` or grayscale ``.png``) or,
    with ``path: null``, made by ``generator`` (the default: the paper's random 8x8 surface).

    ``boundary`` and ``dx`` (of the target's triangulation) follow the top-level keys when null.
    ``amplitude`` is passed to generators that take it (``uniform``, ``sinusoid``);
    ``generator_options`` holds any other generator parameters (e.g. ``correlation_length``).
    """

    name: str = "heightfield"
    path: Optional[str] = None
    height_scale: float = 1.0
    generator: str = "uniform"
    generator_resolution: int = 8
    generator_seed: int = 2024
    amplitude: float = 1.0
    generator_options: Dict[str, Any] = field(default_factory=dict)
    boundary: Optional[str] = None
    dx: Optional[float] = None

    def __post_init__(self):
        super().__post_init__()
        from ndf2hf.surfaces import GENERATORS

        if self.path is not None:
            if not isinstance(self.path, str) or not self.path.strip():
                raise ValueError(f"target.path must be a .npy or .png file (or null to generate), got {self.path!r}")
            _check_float("target.height_scale", self.height_scale, positive=True)
        else:
            _check_choice("target.generator", self.generator, sorted(GENERATORS))
            _check_int("target.generator_resolution", self.generator_resolution, lo=2, hi=MAX_RESOLUTION,
                       what=" (points per side of the generated target)")
            _check_int("target.generator_seed", self.generator_seed, lo=0)
            _check_float("target.amplitude", self.amplitude, positive=True)
        if self.boundary is not None:
            _check_choice("target.boundary", self.boundary, BOUNDARIES)
        if self.dx is not None:
            _check_float("target.dx", self.dx, positive=True, what=" (grid spacing)")


@dataclass
class MicrofacetTargetConf(TargetConf):
    """Analytic roughness ``alpha`` along x (columns), ``alpha_y`` along y (rows; null = ``alpha``)."""

    alpha: float = 0.5
    alpha_y: Optional[float] = None

    def __post_init__(self):
        super().__post_init__()
        _check_float("target.alpha", self.alpha, positive=True, what=" (roughness along x)")
        if self.alpha_y is not None:
            _check_float("target.alpha_y", self.alpha_y, positive=True, what=" (roughness along y) or null")


@dataclass
class BeckmannTargetConf(MicrofacetTargetConf):
    name: str = "beckmann"


@dataclass
class GGXTargetConf(MicrofacetTargetConf):
    name: str = "ggx"


@dataclass
class TabulatedTargetConf(TargetConf):
    """A table in the contract's CSV columns (``theta_lo_deg, theta_hi_deg, phi_lo_deg, phi_hi_deg,
    value``); the loss bins (``ndf.*``) must equal the table's or coarsen it."""

    name: str = "tabulated"
    path: str = MISSING

    def __post_init__(self):
        super().__post_init__()
        if not isinstance(self.path, str) or not self.path.strip():
            raise ValueError(f"target.path must be a CSV file, got {self.path!r}")


@dataclass
class MeasuredTargetConf(TargetConf):
    """A measured topography (``ndf2hf.targets.MeasuredTarget``): any 2-D file SurfaceTopography
    reads (AFM, optical profilers, ...), its spacing and unit from the file; ``detrend``: ``plane``
    (least-squares plane removed), ``none`` or ``curvature``."""

    name: str = "measured"
    path: str = MISSING
    detrend: str = "plane"

    def __post_init__(self):
        super().__post_init__()
        if not isinstance(self.path, str) or not self.path.strip():
            raise ValueError(f"target.path must be a topography file, got {self.path!r}")
        _check_choice("target.detrend", self.detrend, ["plane", "none", "curvature"])


TARGET_SCHEMAS: dict[str, type[TargetConf]] = {
    "heightfield": HeightfieldTargetConf,
    "measured": MeasuredTargetConf,
    "beckmann": BeckmannTargetConf,
    "ggx": GGXTargetConf,
    "tabulated": TabulatedTargetConf,
}


from .analysis import AnalysisConf  # noqa: E402 - the per-run analyses keep their own options


# --- top level ----------------------------------------------------------------------------------
@dataclass
class NDFConf:
    """Loss binning: ``theta_bins`` uniform bins over [0, theta_max] deg (steeper facets count in the
    last bin) times ``phi_bins`` over [0, 360);
    held-out metrics use ``heldout_factor`` times finer bins."""

    theta_bins: int = CommonOptions.theta_bins
    phi_bins: int = CommonOptions.phi_bins
    theta_max: float = CommonOptions.theta_max
    heldout_factor: int = HybridOptions.heldout_factor

    def __post_init__(self):
        _core_check("ndf.", CommonOptions, {"theta_bins": self.theta_bins, "phi_bins": self.phi_bins,
                                            "theta_max": self.theta_max})
        _check_int("ndf.heldout_factor", self.heldout_factor, lo=2, hi=64)


@dataclass
class MLflowConf:
    """Where runs go. ``tracking_uri: null`` means ``sqlite:///<project root>/mlflow.db``."""

    tracking_uri: Optional[str] = None
    experiment: str = "ndf2hf"

    def __post_init__(self):
        if self.tracking_uri is not None and (not isinstance(self.tracking_uri, str) or not self.tracking_uri.strip()):
            raise ValueError(f"mlflow.tracking_uri must be a tracking URI or null, got {self.tracking_uri!r}")
        if not isinstance(self.experiment, str) or not self.experiment.strip():
            raise ValueError(f"mlflow.experiment must be a non-empty name, got {self.experiment!r}")


@dataclass
class DebugConf:
    """Fault injection for testing the fault handling: ``fail_at_iteration`` makes the run raise
    once the solver has made at least that many moves (null: never)."""

    fail_at_iteration: Optional[int] = None

    def __post_init__(self):
        if self.fail_at_iteration is not None:
            _check_int("debug.fail_at_iteration", self.fail_at_iteration, lo=0)


@dataclass
class SynthesizeConfig:
    """The config of ``python -m pipelines.synthesize`` (``conf/config.yaml``)."""

    strategy: StrategyConf = MISSING
    schedule: ScheduleConf = MISSING
    target: TargetConf = MISSING
    resolution: int = CommonOptions.resolution
    iterations: int = AnnealOptions.iterations
    step_size: float = AnnealOptions.step_size
    seed: int = 0
    boundary: str = CommonOptions.boundary
    dx: Optional[float] = CommonOptions.dx
    dy: Optional[float] = CommonOptions.dy
    tolerance: float = CommonOptions.tolerance
    time_budget_s: Optional[float] = CommonOptions.time_budget_s
    ndf: NDFConf = field(default_factory=NDFConf)
    mlflow: MLflowConf = field(default_factory=MLflowConf)
    progress: bool = True
    record_points: int = CommonOptions.record_points
    checkpoint_every_s: Optional[float] = 60.0
    resume: Optional[str] = None
    relaunch: str = "skip_finished"
    threads: Optional[int] = None
    debug: DebugConf = field(default_factory=DebugConf)
    analysis: AnalysisConf = field(default_factory=AnalysisConf)

    def __post_init__(self):
        if self.checkpoint_every_s is not None:
            _check_float("checkpoint_every_s", self.checkpoint_every_s, positive=True,
                         what=" (seconds between checkpoints) or null")
        if self.resume is not None and (not isinstance(self.resume, str) or not self.resume.strip()):
            raise ValueError(f"resume must be an MLflow run id or null, got {self.resume!r}")
        _check_choice("relaunch", self.relaunch, ["skip_finished", "rerun"])
        if self.threads is not None:
            _check_int("threads", self.threads, lo=1, hi=1024, what=" (threads one job may use) or null")
        _core_check("", CommonOptions, {k: getattr(self, k) for k in (
            "resolution", "boundary", "dx", "dy", "tolerance", "time_budget_s", "record_points")})
        _core_check("", AnnealOptions, {"iterations": self.iterations, "step_size": self.step_size})
        _check_int("seed", self.seed, lo=0)

    def uses(self, key: str) -> bool:
        """Whether the run's strategy uses the top-level key ``key`` (``iterations``,
        ``step_size``, ``schedule``; every other key is used by every strategy)."""
        from ndf2hf.solvers import used_options

        return key not in STRATEGY_TOP_LEVEL_KEYS or key in used_options(self.strategy.name)


# --- report -------------------------------------------------------------------------------------
@dataclass
class ReportOptions:
    """``out``: output folder; ``filter``: an MLflow filter string (``params.strategy.name = 'phi'``,
    ...) ANDed with the selection of synthesis runs; ``sweep_id``: only that sweep's runs;
    ``threshold``: the MSE level for the "reached" column; ``max_curves``: at most this many mse
    curves are read for the figures; ``verify``: re-run this many sampled runs from their recorded
    commands and compare their heightfields bit for bit (``verify.csv``); ``render``: renders made
    at report time (Mitsuba 3, :mod:`pipelines.render`) of the best surfaces the report shows,
    ``auto`` (if Mitsuba is installed; else one logged line and no renders), ``on`` (required) or
    ``off``, ``render_pixels`` per side, ``render_spp`` samples per pixel, at most ``render_max``
    surfaces in all (the best of each set first)."""

    out: str = "report"
    filter: str = ""
    sweep_id: Optional[str] = None
    threshold: float = 1.0
    max_curves: int = 200
    verify: int = 0
    render: str = "auto"
    render_pixels: int = REPORT_PIXELS
    render_spp: int = REPORT_SPP
    render_max: int = 4

    def __post_init__(self):
        if not isinstance(self.out, str) or not self.out.strip():
            raise ValueError(f"report.out must be a folder path, got {self.out!r}")
        _check_float("report.threshold", self.threshold, positive=True, what=" (an MSE level)")
        _check_int("report.max_curves", self.max_curves, lo=1)
        _check_int("report.verify", self.verify, lo=0, what=" (runs to re-run and compare)")
        _check_choice("report.render", self.render, ["auto", "on", "off"])
        _check_int("report.render_pixels", self.render_pixels, lo=REPORT_PIXELS, hi=2048)
        _check_int("report.render_spp", self.render_spp, lo=1, hi=4096)
        _check_int("report.render_max", self.render_max, lo=0, what=" (surfaces rendered)")


@dataclass
class ReportConfig:
    """The config of ``python -m pipelines.report`` (``conf/report.yaml``)."""

    mlflow: MLflowConf = field(default_factory=MLflowConf)
    report: ReportOptions = field(default_factory=ReportOptions)


# --- tune ---------------------------------------------------------------------------------------
@dataclass
class TuneOptions:
    """The Optuna study of ``python -m pipelines.tune``: ``n_trials`` trials (TPE sampler seeded
    with ``sampler_seed``), each the mean ``best_mse`` over ``seeds`` of the synthesis config with
    the trial's ``schedule`` (one of ``schedules``), ``schedule.t0`` in ``t0`` (log), ``gamma`` in
    ``gamma`` (geometric only) and ``step_size`` in ``step_size`` (log)."""

    n_trials: int = 30
    sampler_seed: int = 0
    seeds: list = field(default_factory=lambda: [0, 1, 2])
    schedules: list = field(default_factory=lambda: ["geometric", "logarithmic", "linear", "constant"])
    t0: list = field(default_factory=lambda: [1e-3, 1e4])
    gamma: list = field(default_factory=lambda: [0.99, 0.99999])
    step_size: list = field(default_factory=lambda: [0.01, 1.0])

    def __post_init__(self):
        _check_int("tune.n_trials", self.n_trials, lo=1)
        if not self.seeds or not all(isinstance(x, int) and x >= 0 for x in self.seeds):
            raise ValueError(f"tune.seeds must be a non-empty list of non-negative integers, got {self.seeds!r}")
        from ndf2hf import SCHEDULES

        bad = [x for x in self.schedules if x not in SCHEDULES]
        if not self.schedules or bad:
            raise ValueError(f"tune.schedules must be a non-empty subset of {sorted(SCHEDULES)}, got {self.schedules!r}")
        for key, lo_min, hi_max in (("t0", 0.0, math.inf), ("gamma", 0.0, 1.0), ("step_size", 0.0, math.inf)):
            r = getattr(self, key)
            if (len(r) != 2 or not all(isinstance(v, (int, float)) for v in r)
                    or not (lo_min < r[0] <= r[1] <= hi_max)):
                raise ValueError(f"tune.{key} must be a range [low, high] with {lo_min:g} < low <= high"
                                 f"{' <= 1' if key == 'gamma' else ''}, got {r!r}")


@dataclass
class TuneConfig(SynthesizeConfig):
    """``python -m pipelines.tune``: a synthesis config (the base of every trial) plus ``tune``."""

    tune: TuneOptions = field(default_factory=TuneOptions)


@dataclass
class AmbiguityConfig:
    """``python -m pipelines.ambiguity``: ``common`` synthesis overrides shared by every surface,
    and one override list per surface in ``surfaces`` (at least 2)."""

    common: list = field(default_factory=list)
    surfaces: list = field(default_factory=list)
    mlflow: MLflowConf = field(default_factory=MLflowConf)

    def __post_init__(self):
        if not all(isinstance(o, str) for o in self.common):
            raise ValueError(f"common must be a list of synthesis overrides (strings), got {self.common!r}")
        if len(self.surfaces) < 2 or not all(isinstance(s, list) and all(isinstance(o, str) for o in s)
                                             for s in self.surfaces):
            raise ValueError("surfaces must be a list of at least 2 override lists, e.g. "
                             "[[strategy=projection, seed=0], [strategy=projection, seed=1]]")


def derived_strategy_schema(name: str) -> type[StrategyConf]:
    """The schema of a strategy that the core registers without one here: one field per option of
    its options class (:data:`ndf2hf.solvers.SOLVER_OPTIONS`), same defaults, except the options
    that are top-level keys (``iterations``, ``step_size``, ``schedule``) or ``ndf.heldout_factor``."""
    import typing
    from dataclasses import make_dataclass

    from ndf2hf.solvers import SOLVER_OPTIONS

    cls = SOLVER_OPTIONS[name]
    hints = typing.get_type_hints(cls)
    specs: list = [("name", str, field(default=name))]
    for f in fields(cls):
        if f.name in STRATEGY_TOP_LEVEL_KEYS or f.name == "heldout_factor":
            continue
        typ = hints.get(f.name, Any)
        specs.append((f.name, typ, field(default=f.default)))
    return make_dataclass(f"{name.title()}StrategyConf", specs, bases=(StrategyConf,))


def derived_target_schema(name: str) -> type[TargetConf] | None:
    """The schema of an analytic (microfacet) target the core registers without one here."""
    from dataclasses import make_dataclass

    from ndf2hf.targets import TARGETS, MicrofacetTarget

    cls = TARGETS[name]
    if not (isinstance(cls, type) and issubclass(cls, MicrofacetTarget)):
        return None
    return make_dataclass(f"{cls.__name__}Conf", [("name", str, field(default=name))], bases=(MicrofacetTargetConf,))


def _derive_missing_schemas() -> list[tuple[str, str]]:
    """Schemas for strategies and analytic targets of the core that have none here; returns the
    ``(group, name)`` pairs that also have no YAML file (registered as options directly)."""
    from ndf2hf.solvers import SOLVERS
    from ndf2hf.targets import TARGETS

    bare = []
    for name in SOLVERS:
        if name not in STRATEGY_SCHEMAS:
            STRATEGY_SCHEMAS[name] = derived_strategy_schema(name)
            if not (CONF_DIR / "strategy" / f"{name}.yaml").exists():
                bare.append(("strategy", name))
    for name in TARGETS:
        if name not in TARGET_SCHEMAS:
            schema = derived_target_schema(name)
            if schema is not None:
                TARGET_SCHEMAS[name] = schema
                if not (CONF_DIR / "target" / f"{name}.yaml").exists():
                    bare.append(("target", name))
    return bare


def register_configs() -> None:
    """Store every schema in Hydra's ConfigStore (idempotent). A strategy or analytic target of
    the core with no YAML file here is registered as a group option directly."""
    cs = ConfigStore.instance()
    bare = _derive_missing_schemas()
    cs.store(name="synthesize_schema", node=SynthesizeConfig)
    cs.store(name="report_schema", node=ReportConfig)
    cs.store(name="tune_schema", node=TuneConfig)
    cs.store(name="ambiguity_schema", node=AmbiguityConfig)
    for group, schemas in (("strategy", STRATEGY_SCHEMAS), ("schedule", SCHEDULE_SCHEMAS),
                           ("target", TARGET_SCHEMAS)):
        for name, node in schemas.items():
            cs.store(group=f"schema/{group}", name=name, node=node)
    for group, name in bare:
        cs.store(group=group, name=name, node=STRATEGY_SCHEMAS[name] if group == "strategy" else TARGET_SCHEMAS[name])


register_configs()
