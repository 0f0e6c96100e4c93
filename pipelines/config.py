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

#: The folder holding ``conf/``: the default MLflow store is ``sqlite:///<PROJECT_ROOT>/mlflow.db``.
PROJECT_ROOT = Path(__file__).resolve().parent.parent
CONF_DIR = PROJECT_ROOT / "conf"

BOUNDARIES = ("open", "periodic")

# Generous upper bounds: they catch typos (an extra zero or three), not real experiments.
MAX_RESOLUTION = 4096
MAX_BINS = 3600


# --- checks -------------------------------------------------------------------------------------
def _check_int(key: str, value, *, lo: int, hi: int | None = None, what: str = "") -> None:
    """Raise ValueError unless ``lo <= value (<= hi)``; the message names ``key`` and the range."""
    if isinstance(value, bool) or not isinstance(value, int) or value < lo or (hi is not None and value > hi):
        allowed = f"an integer >= {lo}" if hi is None else f"an integer from {lo} to {hi}"
        raise ValueError(f"{key} must be {allowed}{what}, got {value!r}")


def _check_float(key: str, value, *, positive: bool = False, nonneg: bool = False,
                 upper: float | None = None, upper_closed: bool = True, what: str = "") -> None:
    """Raise ValueError unless ``value`` is a finite number in the stated range."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and positive and not value > 0:
        ok = False
    if ok and nonneg and not value >= 0:
        ok = False
    if ok and upper is not None and not (value <= upper if upper_closed else value < upper):
        ok = False
    if not ok:
        if positive and upper is not None:
            allowed = f"a number in (0, {upper:g}{']' if upper_closed else ')'}"
        elif positive:
            allowed = "a positive finite number"
        elif nonneg:
            allowed = "a non-negative finite number"
        else:
            allowed = "a finite number"
        raise ValueError(f"{key} must be {allowed}{what}, got {value!r}")


def _check_choice(key: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"{key} must be one of {list(choices)}, got {value!r}")


# --- strategy -----------------------------------------------------------------------------------
@dataclass
class StrategyConf:
    """A solver of :data:`ndf2hf.SOLVERS` by ``name``; subclasses add the solver's own options."""

    name: str = MISSING

    def __post_init__(self):
        from ndf2hf import SOLVERS

        _check_choice("strategy.name", self.name, sorted(SOLVERS))

    def options(self) -> dict[str, Any]:
        """The keyword options for :func:`ndf2hf.synthesize` (every field but ``name``)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "name"}


@dataclass
class AnnealStrategyConf(StrategyConf):
    """Options shared by the annealing strategies: parallel chains (``ndf2hf.parallel``)."""

    chains: int = 1
    chain_mode: str = "independent"
    swap_every: int = 10000
    ladder_ratio: float = 10.0

    def __post_init__(self):
        super().__post_init__()
        _check_int("strategy.chains", self.chains, lo=1, hi=64, what=" (parallel annealing chains)")
        _check_choice("strategy.chain_mode", self.chain_mode, ["independent", "tempering"])
        _check_int("strategy.swap_every", self.swap_every, lo=1, what=" (moves between tempering swaps)")
        _check_float("strategy.ladder_ratio", self.ladder_ratio, positive=True,
                     what=" (hottest / coldest chain temperature, >= 1)")
        if self.ladder_ratio < 1:
            raise ValueError(f"strategy.ladder_ratio must be >= 1, got {self.ladder_ratio!r}")


@dataclass
class BasicStrategyConf(AnnealStrategyConf):
    """Paper 2.2: a random point changes by a uniform amount."""

    name: str = "basic"


@dataclass
class ThetaStrategyConf(AnnealStrategyConf):
    """Paper 2.3: steer a facet toward the most under-filled theta bin."""

    name: str = "theta"


@dataclass
class ProjectionStrategyConf(StrategyConf):
    """Rank matching + least-squares integration (``ndf2hf.projection``)."""

    name: str = "projection"
    projection_iters: int = 100
    rtol: float = 1e-3
    patience: int = 3
    correlation_length: float = 4.0
    relaxation: float = 1.0
    stretched_sectors: int = 16

    def __post_init__(self):
        super().__post_init__()
        _check_int("strategy.projection_iters", self.projection_iters, lo=0)
        _check_float("strategy.rtol", self.rtol, nonneg=True)
        _check_int("strategy.patience", self.patience, lo=1)
        _check_float("strategy.correlation_length", self.correlation_length, positive=True,
                     what=" (of the starting surface, in cells)")
        _check_float("strategy.relaxation", self.relaxation, positive=True, upper=2.0)
        _check_int("strategy.stretched_sectors", self.stretched_sectors, lo=1, hi=3600)


@dataclass
class HybridStrategyConf(ProjectionStrategyConf):
    """Projection, then a guarded annealing polish of ``iterations`` moves (``ndf2hf.hybrid``)."""

    name: str = "hybrid"
    projection_iters: int = 60
    polish_strategy: str = "basic"
    polish_refine: int = 2
    guard_patience: int = 2
    guard_every: Optional[int] = None
    polish_step: Optional[float] = None

    def __post_init__(self):
        super().__post_init__()
        _check_choice("strategy.polish_strategy", self.polish_strategy, ["basic", "theta"])
        _check_int("strategy.polish_refine", self.polish_refine, lo=1, hi=3,
                   what=" (polish bins per loss bin; below the held-out factor)")
        _check_int("strategy.guard_patience", self.guard_patience, lo=1)
        if self.guard_every is not None:
            _check_int("strategy.guard_every", self.guard_every, lo=1)
        if self.polish_step is not None:
            _check_float("strategy.polish_step", self.polish_step, positive=True)


@dataclass
class PhiStrategyConf(AnnealStrategyConf):
    """Paper 2.4: as theta, within the phi sector of the point around the centre."""

    name: str = "phi"
    phi_sectors: int = 4

    def __post_init__(self):
        super().__post_init__()
        _check_int("strategy.phi_sectors", self.phi_sectors, lo=1, hi=360,
                   what=" (sectors around the centre)")


#: Option name -> schema. The YAML ``conf/strategy/<name>.yaml`` extends ``schema/strategy/<name>``.
STRATEGY_SCHEMAS: dict[str, type[StrategyConf]] = {
    "basic": BasicStrategyConf,
    "theta": ThetaStrategyConf,
    "phi": PhiStrategyConf,
    "projection": ProjectionStrategyConf,
    "hybrid": HybridStrategyConf,
}


# --- schedule -----------------------------------------------------------------------------------
@dataclass
class ScheduleConf:
    """A temperature schedule of :data:`ndf2hf.SCHEDULES`; ``t0`` is the starting temperature."""

    name: str = MISSING
    t0: float = 1000.0

    def __post_init__(self):
        from ndf2hf import SCHEDULES

        _check_choice("schedule.name", self.name, sorted(SCHEDULES))
        _check_float("schedule.t0", self.t0, positive=True, what=" (the starting temperature)")

    def params(self) -> dict[str, Any]:
        """The keyword parameters for :func:`ndf2hf.make_schedule` (every field but ``name``)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "name"}


