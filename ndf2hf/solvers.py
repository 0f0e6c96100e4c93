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

from typing import Any

from .annealing import anneal, annealing_spacing
from .hybrid import hybrid
from .options import STRATEGY_ONLY, AnnealOptions, CommonOptions, HybridOptions, ProjectionOptions, option_names
from .projection import project
from .result import SynthesisResult
from .spectral import SpectralOptions, spectral

#: strategy -> solver function.
SOLVERS = {
    "basic": anneal,
    "theta": anneal,
    "phi": anneal,
    "projection": project,
    "hybrid": hybrid,
    "spectral": spectral,
}

#: strategy -> the class of its own options (beside :class:`ndf2hf.options.CommonOptions`).
SOLVER_OPTIONS: dict[str, type] = {
    "basic": AnnealOptions,
    "theta": AnnealOptions,
    "phi": AnnealOptions,
    "projection": ProjectionOptions,
    "hybrid": HybridOptions,
    "spectral": SpectralOptions,
}

#: Arguments that are not options (no default to keep in one place, not logged as params).
RUN_ARGUMENTS = ("x0", "rng", "callback", "resume", "workers", "theta_edges", "phi_edges")


def solver_options(strategy: str) -> type:
    """The options class of ``strategy`` (:data:`ndf2hf.solvers.SOLVER_OPTIONS`)."""
    if strategy not in SOLVER_OPTIONS:
        raise ValueError(f"unknown strategy {strategy!r}; choose one of {sorted(SOLVER_OPTIONS)}")
    return SOLVER_OPTIONS[strategy]


def used_options(strategy: str) -> tuple[str, ...]:
    """Every option ``strategy`` uses: the common ones, then its own."""
    own = tuple(n for n in option_names(solver_options(strategy))
                if strategy in STRATEGY_ONLY.get(n, (strategy,)))
    return option_names(CommonOptions) + own


def check(strategy: str, options: dict[str, Any]) -> tuple[CommonOptions, Any]:
    """Validate ``options`` for ``strategy``: unknown names and out-of-range values raise
    ``ValueError`` (one line naming the option and what is allowed). Returns the two dataclasses."""
    own_cls = solver_options(strategy)
    common_names = set(option_names(CommonOptions))
    allowed = set(used_options(strategy))
    unknown = sorted(set(options) - allowed)
    if unknown:
        import difflib

        hints = [f"{u!r} (did you mean {m[0]!r}?)" if (m := difflib.get_close_matches(u, sorted(allowed), 1))
                 else repr(u) for u in unknown]
        raise ValueError(f"strategy {strategy!r} does not take option(s) {', '.join(hints)}; "
                         f"it takes {sorted(allowed)}")
    common = CommonOptions(**{k: v for k, v in options.items() if k in common_names})
    own = own_cls(**{k: v for k, v in options.items() if k not in common_names})
    return common, own


def check_solver(strategy: str) -> str:
    if strategy not in SOLVERS:
        raise ValueError(f"unknown strategy {strategy!r}; choose one of {sorted(SOLVERS)}")
    return strategy


def spacing(strategy: str, target, dx: float | None = None, dy: float | None = None, *,
            theta_max: float = 90.0, theta_edges=None) -> tuple[float, float]:
    """The grid spacing ``(dx, dy)`` a run of ``strategy`` uses
    (:func:`~ndf2hf.geometry.resolve_spacing`), refusing with ``ValueError`` what the strategy
    cannot do: a strategy that anneals (``basic``, ``theta``, ``phi``, ``hybrid``'s polish) needs
    square pixels and ``theta_max`` 90 (:func:`~ndf2hf.annealing.annealing_spacing`)."""
    from .geometry import resolve_spacing

    if SOLVERS[check_solver(strategy)] in (anneal, hybrid):
        d = annealing_spacing(target, dx, dy, theta_max, theta_edges, strategy)
        return d, d
    return resolve_spacing(target, dx, dy)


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
    check(strategy, opts)
    return SOLVERS[strategy](target, strategy=strategy, **options, **run_args)
