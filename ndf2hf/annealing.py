"""The seed paper's simulated annealer, exact to the paper and incremental (O(1) per move).

Three move strategies (``STRATEGIES``):

- ``basic`` (paper 2.2): a uniformly random point changes by a uniform amount in
  ``[-step_size, step_size]``.
- ``theta`` (paper 2.3): the *difference array* (target minus measured relative frequency per theta
  bin) names the most under-filled theta bin; a random facet around the chosen point is steepened
  if its ``theta_m`` is below that bin's centre and flattened otherwise, by moving the point a
  uniform amount in ``[0, step_size]`` in the direction that does so. The paper's text says the point
  is "lowered" in both cases; whether lowering steepens or flattens a facet depends on which corner
  of it the point is, so we implement the evident intent (move the facet toward the bin).
- ``phi`` (paper 2.4, figure 2): as ``theta``, but the difference is taken within the phi sector
  in which the chosen point lies as seen from the heightfield's centre (``atan2(y - cy, x - cx)``),
  over a theta x ``phi_sectors`` NDF of the target.

Every iteration makes one move, re-measures (incrementally) and accepts by the Metropolis rule at
``T_k`` of the schedule; the run stops when the loss reaches ``tolerance`` (default 0: only an
exact match) or after ``iterations`` moves, returning the best heightfield seen.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from . import kernels
from .geometry import check_boundary, check_dx, check_heightfield, n_cells, resolve_spacing
from .metrics import mse
from .ndf import NDF, PHI_RANGE, measure_ndf, uniform_edges
from .options import AnnealOptions, CommonOptions
from .result import CallbackState, History, SynthesisResult
from .schedules import Schedule, make_schedule

logger = logging.getLogger(__name__)

_C, _A = CommonOptions, AnnealOptions  # the defaults' one home

STRATEGIES = {
    "basic": "uniform random point, uniform change (paper 2.2)",
    "theta": "steer a facet toward the most under-filled theta bin (paper 2.3)",
    "phi": "as theta, within the phi sector of the point around the centre (paper 2.4)",
}

#: Target wall time of one kernel chunk; Python regains control this often.
CHUNK_SECONDS = 0.2
#: The fewest moves of a chunk shortened to end at the time budget (about a millisecond of moves).
MIN_BUDGET_CHUNK = 1 << 12


def next_chunk(n: int, dt: float, record_every: int, *, elapsed: float, time_budget_s: float | None) -> int:
    """The moves of the next kernel chunk, after one of ``n`` moves took ``dt`` seconds: aimed at
    :data:`CHUNK_SECONDS` in whole records of ``record_every`` moves (at most 2^26 moves), and with
    a time budget ending where the budget ends at that rate (at least :data:`MIN_BUDGET_CHUNK`
    moves), not up to a chunk past it."""
    want = int(n * CHUNK_SECONDS / dt)
    chunk = max(record_every, min(1 << 26, (want // record_every) * record_every or record_every))
    if time_budget_s is not None and elapsed < time_budget_s:
        chunk = min(chunk, max(MIN_BUDGET_CHUNK, int((time_budget_s - elapsed) * n / dt)))
    return chunk


def check_strategy(strategy: str) -> str:
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown strategy {strategy!r}; choose one of {sorted(STRATEGIES)}")
    return strategy


def normalize_rng(rng) -> np.random.Generator:
    """``rng`` as a Generator (Generator | int | None | SeedSequence)."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, bool) or (rng is not None and not isinstance(rng, (int, np.integer, np.random.SeedSequence))):
        raise ValueError(f"rng must be a numpy Generator, an int seed or None, got {type(rng).__name__}")
    return np.random.default_rng(rng)


def kernel_seed(rng: np.random.Generator) -> np.ndarray:
    """A xoshiro256** state (uint64[4], not all zero) drawn from ``rng``."""
    s = rng.integers(0, 2**64, size=4, dtype=np.uint64, endpoint=False)
    if not s.any():
        s[0] = 1
    return s


def resolve_target(target, *, theta_bins=9, phi_bins=1, theta_edges=None, phi_edges=None) -> NDF:
    """The loss-binning NDF of ``target`` (an NDF is used as is; a target object is binned)."""
    if isinstance(target, NDF):
        return target
    if not hasattr(target, "ndf"):
        raise ValueError(f"target must be an NDF or a target object with .ndf(), got {type(target).__name__}")
    te0, pe0 = uniform_edges(theta_bins, phi_bins)
    return target.ndf(te0 if theta_edges is None else theta_edges, pe0 if phi_edges is None else phi_edges)


