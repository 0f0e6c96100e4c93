"""Every solver by name: :func:`synthesize` checks the options and dispatches on ``strategy``.

All solvers take the target first and keyword-only options: the common ones
(:class:`ndf2hf.options.CommonOptions`) plus their own (:data:`ndf2hf.options.SOLVER_OPTIONS`),
and ``x0``, ``rng``, ``callback`` (and ``resume``/``workers`` for annealing, explicit
``theta_edges``/``phi_edges`` for all). They return a :class:`~ndf2hf.result.SynthesisResult`.

To add a solver: write ``ndf2hf/<name>.py`` with its function, add its options class to
:mod:`ndf2hf.options` and one line to :data:`SOLVERS` here.
"""

from __future__ import annotations

from .annealing import anneal
from .hybrid import hybrid
from .options import check as check_options
from .projection import project
from .result import SynthesisResult

SOLVERS = {
    "basic": anneal,
    "theta": anneal,
    "phi": anneal,
    "projection": project,
    "hybrid": hybrid,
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
