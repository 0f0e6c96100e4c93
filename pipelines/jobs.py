"""From a composed config to validated core objects, and one-line errors for bad input.

:func:`prepare` turns a :class:`~pipelines.config.SynthesizeConfig` into a :class:`Job` (the target
object, its binned NDF, the schedule, the strategy options) so that every problem with the input
shows up *before* any MLflow run starts, as a :class:`ConfigError` whose message names the key or
file and what is allowed.

:func:`pipelines.cli.guard` calls :func:`prepare` for every job of a command line (all jobs of a
sweep) in the parent process, before Hydra launches anything.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
from hydra.errors import CompactHydraException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import MissingMandatoryValue, OmegaConfBaseException

from ndf2hf.solvers import used_options

from .config import (STRATEGY_TOP_LEVEL_KEYS, HeightfieldTargetConf, MeasuredTargetConf, SynthesizeConfig,
                     TabulatedTargetConf)

logger = logging.getLogger(__name__)

PROG = "ndf2hf-synthesize"


class ConfigError(CompactHydraException, ValueError):
    """Invalid input: the message (one line) names the key or file and what is allowed.

    A :class:`hydra.errors.CompactHydraException`, so Hydra reports it without a traceback when it
    ends a multirun job."""


def _one_line(msg: str) -> str:
    return " ".join(str(msg).split())


def describe_error(exc: BaseException) -> str:
    """A one-line description of a config, value or file error."""
    if isinstance(exc, MissingMandatoryValue):
        key = getattr(exc, "full_key", None)
        if key:
            return f"{key} is required (it has no default): set {key}=..."
    if isinstance(exc, OmegaConfBaseException):
        msg = getattr(exc, "msg", None) or str(exc).splitlines()[0]
        key = getattr(exc, "full_key", None)
        msg = msg.splitlines()[0] if msg else type(exc).__name__
        if key and key not in msg:
            msg = f"{key}: {msg}"
        return _one_line(msg)
    if isinstance(exc, OSError) and exc.filename is not None:
        return _one_line(f"{exc.filename}: {exc.strerror or exc}")
    return _one_line(str(exc) or type(exc).__name__)


def load_config(cfg: DictConfig, schema: type = SynthesizeConfig):
    """``OmegaConf.to_object(cfg)`` (running every range check), errors as :class:`ConfigError`."""
    try:
        conf = OmegaConf.to_object(cfg)
    except (ValueError, TypeError, OSError, OmegaConfBaseException) as e:
        raise ConfigError(describe_error(e)) from None
    if not isinstance(conf, schema):
        raise ConfigError(f"expected the {schema.__name__} config, got {type(conf).__name__}")
    return conf


@dataclass(frozen=True)
class Job:
    """Everything a synthesis run needs, built and validated from its config.

    Attributes:
        conf: the config object.
        target: the target object (``.ndf(theta_edges, phi_edges)``), passed as is to the solver.
        target_ndf: its NDF in the loss bins.
        theta_edges, phi_edges: the loss bins (degrees).
        schedule: the :class:`ndf2hf.schedules.Schedule`.
        strategy: the strategy name.
        strategy_options: the strategy's own keyword options for :func:`ndf2hf.synthesize`.
        target_heightfield: the heightfield a ``heightfield`` target was measured on, else None.
        dx, dy: the output spacing (``dx``/``dy`` or a measured target's own).
    """

    conf: SynthesizeConfig
    target: Any
    target_ndf: Any
    theta_edges: np.ndarray
    phi_edges: np.ndarray
    schedule: Any
    strategy: str
    strategy_options: dict
    target_heightfield: np.ndarray | None
    dx: float = 1.0
    dy: float = 1.0

    def synthesize_kwargs(self) -> dict:
        """Keyword arguments of :func:`ndf2hf.synthesize` besides ``target``, ``callback`` and
        ``rng``: the common options, the top-level keys the strategy uses, its own options."""
        c = self.conf
        kw: dict = dict(strategy=self.strategy, resolution=c.resolution, tolerance=c.tolerance,
                        boundary=c.boundary, dx=self.dx, dy=self.dy, theta_bins=c.ndf.theta_bins,
                        phi_bins=c.ndf.phi_bins, theta_max=c.ndf.theta_max,
                        time_budget_s=c.time_budget_s, record_points=c.record_points)
        if c.uses("iterations"):
            kw["iterations"] = c.iterations
        if c.uses("step_size"):
            kw["step_size"] = c.step_size
        if c.uses("schedule"):
            kw["schedule"] = self.schedule
        if "heldout_factor" in used_options(self.strategy):
            kw["heldout_factor"] = c.ndf.heldout_factor  # the guard judges on the logged held-out bins
        kw.update(self.strategy_options)
        return kw


def run_params(conf: SynthesizeConfig) -> dict[str, str]:
    """The resolved config flattened (``schedule.t0``, ...), without the top-level keys the run's
    strategy does not use (a projection run has no ``step_size`` or ``schedule.*``)."""
    import dataclasses

    from .tracking import flatten

    d = dataclasses.asdict(conf)
    for key in STRATEGY_TOP_LEVEL_KEYS:
        if not conf.uses(key):
            d.pop(key, None)
    return flatten(d)


def target_params(conf: SynthesizeConfig) -> tuple[str, dict, str]:
    """``(kind, params for make_target, key to name in errors)`` for the config's target."""
    t = conf.target
    if isinstance(t, HeightfieldTargetConf):
        boundary = t.boundary if t.boundary is not None else conf.boundary
        dx = t.dx if t.dx is not None else (conf.dx if conf.dx is not None else 1.0)
        if t.path is not None:
            path = os.path.abspath(os.path.expanduser(t.path))
            return "heightfield", {"path": path, "height_scale": t.height_scale, "boundary": boundary, "dx": dx}, "target.path"
        from ndf2hf.surfaces import generator_params

        allowed = generator_params(t.generator)
        params: dict[str, Any] = {"generator": t.generator, "resolution": t.generator_resolution,
                                  "seed": t.generator_seed, "boundary": boundary, "dx": dx}
        if "amplitude" in allowed:
            params["amplitude"] = t.amplitude
        elif t.amplitude != 1.0:
            raise ConfigError(
                f"target.amplitude is not a parameter of generator {t.generator!r} (it takes "
                f"{sorted(allowed)}; set those under target.generator_options)"
            )
        reserved = sorted(set(t.generator_options) & {"generator", "resolution", "seed", "amplitude", "boundary", "dx"})
        if reserved:
            raise ConfigError(
                f"target.generator_options must not set {reserved}: use target.generator, "
                "target.generator_resolution, target.generator_seed, target.amplitude, target.boundary, target.dx"
            )
        unknown = sorted(set(t.generator_options) - set(allowed))
        if unknown:
            raise ConfigError(
                f"target.generator_options: {unknown} are not parameters of generator {t.generator!r}; "
                f"allowed: {sorted(set(allowed) - {'amplitude', 'dx'})}"
            )
        params.update(t.generator_options)
        return "heightfield", params, "target.generator"
    if isinstance(t, TabulatedTargetConf):
        return "tabulated", {"path": os.path.abspath(os.path.expanduser(t.path))}, "target.path"
    if isinstance(t, MeasuredTargetConf):
        return "measured", {"path": os.path.abspath(os.path.expanduser(t.path)), "detrend": t.detrend}, "target.path"
    params = {k: v for k, v in dataclasses.asdict(t).items() if k != "name"}
    return t.name, params, "target"


def prepare(conf: SynthesizeConfig) -> Job:
    """Build and check the target, its binned NDF, the schedule and the strategy options.

    Raises:
        ConfigError: naming the key or file and what is allowed.
    """
    import ndf2hf
    from ndf2hf.targets import make_target

    kind, params, key = target_params(conf)
    try:
        target = make_target(kind, **params)
    except (ValueError, TypeError, OSError) as e:
        raise ConfigError(f"{key}: {describe_error(e)}") from None
    try:
        theta_edges, phi_edges = ndf2hf.uniform_edges(conf.ndf.theta_bins, conf.ndf.phi_bins,
                                                      theta_max=conf.ndf.theta_max)
    except ValueError as e:
        raise ConfigError(f"ndf: {describe_error(e)}") from None
    try:
        target_ndf = target.ndf(theta_edges, phi_edges)
    except ValueError as e:
        raise ConfigError(f"ndf.theta_bins/ndf.phi_bins do not fit the target: {describe_error(e)}") from None
    options = conf.strategy.options()
    if "phi_sectors" in options:
        sectors = np.linspace(0.0, 360.0, int(options["phi_sectors"]) + 1)
        try:
            target.ndf(theta_edges, sectors)
        except ValueError as e:
            raise ConfigError(f"strategy.phi_sectors does not fit the target: {describe_error(e)}") from None
    try:
        schedule = ndf2hf.make_schedule(conf.schedule.name, **conf.schedule.params())
    except ValueError as e:
        raise ConfigError(f"schedule: {describe_error(e)}") from None
    try:
        ndf2hf.solvers.check_solver(conf.strategy.name)
    except ValueError as e:
        raise ConfigError(f"strategy.name: {describe_error(e)}") from None
    try:
        dx, dy = ndf2hf.solvers.spacing(conf.strategy.name, target, conf.dx, conf.dy, theta_edges=theta_edges)
    except ValueError as e:
        raise ConfigError(f"dx, dy: {describe_error(e)}") from None
    conf = dataclasses.replace(conf, dx=dx, dy=dy)  # the run records the spacing it used
    h_target = getattr(target, "heightfield", None)
    return Job(dx=dx, dy=dy,
        conf=conf, target=target, target_ndf=target_ndf, theta_edges=theta_edges, phi_edges=phi_edges,
        schedule=schedule, strategy=conf.strategy.name, strategy_options=options,
        target_heightfield=None if h_target is None else np.asarray(h_target, dtype=np.float64),
    )


def prepare_from_dictconfig(cfg: DictConfig) -> Job:
    """:func:`load_config` then :func:`prepare`."""
    return prepare(load_config(cfg))