@dataclass
class GeometricScheduleConf(ScheduleConf):
    """``T_k = t0 * gamma**k``."""

    name: str = "geometric"
    gamma: float = 0.99

    def __post_init__(self):
        super().__post_init__()
        _check_float("schedule.gamma", self.gamma, positive=True, upper=1.0,
                     what=" (the factor applied to the temperature every iteration)")


@dataclass
class LinearScheduleConf(ScheduleConf):
    """``T_k = t0 + (t_end - t0) * k / iterations``."""

    name: str = "linear"
    t_end: float = 0.0

    def __post_init__(self):
        super().__post_init__()
        _check_float("schedule.t_end", self.t_end, nonneg=True, what=" (the final temperature)")


@dataclass
class LogarithmicScheduleConf(ScheduleConf):
    """``T_k = t0 * ln 2 / ln(k + 2)``."""

    name: str = "logarithmic"


@dataclass
class ConstantScheduleConf(ScheduleConf):
    """``T_k = t0``."""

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


TARGET_SCHEMAS: dict[str, type[TargetConf]] = {
    "heightfield": HeightfieldTargetConf,
    "beckmann": BeckmannTargetConf,
    "ggx": GGXTargetConf,
    "tabulated": TabulatedTargetConf,
}


# --- top level ----------------------------------------------------------------------------------
@dataclass
class NDFConf:
    """Loss binning: ``theta_bins`` uniform bins over [0, 90] deg times ``phi_bins`` over [0, 360);
    held-out metrics use ``heldout_factor`` times finer bins."""

    theta_bins: int = 9
    phi_bins: int = 1
    heldout_factor: int = 4

    def __post_init__(self):
        _check_int("ndf.theta_bins", self.theta_bins, lo=1, hi=MAX_BINS)
        _check_int("ndf.phi_bins", self.phi_bins, lo=1, hi=MAX_BINS)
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
class AnalysisConf:
    """What each run measures on its heightfield besides the NDF (``ndf2hf.masking``,
    ``pipelines.render``, ``ndf2hf.mesh``).

    ``masking``: ray-cast masking against the target's Smith G1 (periodic runs only) on incidences
    0..85 degrees every ``masking_theta_step`` at azimuths ``masking_phi``, with ``masking_samples``
    points (null: the module's default). ``render``: ``auto`` (if Mitsuba is installed), ``on``
    (required) or ``off``; ``render_spp`` samples per pixel, ``render_pixels`` per side.
    ``mesh``: export the heightfield as ``ply``, ``obj`` or ``none``.
    """

    masking: bool = True
    masking_theta_step: float = 5.0
    masking_phi: list = field(default_factory=lambda: [0.0, 45.0, 90.0])
    masking_samples: Optional[int] = None
    render: str = "auto"
    render_spp: int = 16
    render_pixels: int = 64
    mesh: str = "ply"

    def __post_init__(self):
        _check_float("analysis.masking_theta_step", self.masking_theta_step, positive=True, upper=85.0)
        if not self.masking_phi or not all(isinstance(v, (int, float)) for v in self.masking_phi):
            raise ValueError(f"analysis.masking_phi must be a non-empty list of azimuths in degrees, got {self.masking_phi!r}")
        if self.masking_samples is not None:
            _check_int("analysis.masking_samples", self.masking_samples, lo=1)
        _check_choice("analysis.render", self.render, ["auto", "on", "off"])
        _check_int("analysis.render_spp", self.render_spp, lo=1, hi=4096)
        _check_int("analysis.render_pixels", self.render_pixels, lo=4, hi=2048)
        _check_choice("analysis.mesh", self.mesh, ["ply", "obj", "none"])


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
    resolution: int = 8
    iterations: int = 1000
    step_size: float = 0.5
    seed: int = 0
    boundary: str = "open"
    dx: float = 1.0
    tolerance: float = 0.0
    time_budget_s: Optional[float] = None
    ndf: NDFConf = field(default_factory=NDFConf)
    mlflow: MLflowConf = field(default_factory=MLflowConf)
    progress: bool = True
    record_points: int = 2000
    checkpoint_every_s: Optional[float] = 60.0
    resume: Optional[str] = None
    debug: DebugConf = field(default_factory=DebugConf)
    analysis: AnalysisConf = field(default_factory=AnalysisConf)

    def __post_init__(self):
        if self.checkpoint_every_s is not None:
            _check_float("checkpoint_every_s", self.checkpoint_every_s, positive=True,
                         what=" (seconds between checkpoints) or null")
        if self.resume is not None and (not isinstance(self.resume, str) or not self.resume.strip()):
            raise ValueError(f"resume must be an MLflow run id or null, got {self.resume!r}")
        _check_int("resolution", self.resolution, lo=2, hi=MAX_RESOLUTION, what=" (points per side)")
        _check_int("iterations", self.iterations, lo=0, what=" (moves to make)")
        _check_float("step_size", self.step_size, positive=True, what=" (the maximum height change per move)")
        _check_int("seed", self.seed, lo=0)
        _check_choice("boundary", self.boundary, BOUNDARIES)
        _check_float("dx", self.dx, positive=True, what=" (grid spacing)")
        _check_float("tolerance", self.tolerance, nonneg=True, what=" (stop once the MSE is at most this)")
        if self.time_budget_s is not None:
            _check_float("time_budget_s", self.time_budget_s, positive=True, what=" (seconds) or null")
        _check_int("record_points", self.record_points, lo=1, hi=100_000)


