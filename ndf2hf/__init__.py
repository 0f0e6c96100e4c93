"""ndf2hf: heightfields whose measured normal distribution function (NDF) matches a target.

The core is pure numerics: facets and NDF measurement (:mod:`ndf2hf.geometry`, :mod:`ndf2hf.ndf`),
targets (:mod:`ndf2hf.targets`), losses (:mod:`ndf2hf.metrics`), the annealer
(:mod:`ndf2hf.anneal`) and other solvers, dispatched by name through :func:`synthesize`.
"""

from .annealing import STRATEGIES as ANNEAL_STRATEGIES
from .annealing import AnnealState, anneal
from .metrics import evaluate, mse
from .ndf import NDF, measure_ndf, uniform_edges
from .result import CallbackState, History, SynthesisResult
from .schedules import SCHEDULES, make_schedule
from .solvers import SOLVERS, synthesize

__version__ = "0.1.0"

__all__ = [
    "ANNEAL_STRATEGIES", "AnnealState", "anneal", "evaluate", "mse", "NDF", "measure_ndf",
    "uniform_edges", "CallbackState", "History", "SynthesisResult", "SCHEDULES", "make_schedule", "SOLVERS", "synthesize",
]