def _guide_ndf(target, loss_ndf: NDF, strategy: str, phi_sectors: int) -> NDF:
    if strategy != "phi":
        return loss_ndf.theta_marginal()
    se = np.linspace(*PHI_RANGE, phi_sectors + 1)
    if isinstance(target, NDF):
        try:
            return target.rebin(target.theta_edges, se)
        except ValueError:
            raise ValueError(
                f"the phi strategy needs the target's theta x phi NDF over {phi_sectors} sectors: pass "
                f"a target object, or an NDF whose phi bins ({target.phi_bins}) refine {phi_sectors} sectors"
            ) from None
    return target.ndf(loss_ndf.theta_edges, se)


def point_sectors(shape: tuple[int, int], n_sectors: int) -> np.ndarray:
    """Phi sector of each point's position around the heightfield's centre (figure 2 of the paper),
    shape ``(ny * nx,)``. The centre point itself is in sector 0."""
    ny, nx = shape
    yy, xx = np.mgrid[0:ny, 0:nx]
    ang = np.degrees(np.arctan2(yy - (ny - 1) / 2.0, xx - (nx - 1) / 2.0))
    ang = np.where(ang < 0, ang + 360.0, ang)
    sec = np.minimum((ang / (360.0 / n_sectors)).astype(np.int64), n_sectors - 1)
    return sec.ravel()


@dataclass
class AnnealState:
    """Everything the kernel reads and writes: a run can be checkpointed and resumed from it."""

    h: np.ndarray
    best_h: np.ndarray
    tri_kbin: np.ndarray
    tri_area: np.ndarray
    L: np.ndarray
    G: np.ndarray
    acc: np.ndarray
    cnt: np.ndarray
    journal: np.ndarray
    rng: np.ndarray

    def copy(self) -> AnnealState:
        return AnnealState(**{k: v.copy() for k, v in self.__dict__.items()})

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {k: v.copy() for k, v in self.__dict__.items()}

    @classmethod
    def from_arrays(cls, arrays) -> AnnealState:
        return cls(**{k: np.array(arrays[k]) for k in cls.__dataclass_fields__})


