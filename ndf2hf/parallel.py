"""Parallel annealing: independent chains or parallel tempering, one thread per core.

The kernel releases the GIL (``nogil=True``), so chains advance truly in parallel in a thread pool.
Chains run in rounds of ``swap_every`` moves; between rounds, in ``tempering`` mode, neighbouring
chains on a temperature ladder (chain ``c`` runs at ``T_k * ladder_ratio ** (c / (chains - 1))``)
exchange temperatures with the Metropolis probability ``min(1, exp((E_i - E_j) (1/T_i - 1/T_j)))``
(even pairs on even rounds, odd pairs on odd rounds). Each chain has its own generator state drawn
from ``rng`` and swaps use a generator drawn from it too, so a run is deterministic per seed
whatever the thread timing. The best chain's best heightfield is returned.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .threads import max_threads
from . import kernels
from .result import CallbackState, History, SynthesisResult

CHAIN_MODES = ("independent", "tempering")


def _scaled_params(ann, m: float) -> np.ndarray:
    p = ann.schedule.kernel_params(ann.iterations).copy()
    p[0] *= m
    if ann.schedule.code == 1:  # linear: t_end scales too
        p[1] *= m
    return p


def run_chains(anns, *, mode: str, swap_every: int, ladder_ratio: float, rng: np.random.Generator,
               initial_loss: float, callback=None, time_budget_s=None, record_points=2000,
               workers: int | None = None) -> SynthesisResult:
    """Advance prepared :class:`~ndf2hf.annealing.Annealer` chains to their ``iterations``."""
    if mode not in CHAIN_MODES:
        raise ValueError(f"unknown chain_mode {mode!r}; choose one of {list(CHAIN_MODES)}")
    n = len(anns)
    total = anns[0].iterations
    record_every = max(1, math.ceil(total / record_points)) if total else 1
    block = max(1, int(swap_every))
    mult = [ladder_ratio ** (c / (n - 1)) if (mode == "tempering" and n > 1) else 1.0 for c in range(n)]
    for a, m in zip(anns, mult):
        a.sched_p = _scaled_params(a, m)
    slot = list(range(n))  # slot[c]: ladder position of chain c
    parts = [[History(np.array([0]), np.array([a.current_loss]), np.array([a.best_loss]),
                      np.array([a.sched_p[0]]), np.array([0.0]))] for a in anns]
    swaps = attempts = 0
    status, message = "max_iterations", f"reached {total} iterations"
    for a in anns:
        a.run(0, record_every)  # load the compiled kernel outside the timed part
    t_start = time.perf_counter()
    workers = workers or min(n, max_threads())
    rnd = 0
    try:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            while anns[0].iteration < total:
                k = min(block, total - anns[0].iteration)
                outs = list(pool.map(lambda a: a.run(k, record_every), anns))
                for c, (st, hist) in enumerate(outs):
                    parts[c].append(hist)
                # a chain's kernel stops at the tolerance; the exact loss of its best confirms it
                if any(st == 1 and anns[c].confirm_converged() for c, (st, _) in enumerate(outs)):
                    status, message = "converged", f"a chain reached the tolerance after {anns[0].iteration} iterations"
                    break
                if mode == "tempering" and n > 1:
                    t_k = float(anns[0].schedule.temperature(anns[0].iteration, total))
                    by_slot = sorted(range(n), key=lambda c: slot[c])
                    for i in range(rnd % 2, n - 1, 2):
                        ci, cj = by_slot[i], by_slot[i + 1]
                        ti, tj = t_k * mult[slot[ci]], t_k * mult[slot[cj]]
                        attempts += 1
                        if ti <= 0 or tj <= 0:
                            continue
                        x = (anns[ci].current_loss - anns[cj].current_loss) * (1.0 / ti - 1.0 / tj)
                        if x >= 0 or rng.random() < math.exp(x):
                            swaps += 1
                            slot[ci], slot[cj] = slot[cj], slot[ci]
                            anns[ci].sched_p, anns[cj].sched_p = anns[cj].sched_p, anns[ci].sched_p
                rnd += 1
                elapsed = time.perf_counter() - t_start
                best = min(a.best_loss for a in anns)
                cold = anns[slot.index(0)]
                state = CallbackState(anns[0].iteration, total, cold.current_loss, best,
                                      float(cold.schedule.temperature(cold.iteration, total)),
                                      int(sum(a.state.cnt[kernels.C_ACC] for a in anns)), elapsed, "chains")
                if callback is not None and callback(state):
                    status, message = "callback", f"stopped by callback after {anns[0].iteration} iterations"
                    break
                if time_budget_s is not None and elapsed >= time_budget_s and anns[0].iteration < total:
                    status, message = "time_budget", f"time budget {time_budget_s:g} s used after {anns[0].iteration} iterations"
                    break
    except KeyboardInterrupt:
        status, message = "interrupted", f"interrupted after {anns[0].iteration} iterations"
    wall = time.perf_counter() - t_start
    best_c = int(np.argmin([a.best_loss for a in anns]))
    a = anns[best_c]
    h = a.state.best_h.copy()
    per_chain = [a_.exact_loss(a_.state.best_h) for a_ in anns]
    return SynthesisResult(
        heightfield=h, loss=per_chain[best_c], initial_loss=float(initial_loss),
        n_iters=a.iteration, n_accepted=int(a.state.cnt[kernels.C_ACC]),
        history=History.concat(parts[best_c]), message=message, success=status != "interrupted",
        status=status, wall_time_s=wall, strategy=a.strategy,
        info={"chains": n, "chain_mode": mode, "best_chain": best_c, "chain_best_mse": per_chain,
              "swap_attempts": attempts, "swaps_accepted": swaps, "workers": workers,
              "total_moves": int(sum(x.iteration for x in anns))},
    )
