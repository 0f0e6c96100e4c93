"""Solver options: one typed dataclass per solver, one default and one range check per option.

This module is the single home of every solver option's default and allowed range:

- :class:`CommonOptions`: what every solver takes (grid, loss bins, stopping, recording);
- :class:`AnnealOptions`: the annealing strategies ``basic``, ``theta`` and ``phi``;
- :class:`ProjectionOptions`: ``projection``;
- :class:`HybridOptions`: ``hybrid`` (projection options, then the guarded annealing polish).

The solvers' keyword defaults read these classes (``step_size: float = AnnealOptions.step_size``)
and the solvers validate their options by building the dataclass (:func:`check`), so a value
outside its range raises ``ValueError`` naming the option and what is allowed, the same text in
the library and on the command line. The Hydra schemas in ``pipelines/config.py`` take their
defaults from here too, and a test proves they agree.

:data:`ndf2hf.solvers.SOLVER_OPTIONS` maps each strategy to its options class (a new solver keeps
its own options class in its own module): an option a strategy does not take is not a field of its class, so ``synthesize(..., strategy="projection", step_size=0.1)``
is an error, not silently ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Optional

BOUNDARIES = ("open", "periodic")
CHAIN_MODES = ("independent", "tempering")
POLISH_STRATEGIES = ("basic", "theta")


# --- checks (each raises ValueError naming the option and the allowed range; used by the pipelines'
# schemas too, so one wording) ----------------------------------------------------------------------
def check_int(name: str, v, *, lo: int, hi: int | None = None, what: str = "") -> None:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi is not None and v > hi):
        allowed = f"an integer >= {lo}" if hi is None else f"an integer from {lo} to {hi}"
        raise ValueError(f"{name} must be {allowed}{what}, got {v!r}")


def check_float(name: str, v, *, lo: float | None = None, lo_open: bool = False, hi: float | None = None,
           what: str = "") -> None:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if ok and lo is not None and not (v > lo if lo_open else v >= lo):
        ok = False
    if ok and hi is not None and not v <= hi:
        ok = False
    if not ok:
        if lo is not None and hi is not None:
            allowed = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
        elif lo is not None:
            allowed = "a positive finite number" if (lo == 0 and lo_open) else (
                "a non-negative finite number" if lo == 0 else f"a number {'>' if lo_open else '>='} {lo:g}")
        else:
            allowed = "a finite number"
        raise ValueError(f"{name} must be {allowed}{what}, got {v!r}")


def check_choice(name: str, v, choices) -> None:
    if v not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {v!r}")


# --- the options ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CommonOptions:
    """Options every solver takes.

    Attributes:
        resolution: points per side of the synthesised heightfield (``h`` has shape (n, n)).
        boundary: ``open`` ((n-1)^2 cells) or ``periodic`` (n^2 cells, the field tiles).
        dx, dy: grid spacing along x (columns) and y (rows). ``dx`` None: the target's own spacing
            when it has one (a measured target), else 1; ``dy`` None: likewise, else ``dx``.
        theta_bins, phi_bins: loss bins, uniform over theta_m in [0, theta_max] and phi_m in [0, 360).
        theta_max: the theta bins' upper edge in degrees (steeper facets count in the last bin).
        tolerance: stop as soon as the loss is at most this (0: only on an exact match).
        time_budget_s: stop after about this many seconds (None: no limit).
        record_points: the history holds about this many records.
    """

    resolution: int = 8
    boundary: str = "open"
    dx: Optional[float] = None
    dy: Optional[float] = None
    theta_bins: int = 9
    phi_bins: int = 1
    theta_max: float = 90.0
    tolerance: float = 0.0
    time_budget_s: Optional[float] = None
    record_points: int = 2000

    def __post_init__(self):
        check_int("resolution", self.resolution, lo=2, hi=MAX_RESOLUTION, what=" (points per side)")
        check_choice("boundary", self.boundary, BOUNDARIES)
        for name in ("dx", "dy"):
            if getattr(self, name) is not None:
                check_float(name, getattr(self, name), lo=0, lo_open=True, what=" (grid spacing) or None")
        check_int("theta_bins", self.theta_bins, lo=1, hi=MAX_BINS)
        check_float("theta_max", self.theta_max, lo=0, lo_open=True, hi=90.0, what=" (degrees)")
        check_int("phi_bins", self.phi_bins, lo=1, hi=MAX_BINS)
        check_float("tolerance", self.tolerance, lo=0, what=" (stop once the MSE is at most this)")
        if self.time_budget_s is not None:
            check_float("time_budget_s", self.time_budget_s, lo=0, lo_open=True, what=" (seconds) or None")
        check_int("record_points", self.record_points, lo=1, hi=100_000)


@dataclass(frozen=True)
class AnnealOptions:
    """The annealing strategies' own options (paper sections 2.2-2.4, plus parallel chains).

    Attributes:
        iterations: moves to make.
        step_size: the maximum height change of one move.
        schedule: a :class:`ndf2hf.schedules.Schedule` or a schedule name (its defaults).
        phi_sectors: sectors around the centre (``phi`` strategy only).
        chains: chains run in parallel threads; the best chain's heightfield is returned.
        chain_mode: ``independent`` or ``tempering`` (a temperature ladder up to ``ladder_ratio``
            times hotter; neighbours swap every ``swap_every`` moves).
    """

    iterations: int = 1000
    step_size: float = 0.5
    schedule: Any = "geometric"
    phi_sectors: int = 4
    chains: int = 1
    chain_mode: str = "independent"
    swap_every: int = 10_000
    ladder_ratio: float = 10.0

    def __post_init__(self):
        check_int("iterations", self.iterations, lo=0, what=" (moves to make)")
        check_float("step_size", self.step_size, lo=0, lo_open=True, what=" (the maximum height change per move)")
        check_int("phi_sectors", self.phi_sectors, lo=1, hi=360, what=" (sectors around the centre)")
        check_int("chains", self.chains, lo=1, hi=64, what=" (parallel annealing chains)")
        check_choice("chain_mode", self.chain_mode, CHAIN_MODES)
        check_int("swap_every", self.swap_every, lo=1, what=" (moves between tempering swaps)")
        check_float("ladder_ratio", self.ladder_ratio, lo=1.0, what=" (hottest / coldest chain temperature)")


@dataclass(frozen=True)
class ProjectionOptions:
    """Rank matching of facet slopes + least-squares integration (:mod:`ndf2hf.projection`).

    Attributes:
        projection_iters: at most this many projection iterations.
        rtol, patience: stop once the loss improved by less than ``rtol`` (relative) for
            ``patience`` iterations in a row.
        correlation_length: of the Gaussian random starting surface, in cells.
        relaxation: ``h <- h + relaxation * (P(h) - h)``; 1 is plain alternating projection.
        stretched_sectors: azimuth sectors of the 2-D matching of heavy-tailed anisotropic lobes (GGX;
            light-tailed ones, Beckmann, use sliced optimal transport).
        empirical_sectors: azimuth runs of the matching to a target's own facets (measured
            targets) when ``phi_bins > 1``.
        theta_res_deg: resolution of the target's theta quantile table, in degrees.
        phi_sectors_fine: azimuth sectors of the quantile table of other 2-D targets.
        lattice_max_levels: put a periodic output on a measured target's height lattice
            (:mod:`ndf2hf.lattice`) when the target's RMS edge difference is at most this many height
            quanta (heights stored in coarse steps); 0: never.
        lattice_sweeps: at most this many greedy one-quantum sweeps on the lattice (after the annealing).
        lattice_anneal_sweeps: sweeps of simulated annealing on the lattice before the greedy ones
            (:func:`ndf2hf.lattice.lattice_match`; 0: greedy only, as before).
        lattice_t_start, lattice_t_end: the annealing temperature's factor on the first and the last
            annealed sweep, in units of the sweep before's median positive move cost
            (:func:`ndf2hf.lattice.anneal_temperatures`).
    """

    projection_iters: int = 100
    rtol: float = 1e-3
    patience: int = 3
    correlation_length: float = 4.0
    relaxation: float = 1.0
    stretched_sectors: int = 16
    theta_res_deg: float = 0.05
    phi_sectors_fine: int = 72
    empirical_sectors: int = 64
    lattice_max_levels: float = 32.0
    lattice_sweeps: int = 50
    lattice_anneal_sweeps: int = 60
    lattice_t_start: float = 16.0
    lattice_t_end: float = 0.05

    def __post_init__(self):
        check_int("projection_iters", self.projection_iters, lo=0)
        check_float("lattice_max_levels", self.lattice_max_levels, lo=0)
        check_int("lattice_sweeps", self.lattice_sweeps, lo=0)
        check_int("lattice_anneal_sweeps", self.lattice_anneal_sweeps, lo=0)
        check_float("lattice_t_start", self.lattice_t_start, lo=0, lo_open=True)
        check_float("lattice_t_end", self.lattice_t_end, lo=0, lo_open=True, hi=self.lattice_t_start)
        check_float("rtol", self.rtol, lo=0)
        check_int("patience", self.patience, lo=1)
        check_float("correlation_length", self.correlation_length, lo=0, lo_open=True,
               what=" (of the starting surface, in cells)")
        check_float("relaxation", self.relaxation, lo=0, lo_open=True, hi=2.0)
        check_int("stretched_sectors", self.stretched_sectors, lo=1, hi=3600)
        check_float("theta_res_deg", self.theta_res_deg, lo=0, lo_open=True, hi=10.0)
        check_int("phi_sectors_fine", self.phi_sectors_fine, lo=1, hi=3600)
        check_int("empirical_sectors", self.empirical_sectors, lo=1, hi=3600)


@dataclass(frozen=True)
class HybridOptions(ProjectionOptions):
    """Projection, then a guarded annealing polish of ``iterations`` moves (:mod:`ndf2hf.hybrid`).

    Attributes:
        iterations: maximum annealing moves of the polish.
        projection_iters: maximum projection iterations (other projection options as there).
        polish_strategy: annealing strategy of the polish (``basic`` or ``theta``).
        polish_step: maximum height change per polish move (None: a tenth of the RMS edge
            slope of the projected surface).
        polish_schedule: a schedule or name (None: greedy, ``Constant(0)``).
        polish_refine: the polish optimises bins this many times finer than the loss bins.
        guard_every: moves between held-out checks (None: the number of points, at least 2^16).
        guard_patience: checks without held-out improvement before the polish stops.
        heldout_factor: the guard's held-out bins are this many times finer than the loss bins
            (the pipeline passes ``ndf.heldout_factor``, so the guard and the logged held-out
            metrics use the same bins).
    """

    projection_iters: int = 60
    iterations: int = 1000
    polish_strategy: str = "basic"
    polish_step: Optional[float] = None
    polish_schedule: Any = None
    polish_refine: int = 2
    guard_every: Optional[int] = None
    guard_patience: int = 2
    heldout_factor: int = 4

    def __post_init__(self):
        super().__post_init__()
        check_int("iterations", self.iterations, lo=0, what=" (polish moves)")
        check_choice("polish_strategy", self.polish_strategy, POLISH_STRATEGIES)
        if self.polish_step is not None:
            check_float("polish_step", self.polish_step, lo=0, lo_open=True)
        check_int("polish_refine", self.polish_refine, lo=1, hi=3, what=" (polish bins per loss bin)")
        if self.guard_every is not None:
            check_int("guard_every", self.guard_every, lo=1)
        check_int("guard_patience", self.guard_patience, lo=1)
        check_int("heldout_factor", self.heldout_factor, lo=2, hi=64)
        if self.heldout_factor <= self.polish_refine:
            raise ValueError(f"heldout_factor ({self.heldout_factor}) must exceed polish_refine "
                             f"({self.polish_refine}): the guard must judge on bins the polish did not fit")


# Generous upper bounds: they catch typos (an extra zero or three), not real experiments.
MAX_RESOLUTION = 4096
MAX_BINS = 3600

#: Options of a strategy's class that only some of its strategies use.
STRATEGY_ONLY = {"phi_sectors": ("phi",)}


def option_names(cls) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls))


def defaults(cls) -> dict[str, Any]:
    """``{option: default}`` of an options class."""
    return {f.name: f.default for f in fields(cls)}


__all__ = ["CommonOptions", "AnnealOptions", "ProjectionOptions", "HybridOptions", "defaults",
           "option_names", "BOUNDARIES", "check_int", "check_float",
           "check_choice"]
