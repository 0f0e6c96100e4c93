"""Every solver by name: :func:`synthesize` dispatches on ``strategy``.

All solvers take the target first and the same keyword-only core options (``resolution``, ``x0``,
``iterations``, ``step_size``, ``schedule``, ``tolerance``, ``boundary``, ``dx``, ``theta_bins``,
``phi_bins``, ``rng``, ``callback``, ``time_budget_s``, ``record_points``) plus options of their own,
and return a :class:`~ndf2hf.result.SynthesisResult`.
"""

from __future__ import annotations

from .annealing import anneal
from .hybrid import hybrid
from .projection import project
from .result import SynthesisResult

SOLVERS = {
    "basic": anneal,
    "theta": anneal,
    "phi": anneal,
    "projection": project,
    "hybrid": hybrid,
}


def check_solver(strategy: str) -> str:
    if strategy not in SOLVERS:
        raise ValueError(f"unknown strategy {strategy!r}; choose one of {sorted(SOLVERS)}")
    return strategy


def synthesize(target, *, strategy: str = "basic", **options) -> SynthesisResult:
    """Synthesise a heightfield for ``target`` with the solver named ``strategy``."""
    return SOLVERS[check_solver(strategy)](target, strategy=strategy, **options)