class Annealer:
    """A prepared annealing problem: binning maps, target vectors and state. Mostly internal;
    :func:`anneal` is the API."""

    def __init__(self, target, h0: np.ndarray, *, strategy="basic", step_size=0.5,
                 schedule: Schedule | str = "geometric", iterations=1000, tolerance=0.0,
                 boundary="open", dx=1.0, theta_bins=9, phi_bins=1, theta_edges=None, phi_edges=None,
                 phi_sectors=4, seed: np.ndarray | None = None):
        self.strategy = check_strategy(strategy)
        self.boundary = check_boundary(boundary)
        self.dx = check_dx(dx)
        self.step_size = float(step_size)
        if not (math.isfinite(self.step_size) and self.step_size > 0):
            raise ValueError(f"step_size must be a positive finite number, got {step_size!r}")
        if isinstance(iterations, bool) or int(iterations) != iterations or iterations < 0:
            raise ValueError(f"iterations must be a non-negative integer, got {iterations!r}")
        self.iterations = int(iterations)
        self.tolerance = float(tolerance)
        if not (math.isfinite(self.tolerance) and self.tolerance >= 0):
            raise ValueError(f"tolerance must be a non-negative number, got {tolerance!r}")
        if isinstance(phi_sectors, bool) or int(phi_sectors) != phi_sectors or phi_sectors < 1:
            raise ValueError(f"phi_sectors must be a positive integer, got {phi_sectors!r}")
        self.schedule = make_schedule(schedule)
        h0 = check_heightfield(h0, name="starting heightfield")

        self.target = resolve_target(target, theta_bins=theta_bins, phi_bins=phi_bins,
                                     theta_edges=theta_edges, phi_edges=phi_edges)
        t = self.target
        guide = _guide_ndf(target, t, self.strategy, int(phi_sectors))
        self.n_sectors = guide.phi_bins if self.strategy == "phi" else 1

        # kernel bins: theta x P, P a common refinement of the loss phi bins and the guide sectors
        P_loss = t.phi_bins
        if self.strategy == "phi" and P_loss > 1 and not np.allclose(t.phi_edges, np.linspace(0, 360, P_loss + 1)):
            raise ValueError("the phi strategy needs uniform phi bins in the target")
        P = P_loss if self.strategy != "phi" else math.lcm(P_loss, self.n_sectors)
        self.theta_edges = np.ascontiguousarray(t.theta_edges, dtype=np.float64)
        self.kphi_edges = (np.ascontiguousarray(t.phi_edges, dtype=np.float64) if P == P_loss
                           else np.linspace(0.0, 360.0, P + 1))
        T = t.theta_bins
        kb_t, kb_p = np.divmod(np.arange(T * P), P)
        self.loss_group = (kb_t * P_loss + kb_p * P_loss // P).astype(np.int64)
        self.guide_group = (kb_t * self.n_sectors + kb_p * self.n_sectors // P).astype(np.int64)
        self.tl = np.ascontiguousarray(t.values.ravel(), dtype=np.float64)
        self.tg = np.ascontiguousarray(guide.values.ravel(), dtype=np.float64)
        self.t2 = float(np.sum(self.tl * self.tl))
        self.scale = 1e4 / self.tl.size
        centers = np.radians(0.5 * (self.theta_edges[:-1] + self.theta_edges[1:]))
        self.guide_tan2 = np.tan(centers) ** 2
        self.point_sector = point_sectors(h0.shape, self.n_sectors)
        #: the guide bins are the loss bins (theta strategy on a theta-only loss): the kernel reads L
        self.guide_is_loss = bool(self.strategy == "theta" and P_loss == 1)
        self.sched_p = self.schedule.kernel_params(self.iterations)
        self.periodic = self.boundary == "periodic"
        self.shape = h0.shape

        ncy, ncx = n_cells(h0.shape, self.boundary)
        n_tri = 2 * ncy * ncx
        st = AnnealState(
            h=h0.copy(), best_h=h0.copy(),
            tri_kbin=np.zeros(n_tri, dtype=np.int64), tri_area=np.zeros(n_tri),
            L=np.zeros(self.tl.size), G=np.zeros(self.tg.size), acc=np.zeros(5),
            cnt=np.zeros(4, dtype=np.int64), journal=np.zeros(h0.size, dtype=np.int64),
            rng=np.array([1, 2, 3, 4], dtype=np.uint64) if seed is None else np.array(seed, dtype=np.uint64),
        )
        kernels.init_state(st.h, self.periodic, self.dx, self.theta_edges, self.kphi_edges,
                           st.tri_kbin, st.tri_area, self.loss_group, st.L, self.tl,
                           self.guide_group, st.G, st.acc)
        st.acc[kernels.A_CUR] = kernels.loss_from_sums(st.acc[0], st.acc[1], st.acc[2], self.t2, self.scale)
        st.acc[kernels.A_BEST] = st.acc[kernels.A_CUR]
        if st.acc[kernels.A_CUR] <= self.near_loss:  # near the tolerance the sums' loss is not exact
            st.acc[kernels.A_BEST] = kernels.direct_mse(st.L, self.tl, self.scale)
        self.state = st
        # index and threshold tables of the kernel (derived from the shape and the edges)
        self.pt_n, self.pt_tri, self.pt_ds, self.tri_v = kernels.point_tables(h0.shape[0], h0.shape[1], self.periodic)
        self.quad_phi = kernels.quadrant_phi(self.kphi_edges)
        self.theta_tables = kernels.theta_tables(self.theta_edges)
        #: (iteration, accepted moves) at the last history record
        self.last_record = (0, 0)

    # -- accessors -----------------------------------------------------------------------------
    @property
    def iteration(self) -> int:
        return int(self.state.cnt[kernels.C_ITER])

    @property
    def near_loss(self) -> float:
        """Below this the kernel's incremental loss is not exact (see :data:`kernels.LOSS_NEAR`)."""
        return self.tolerance + kernels.LOSS_NEAR * self.scale

    @property
    def current_loss(self) -> float:
        cur = float(self.state.acc[kernels.A_CUR])
        if cur <= self.near_loss:  # the incremental value can be off, even negative: measure
            return float(kernels.direct_mse(self.state.L, self.tl, self.scale))
        return cur

    @property
    def best_loss(self) -> float:
        return float(self.state.acc[kernels.A_BEST])

    def exact_loss(self, h) -> float:
        m = measure_ndf(h, theta_edges=self.theta_edges, phi_edges=self.target.phi_edges,
                        boundary=self.boundary, dx=self.dx)
        return mse(m, self.target)

    def confirm_converged(self) -> bool:
        """Whether the best heightfield is really within the tolerance, by :meth:`exact_loss`
        (what the result reports). If not, the best loss becomes that exact value and the run can
        go on."""
        kernel_best = self.best_loss
        e = self.exact_loss(self.state.best_h)
        self.state.acc[kernels.A_BEST] = e
        if e <= self.tolerance:
            return True
        logger.info("best loss %.6g from the kernel is %.6g measured exactly, above tolerance %g: "
                    "continuing", kernel_best, e, self.tolerance)
        return False

    def run(self, n_steps: int, record_every: int) -> tuple[int, History]:
        """Make up to ``n_steps`` moves; returns (kernel status, records)."""
        st = self.state
        n_rec = n_steps // record_every + 2
        rec = [np.zeros(n_rec, dtype=np.int64)] + [np.zeros(n_rec) for _ in range(3)] + [np.zeros(n_rec, dtype=np.int64)]
        acc_before = int(st.cnt[kernels.C_ACC])
        it_before = self.iteration
        st.cnt[kernels.C_REC] = 0
        status = kernels.anneal_chunk(
            st.h, self.periodic, self.dx, self.theta_edges, self.kphi_edges,
            st.tri_kbin, st.tri_area, self.loss_group, st.L, self.tl, self.guide_group, st.G, self.tg,
            self.target.theta_bins, self.n_sectors, self.point_sector, self.guide_tan2, self.guide_is_loss,
            st.acc, st.cnt, self.t2, self.scale,
            kernels.STRATEGY_CODES[self.strategy], self.step_size, self.schedule.code, self.sched_p,
            self.tolerance, int(n_steps), int(record_every),
            rec[0], rec[1], rec[2], rec[3], rec[4], st.best_h, st.journal, st.rng,
            self.pt_n, self.pt_tri, self.pt_ds, self.tri_v, self.quad_phi, *self.theta_tables,
        )
        k = int(st.cnt[kernels.C_REC])
        it_arr, cur, best, temp, nacc = (r[:k] for r in rec)
        prev_it = np.concatenate([[it_before], it_arr[:-1]]) if k else it_arr
        prev_acc = np.concatenate([[acc_before], nacc[:-1]]) if k else nacc
        rate = (nacc - prev_acc) / np.maximum(it_arr - prev_it, 1)
        if k:
            self.last_record = (int(it_arr[-1]), int(nacc[-1]))
        return int(status), History(it_arr, cur, best, temp, rate.astype(np.float64))


def annealing_spacing(target, dx, dy, theta_max, theta_edges, strategy: str) -> float:
    """The grid spacing of an annealing run (:func:`~ndf2hf.geometry.resolve_spacing`), refusing
    what the annealing moves do not support: non-square pixels and ``theta_max < 90``."""
    dx, dy = resolve_spacing(target, dx, dy)
    if dy != dx:
        raise ValueError(f"{strategy}: annealing moves need square pixels (dy == dx), got dx={dx:g}, dy={dy:g}; "
                         "use strategy projection or spectral")
    if float(theta_max) != 90.0 and theta_edges is None:
        raise ValueError(f"{strategy}: theta_max < 90 is supported by the projection and spectral strategies only")
    return dx


def anneal(
    target,
    *,
    resolution: int | tuple[int, int] = _C.resolution,
    x0=None,
    strategy: str = "basic",
    iterations: int = _A.iterations,
    step_size: float = _A.step_size,
    schedule: Schedule | str = _A.schedule,
    tolerance: float = _C.tolerance,
    boundary: str = _C.boundary,
    dx: float | None = _C.dx,
    dy: float | None = _C.dy,
    theta_max: float = _C.theta_max,
    theta_bins: int = _C.theta_bins,
    phi_bins: int = _C.phi_bins,
    theta_edges=None,
    phi_edges=None,
    phi_sectors: int = _A.phi_sectors,
    rng=None,
    callback=None,
    time_budget_s: float | None = _C.time_budget_s,
    record_points: int = _C.record_points,
    resume: AnnealState | dict | None = None,
    chains: int = _A.chains,
    chain_mode: str = _A.chain_mode,
    swap_every: int = _A.swap_every,
    ladder_ratio: float = _A.ladder_ratio,
    workers: int | None = None,
) -> SynthesisResult:
    """Synthesise a heightfield whose NDF matches ``target`` by simulated annealing.

    Args:
        target: an :class:`~ndf2hf.ndf.NDF` (its bins are the loss bins) or a target object with
            ``.ndf(theta_edges, phi_edges)`` (binned with ``theta_bins``/``phi_bins`` or edges).
        resolution: points per side (int) or ``(ny, nx)``; ignored when ``x0`` is given.
        x0: starting heightfield, shape ``(ny, nx)``; default flat (the paper's start).
        strategy: one of :data:`STRATEGIES`.
        iterations: number of moves.
        step_size: maximum height change of one move.
        schedule: a :class:`~ndf2hf.schedules.Schedule` or a name from ``SCHEDULES``.
        tolerance: stop as soon as the loss is at most this (0: only an exact match).
        boundary, dx: geometry, see :mod:`ndf2hf.geometry`.
        phi_sectors: sectors around the centre for the ``phi`` strategy.
        rng: ``numpy.random.Generator``, int seed or None; drawn from once, for the kernel's state.
        callback: ``callback(state: CallbackState) -> bool | None`` between chunks; True stops.
        time_budget_s: stop after about this many seconds.
        record_points: the history holds about this many records.
        resume: an :class:`AnnealState` (or its arrays) to continue from instead of starting.
        chains: number of chains run in parallel threads (see :mod:`ndf2hf.parallel`); the best
            chain's heightfield is returned.
        chain_mode: ``"independent"`` or ``"tempering"`` (parallel tempering: chains on a
            temperature ladder up to ``ladder_ratio`` times hotter swap temperatures every
            ``swap_every`` moves).
        workers: threads (default: one per chain, at most the number of cores).

    Returns:
        :class:`~ndf2hf.result.SynthesisResult`; ``checkpoint`` holds the final
        :class:`AnnealState`, from which a later call can ``resume``.
    """
    dx = annealing_spacing(target, dx, dy, theta_max, theta_edges, strategy)
    if isinstance(resolution, (int, np.integer)) and not isinstance(resolution, bool):
        shape = (int(resolution), int(resolution))
    else:
        shape = tuple(int(r) for r in resolution)
    if x0 is None:
        if len(shape) != 2 or min(shape) < 2:
            raise ValueError(f"resolution must be at least 2 points per side, got {resolution!r}")
        x0 = np.zeros(shape)
    if record_points < 1:
        raise ValueError("record_points must be positive")
    rng = normalize_rng(rng)
    if isinstance(chains, bool) or int(chains) != chains or chains < 1:
        raise ValueError(f"chains must be a positive integer, got {chains!r}")
    if not (math.isfinite(ladder_ratio) and ladder_ratio >= 1.0):
        raise ValueError(f"ladder_ratio must be >= 1, got {ladder_ratio!r}")
    if isinstance(swap_every, bool) or int(swap_every) != swap_every or swap_every < 1:
        raise ValueError(f"swap_every must be a positive integer, got {swap_every!r}")
    from .parallel import CHAIN_MODES, run_chains

    if chain_mode not in CHAIN_MODES:
        raise ValueError(f"unknown chain_mode {chain_mode!r}; choose one of {list(CHAIN_MODES)}")
    opts = dict(strategy=strategy, step_size=step_size, schedule=schedule, iterations=iterations,
                tolerance=tolerance, boundary=boundary, dx=dx, theta_bins=theta_bins, phi_bins=phi_bins,
                theta_edges=theta_edges, phi_edges=phi_edges, phi_sectors=phi_sectors)
    if chains > 1:
        if resume is not None:
            raise ValueError("resume is not supported with chains > 1")
        anns = [Annealer(target, x0, seed=kernel_seed(rng), **opts) for _ in range(int(chains))]
        swap_rng = np.random.default_rng(rng.integers(0, 2**63))
        return run_chains(anns, mode=chain_mode, swap_every=swap_every, ladder_ratio=ladder_ratio,
                          rng=swap_rng, initial_loss=anns[0].exact_loss(anns[0].state.h),
                          callback=callback, time_budget_s=time_budget_s, record_points=record_points,
                          workers=workers)
    ann = Annealer(target, x0, seed=kernel_seed(rng), **opts)
    initial_loss = ann.exact_loss(ann.state.h)
    if resume is not None:
        ann.state = resume.copy() if isinstance(resume, AnnealState) else AnnealState.from_arrays(resume)
        if ann.state.h.shape != ann.shape:
            raise ValueError(f"resume state has shape {ann.state.h.shape}, expected {ann.shape}")
        ann.last_record = (ann.iteration, int(ann.state.cnt[kernels.C_ACC]))
    return run_annealer(ann, initial_loss=initial_loss, callback=callback,
                        time_budget_s=time_budget_s, record_points=record_points)


def run_annealer(ann: Annealer, *, initial_loss: float, callback=None, time_budget_s=None,
                 record_points=2000, phase="anneal") -> SynthesisResult:
    """Drive a prepared :class:`Annealer` in chunks to ``ann.iterations`` moves."""
    total = ann.iterations
    record_every = max(1, math.ceil(total / record_points)) if total else 1
    parts = []
    if ann.iteration == 0:
        parts.append(History(np.array([0]), np.array([ann.current_loss]), np.array([ann.best_loss]),
                             np.array([float(ann.schedule.temperature(0, total))]), np.array([0.0])))
    # with a budget, a short first chunk measures the rate before the budget can be passed
    chunk = 1 << 14 if time_budget_s is not None else max(record_every, 1 << 14)
    ann.run(0, record_every)  # loads the compiled kernel (numba's cache) outside the timed part
    t_start = time.perf_counter()
    status_name, message = "max_iterations", f"reached {total} iterations"
    if ann.best_loss <= ann.tolerance and ann.confirm_converged():
        status_name, message = "converged", f"loss {ann.best_loss:.6g} <= tolerance {ann.tolerance:g}"
    try:
        while ann.iteration < total and status_name == "max_iterations":
            n = min(chunk, total - ann.iteration)
            t0 = time.perf_counter()
            st, hist = ann.run(n, record_every)
            dt = time.perf_counter() - t0
            parts.append(hist)
            if st == 1 and ann.confirm_converged():
                status_name = "converged"
                message = f"loss {ann.best_loss:.6g} <= tolerance {ann.tolerance:g} after {ann.iteration} iterations"
                break
            elapsed = time.perf_counter() - t_start
            if dt > 0:
                chunk = next_chunk(n, dt, record_every, elapsed=elapsed, time_budget_s=time_budget_s)
            state = CallbackState(
                iteration=ann.iteration, iterations=total, loss=ann.current_loss,
                best_loss=ann.best_loss,
                temperature=float(ann.schedule.temperature(ann.iteration, total)),
                n_accepted=int(ann.state.cnt[kernels.C_ACC]), elapsed_s=elapsed, phase=phase,
                snapshot=ann.state.to_arrays,
            )
            logger.debug("iteration %d/%d best mse %.6g", state.iteration, total, state.best_loss)
            if callback is not None and callback(state):
                status_name, message = "callback", f"stopped by callback after {ann.iteration} iterations"
            elif time_budget_s is not None and elapsed >= time_budget_s and ann.iteration < total:
                status_name = "time_budget"
                message = f"time budget {time_budget_s:g} s used after {ann.iteration} iterations"
    except KeyboardInterrupt:
        status_name, message = "interrupted", f"interrupted after {ann.iteration} iterations"
        logger.warning("annealing interrupted at iteration %d", ann.iteration)
    wall = time.perf_counter() - t_start
    last_it, last_acc = ann.last_record
    if last_it != ann.iteration:  # always end the curve on the final state
        n_acc = int(ann.state.cnt[kernels.C_ACC])
        parts.append(History(np.array([ann.iteration]), np.array([ann.current_loss]),
                             np.array([ann.best_loss]),
                             np.array([float(ann.schedule.temperature(ann.iteration, total))]),
                             np.array([(n_acc - last_acc) / (ann.iteration - last_it)])))
    best_h = ann.state.best_h.copy()
    return SynthesisResult(
        heightfield=best_h,
        loss=ann.exact_loss(best_h),
        initial_loss=float(initial_loss),
        n_iters=ann.iteration,
        n_accepted=int(ann.state.cnt[kernels.C_ACC]),
        history=History.concat(parts),
        message=message,
        success=status_name != "interrupted",
        status=status_name,
        wall_time_s=wall,
        strategy=ann.strategy,
        info={"record_every": record_every, "schedule": ann.schedule.params()},
        checkpoint=ann.state.copy(),
    )