# --- report -------------------------------------------------------------------------------------
@dataclass
class ReportOptions:
    """``out``: output folder; ``filter``: an MLflow filter string (``params.strategy.name = 'phi'``,
    ...) ANDed with the selection of synthesis runs; ``sweep_id``: only that sweep's runs;
    ``threshold``: the MSE level for the "reached" column; ``max_curves``: at most this many mse
    curves are read for the figures; ``verify``: re-run this many sampled runs from their recorded
    commands and compare their heightfields bit for bit (``verify.csv``)."""

    out: str = "report"
    filter: str = ""
    sweep_id: Optional[str] = None
    threshold: float = 1.0
    max_curves: int = 200
    verify: int = 0

    def __post_init__(self):
        if not isinstance(self.out, str) or not self.out.strip():
            raise ValueError(f"report.out must be a folder path, got {self.out!r}")
        _check_float("report.threshold", self.threshold, positive=True, what=" (an MSE level)")
        _check_int("report.max_curves", self.max_curves, lo=1)
        _check_int("report.verify", self.verify, lo=0, what=" (runs to re-run and compare)")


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


def register_configs() -> None:
    """Store every schema in Hydra's ConfigStore (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="synthesize_schema", node=SynthesizeConfig)
    cs.store(name="report_schema", node=ReportConfig)
    cs.store(name="tune_schema", node=TuneConfig)
    cs.store(name="ambiguity_schema", node=AmbiguityConfig)
    for group, schemas in (("strategy", STRATEGY_SCHEMAS), ("schedule", SCHEDULE_SCHEMAS),
                           ("target", TARGET_SCHEMAS)):
        for name, node in schemas.items():
            cs.store(group=f"schema/{group}", name=name, node=node)


register_configs()
