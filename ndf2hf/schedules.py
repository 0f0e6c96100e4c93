"""Temperature schedules for the annealer, by name.

Each schedule gives the temperature at iteration ``k`` in closed form (``T_k``), so a run's result
does not depend on how it is cut into chunks or resumed. The kernel evaluates the same formula
(:func:`ndf2hf.kernels.temperature`); :meth:`Schedule.temperature` is its NumPy twin.

- ``geometric``: ``T_k = t0 * gamma**k`` (the seed paper: T is multiplied by gamma every iteration).
- ``linear``: ``T_k = t0 + (t_end - t0) * k / iterations``.
- ``logarithmic``: ``T_k = t0 * ln(2) / ln(k + 2)`` (the classic slow schedule; ``T_0 = t0``).
- ``constant``: ``T_k = t0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np


def _check_t(name: str, value: float, *, allow_zero: bool) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        need = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be a {need} finite temperature, got {value!r}")
    return v


@dataclass(frozen=True)
class Schedule:
    """Base class: subclasses set ``name`` and ``code`` and implement :meth:`temperature`."""

    t0: float = 1000.0

    name = "schedule"
    code = -1

    def __post_init__(self):
        object.__setattr__(self, "t0", _check_t("t0", self.t0, allow_zero=False))

    def kernel_params(self, iterations: int) -> np.ndarray:
        """``[t0, p1, p2]`` as the kernel reads them."""
        raise NotImplementedError

    def temperature(self, k, iterations: int) -> np.ndarray:
        """``T_k`` for iteration(s) ``k`` of a run of ``iterations`` moves."""
        raise NotImplementedError

    def params(self) -> dict:
        return {"name": self.name, **{f.name: getattr(self, f.name) for f in fields(self)}}


@dataclass(frozen=True)
class Geometric(Schedule):
    gamma: float = 0.99
    name = "geometric"
    code = 0

    def __post_init__(self):
        super().__post_init__()
        g = float(self.gamma)
        if not (0.0 < g <= 1.0):
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma!r}")
        object.__setattr__(self, "gamma", g)

    def kernel_params(self, iterations):
        return np.array([self.t0, self.gamma, 0.0])

    def temperature(self, k, iterations):
        return self.t0 * np.power(self.gamma, np.asarray(k, dtype=np.float64))


@dataclass(frozen=True)
class Linear(Schedule):
    t_end: float = 0.0
    name = "linear"
    code = 1

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "t_end", _check_t("t_end", self.t_end, allow_zero=True))

    def kernel_params(self, iterations):
        return np.array([self.t0, self.t_end, float(max(iterations, 1))])

    def temperature(self, k, iterations):
        k = np.asarray(k, dtype=np.float64)
        return np.maximum(self.t0 + (self.t_end - self.t0) * (k / float(max(iterations, 1))), 0.0)


@dataclass(frozen=True)
class Logarithmic(Schedule):
    name = "logarithmic"
    code = 2

    def kernel_params(self, iterations):
        return np.array([self.t0, 0.0, 0.0])

    def temperature(self, k, iterations):
        return self.t0 * math.log(2.0) / np.log(np.asarray(k, dtype=np.float64) + 2.0)


@dataclass(frozen=True)
class Constant(Schedule):
    """``T_k = t0``; ``t0 = 0`` is greedy descent (only non-worsening moves are accepted)."""

    name = "constant"
    code = 3

    def __post_init__(self):
        object.__setattr__(self, "t0", _check_t("t0", self.t0, allow_zero=True))

    def kernel_params(self, iterations):
        return np.array([self.t0, 0.0, 0.0])

    def temperature(self, k, iterations):
        return np.full(np.shape(k), self.t0, dtype=np.float64)


SCHEDULES: dict[str, type[Schedule]] = {
    "geometric": Geometric,
    "linear": Linear,
    "logarithmic": Logarithmic,
    "constant": Constant,
}


def make_schedule(schedule: Schedule | str = "geometric", **params) -> Schedule:
    """A :class:`Schedule` from a name and its parameters (unknown parameters are an error)."""
    if isinstance(schedule, Schedule):
        if params:
            raise ValueError("pass either a Schedule instance or a name with parameters, not both")
        return schedule
    if schedule not in SCHEDULES:
        raise ValueError(f"unknown schedule {schedule!r}; choose one of {sorted(SCHEDULES)}")
    cls = SCHEDULES[schedule]
    allowed = {f.name for f in fields(cls)}
    unknown = sorted(set(params) - allowed)
    if unknown:
        raise ValueError(f"schedule {schedule!r} takes {sorted(allowed)}, not {unknown}")
    return cls(**params)
