"""Progress of a running job: a throttled one-line report and periodic checkpoints.

Both are the core's ``callback(state)``; :class:`Monitor` also keeps the last state so that, should
the run fail or be killed, the best heightfield so far and a checkpoint can still be recorded.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path


#: When this process's running solve should end (``time.monotonic()``), as its last callback
#: reckoned it; None before the first callback of a job's solve.
_SOLVE_ENDS: float | None = None


def solve_ends_at() -> float | None:
    """When this process's running solve should end (``time.monotonic()``): its moves so far,
    extrapolated to its iterations, or its time budget if that comes first. None before its first
    callback. The parallel launcher asks this: a long solve in the parent leaves a core free for
    a worker (:mod:`hydra_plugins.ndf2hf_launcher.idle_cores`)."""
    return _SOLVE_ENDS


class Monitor:
    """The core's ``callback(state)`` for a run: progress, periodic checkpoints, a coarse curve.

    Keeps the last state's ``snapshot`` so that, should the run fail or be killed, the best
    heightfield and a checkpoint can still be logged.
    """

    def __init__(self, progress, recorder, every_s: float | None, fail_at: int | None = None,
                 time_budget_s: float | None = None):
        global _SOLVE_ENDS
        self.progress, self.recorder = progress, recorder
        self.every_s, self.fail_at = every_s, fail_at
        self.time_budget_s = time_budget_s
        _SOLVE_ENDS = None
        self.last_state = None
        self.curve: list[tuple[int, float, float]] = []
        self._last_ckpt = time.monotonic()
        self.n_checkpoints = 0

    def __call__(self, state):
        global _SOLVE_ENDS
        self.last_state = state
        _SOLVE_ENDS = _expected_end(state, self.time_budget_s)
        self.curve.append((int(state.iteration), float(state.loss), float(state.best_loss)))
        if self.progress is not None:
            self.progress(state)
        if self.fail_at is not None and state.iteration >= self.fail_at:
            raise RuntimeError(f"debug.fail_at_iteration={self.fail_at} reached at iteration {state.iteration}")
        if (self.every_s is not None and state.snapshot is not None
                and time.monotonic() - self._last_ckpt >= self.every_s):
            self.checkpoint(state.snapshot(), state.iteration)
        return None

    def checkpoint(self, arrays: dict, iteration: int) -> Path:
        """Write ``checkpoint.npz`` (the solver state) and log it, replacing the previous one."""
        import numpy as np

        path = self.recorder.path("checkpoint.npz")
        tmp = path.with_name("checkpoint.tmp.npz")
        np.savez(tmp, iteration=np.int64(iteration), **arrays)
        tmp.replace(path)
        self.recorder.log_files([path])
        self._last_ckpt = time.monotonic()
        self.n_checkpoints += 1
        return path

    def salvage(self) -> None:
        """After a failure: log the best heightfield, a checkpoint and the coarse curve so far."""
        import numpy as np

        st = self.last_state
        if st is not None and st.snapshot is not None:
            arrays = st.snapshot()
            np.save(self.recorder.path("heightfield.npy"), np.asarray(arrays["best_h"], dtype=np.float64))
            if "rng" in arrays:
                self.checkpoint(arrays, st.iteration)
        if self.curve:
            it, cur, best = (np.array(v) for v in zip(*self.curve))
            np.savetxt(self.recorder.path("history.csv"), np.column_stack([it, cur, best]), delimiter=",",
                       header="iteration,mse,best_mse", comments="", fmt=["%d", "%.17g", "%.17g"])
            self.recorder.log_series({"mse": cur, "best_mse_so_far": best}, it)


def _expected_end(state, time_budget_s: float | None) -> float | None:
    """When the solve of ``state`` should end (``time.monotonic()``), or None if it cannot tell."""
    now = time.monotonic()
    left = []
    if state.iteration > 0 and state.elapsed_s > 0:
        left.append(state.elapsed_s * max(0, state.iterations - state.iteration) / state.iteration)
    if time_budget_s is not None:
        left.append(max(0.0, time_budget_s - state.elapsed_s))
    return now + min(left) if left else None


class Progress:
    """``callback(state)`` for the core: a one-line progress report on ``stream``, at most once per
    ``interval`` seconds (``\\r``-rewritten on a terminal; plain lines, less often, otherwise)."""

    def __init__(self, label: str, stream=None, interval: float | None = None):
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = interval if interval is not None else (1.0 if self.tty else 5.0)
        self.label = label
        self._last = -math.inf
        self._written = False

    def line(self, iteration: int, iterations: int, best: float, rate: float) -> str:
        return (f"{self.label} {iteration}/{iterations} it  best MSE {best:.5g}  "
                f"{rate:,.0f} it/s")

    def __call__(self, state) -> None:
        now = time.monotonic()
        if state.iteration >= state.iterations or now - self._last < self.interval:
            return None
        self._last = now
        rate = state.iteration / state.elapsed_s if state.elapsed_s > 0 else float("nan")
        self._write(self.line(state.iteration, state.iterations, state.best_loss, rate))
        return None

    def _write(self, text: str) -> None:
        if self.tty:
            self.stream.write("\r\033[K" + text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        self._written = True

    def finish(self, result) -> None:
        """The final line (always written), ending the ``\\r`` line on a terminal."""
        self._write(self.line(result.n_iters, result.n_iters, result.loss, result.iterations_per_s)
                    + f"  ({result.status}, {result.wall_time_s:.2f} s)")
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
