"""Result and callback-state dataclasses shared by every solver."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Why a solver stopped. ``success`` is True for all but ``"interrupted"`` and ``"failed"``.
STATUSES = ("converged", "max_iterations", "callback", "time_budget", "interrupted", "failed")


@dataclass(frozen=True)
class History:
    """The loss curve of a run, thinned to at most a few thousand records.

    Every array has shape ``(k,)``. ``iteration[i]`` is the number of moves made when record ``i``
    was taken (record 0 is the start, iteration 0); ``acceptance_rate[i]`` is the fraction of moves
    accepted since the previous record.
    """

    iteration: np.ndarray
    mse: np.ndarray
    best_mse: np.ndarray
    temperature: np.ndarray
    acceptance_rate: np.ndarray

    def __len__(self) -> int:
        return int(self.iteration.size)

    @classmethod
    def empty(cls) -> History:
        z = np.zeros(0)
        return cls(np.zeros(0, dtype=np.int64), z, z, z, z)

    @classmethod
    def concat(cls, parts: list[History]) -> History:
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty()
        return cls(
            *(np.concatenate([getattr(p, f) for p in parts]) for f in
              ("iteration", "mse", "best_mse", "temperature", "acceptance_rate"))
        )


@dataclass(frozen=True)
class CallbackState:
    """What a ``callback(state)`` sees between chunks; returning True stops the run."""

    iteration: int
    iterations: int
    loss: float
    best_loss: float
    temperature: float
    n_accepted: int
    elapsed_s: float
    phase: str = "anneal"
    #: ``snapshot()`` returns the solver's resumable state now (a dict of arrays; for the
    #: annealer the :class:`~ndf2hf.annealing.AnnealState` arrays, always with ``best_h``), or None.
    snapshot: object | None = field(default=None, repr=False, compare=False)


@dataclass(frozen=True)
class SynthesisResult:
    """What every solver returns.

    Attributes:
        heightfield: the best heightfield found, shape ``(ny, nx)``, float64.
        loss: its ``mse`` (contract units, percent squared), recomputed from scratch.
        initial_loss: ``mse`` of the starting heightfield.
        n_iters: moves (or projection iterations) actually made.
        n_accepted: accepted moves (for projection: iterations).
        history: the loss curve.
        message: a human-readable reason for stopping.
        success: False only if the run was interrupted or failed.
        status: one of :data:`STATUSES`.
        wall_time_s: time spent in the solver.
        strategy: the strategy name.
        info: solver-specific extras (e.g. per-phase counts), JSON-serialisable values only.
        checkpoint: the solver state needed to resume, or None.
    """

    heightfield: np.ndarray
    loss: float
    initial_loss: float
    n_iters: int
    n_accepted: int
    history: History
    message: str
    success: bool
    status: str
    wall_time_s: float
    strategy: str
    info: dict = field(default_factory=dict)
    checkpoint: object | None = None

    @property
    def iterations_per_s(self) -> float:
        return self.n_iters / self.wall_time_s if self.wall_time_s > 0 else float("nan")
