"""Every solver by name: :func:`synthesize` checks the options and dispatches on ``strategy``.

All solvers take the target first and keyword-only options: the common ones
(:class:`ndf2hf.options.CommonOptions`) plus their own (:data:`SOLVER_OPTIONS`),
and ``x0``, ``rng``, ``callback`` (and ``resume``/``workers`` for annealing, explicit
``theta_edges``/``phi_edges`` for all). They return a :class:`~ndf2hf.result.SynthesisResult`.

To add a solver: write ``ndf2hf/<name>.py`` with its function (keyword-only options, their defaults
read from a frozen options dataclass in the same module, checked in ``__post_init__``) and add
one line to :data:`SOLVERS` and one to :data:`SOLVER_OPTIONS` here. The command line derives its
``strategy=<name>`` schema from the options class (:mod:`pipelines.config`).
"""

from __future__ import annotations

from .annealing import anneal
from .hybrid import hybrid
from .options import AnnealOptions, HybridOptions, ProjectionOptions
from .options import check as check_options
from .projection import project
from .result import SynthesisResult

#: strategy -> solver function.
SOLVERS = {
    "basic": anneal,
    "theta": anneal,
    "phi": anneal,
    "projection": project,
    "hybrid": hybrid,
}

#: strategy -> the class of its own options (beside :class:`ndf2hf.options.CommonOptions`).
SOLVER_OPTIONS: dict[str, type] = {
    "basic": AnnealOptions,
    "theta": AnnealOptions,
    "phi": AnnealOptions,
    "projection": ProjectionOptions,
    "hybrid": HybridOptions,
}

#: Arguments that are not options (no default to keep in one place, not logged as params).
RUN_ARGUMENTS = ("x0", "rng", "callback", "resume", "workers", "theta_edges", "phi_edges")


def check_solver(strategy: str) -> str:
    if strategy not in SOLVERS:
        raise ValueError(f"unknown strategy {strategy!r}; choose one of {sorted(SOLVERS)}")
    return strategy


def synthesize(target, *, strategy: str = "basic", **options) -> SynthesisResult:
    """Synthesise a heightfield for ``target`` with the solver named ``strategy``.

    ``options`` are checked first: an option the strategy does not take, or a value outside its
    range, raises ``ValueError`` naming it (see :func:`ndf2hf.options.check`).
    """
    check_solver(strategy)
    run_args = {k: options.pop(k) for k in RUN_ARGUMENTS if k in options}
    opts = dict(options)
    sched = opts.get("schedule")
    if "resolution" in opts and not isinstance(opts["resolution"], int):
        opts.pop("resolution")  # (ny, nx): checked by the solver
    if sched is not None and not isinstance(sched, str):
        opts.pop("schedule")  # a Schedule instance checked itself
    check_options(strategy, opts)
    return SOLVERS[strategy](target, strategy=strategy, **options, **run_args)
