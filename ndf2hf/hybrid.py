"""Hybrid solver: :func:`~ndf2hf.projection.project`, then annealing to polish, guarded by held-out metrics.

The projection gets the facets' distribution close everywhere; the annealer then fixes what the
integration step left, moving single points. Annealing driven to a tiny binned loss learns to park
normals on bin edges, so polishing (a) optimises a binning ``polish_refine`` times finer than the
loss bins and (b) is stopped by a guard: every ``guard_every`` moves the held-out relative error
(at ``heldout_factor`` times the loss bins, finer than the polishing bins) of the best heightfield
is measured, and polishing ends once it has not improved for ``guard_patience`` checks. The
heightfield with the best held-out error is returned.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from .annealing import Annealer, annealing_spacing, kernel_seed, normalize_rng, resolve_target, run_annealer
from .geometry import facet_slopes
from .metrics import heldout_edges, mse, rel_error
from .ndf import measure_ndf
from .projection import fast_ndf, project
from .options import CommonOptions, HybridOptions
from .result import CallbackState, History, SynthesisResult
from .schedules import Constant, Schedule, make_schedule

_C, _H = CommonOptions, HybridOptions  # the defaults' one home
logger = logging.getLogger(__name__)


def hybrid(
    target,
    *,
    strategy: str = "hybrid",
    resolution: int | tuple[int, int] = _C.resolution,
    x0=None,
    iterations: int = _H.iterations,
    projection_iters: int = _H.projection_iters,
    rtol: float = _H.rtol,
    patience: int = _H.patience,
    correlation_length: float = _H.correlation_length,
    relaxation: float = _H.relaxation,
    theta_res_deg: float = _H.theta_res_deg,
    phi_sectors_fine: int = _H.phi_sectors_fine,
    stretched_sectors: int = _H.stretched_sectors,
    empirical_sectors: int = _H.empirical_sectors,
    lattice_max_levels: float = _H.lattice_max_levels,
    lattice_sweeps: int = _H.lattice_sweeps,
    lattice_anneal_sweeps: int = _H.lattice_anneal_sweeps,
    lattice_t_start: float = _H.lattice_t_start,
    lattice_t_end: float = _H.lattice_t_end,
    polish_strategy: str = _H.polish_strategy,
    polish_step: float | None = _H.polish_step,
    polish_schedule: Schedule | str | None = _H.polish_schedule,
    polish_refine: int = _H.polish_refine,
    guard_every: int | None = _H.guard_every,
    guard_patience: int = _H.guard_patience,
    heldout_factor: int = _H.heldout_factor,
    boundary: str = _C.boundary,
    dx: float | None = _C.dx,
    dy: float | None = _C.dy,
    theta_max: float = _C.theta_max,
    theta_bins: int = _C.theta_bins,
    phi_bins: int = _C.phi_bins,
    theta_edges=None,
    phi_edges=None,
    tolerance: float = _C.tolerance,
    rng=None,
    callback=None,
    time_budget_s: float | None = _C.time_budget_s,
    record_points: int = _C.record_points,
) -> SynthesisResult:
    """Projection, then guarded annealing polish.

    Args:
        iterations: maximum annealing moves of the polish.
        projection_iters: maximum projection iterations (other projection options pass through).
        polish_strategy: annealing strategy for the polish (``basic`` or ``theta``).
        polish_step: maximum height change per move; default a tenth of the RMS edge difference
            of the projected surface.
        polish_schedule: default greedy (``Constant(0)``): only moves that do not worsen the loss.
        polish_refine: the polish optimises bins this many times finer than the loss bins.
        guard_every: moves between held-out checks (default: the number of points, at least 2^16).
        guard_patience: checks without held-out improvement before polishing stops.
        heldout_factor: held-out bins are this many times finer than the loss bins.
        Projection options (``rtol``, ``correlation_length``, ...) as for :func:`ndf2hf.projection.project`.
    """
    dx = annealing_spacing(target, dx, dy, theta_max, theta_edges, strategy)  # the polish anneals
    rng = normalize_rng(rng)
    t_start = time.perf_counter()
    loss_ndf = resolve_target(target, theta_bins=theta_bins, phi_bins=phi_bins,
                              theta_edges=theta_edges, phi_edges=phi_edges)
    if int(polish_refine) < 1 or int(heldout_factor) <= int(polish_refine):
        raise ValueError(f"need 1 <= polish_refine < heldout_factor, got {polish_refine}, {heldout_factor}")
    proj = project(target, strategy="projection", resolution=resolution, x0=x0,
                   projection_iters=projection_iters, boundary=boundary, dx=dx,
                   theta_edges=loss_ndf.theta_edges, phi_edges=loss_ndf.phi_edges, tolerance=tolerance,
                   rng=rng, callback=callback, time_budget_s=time_budget_s, record_points=record_points,
                   rtol=rtol, patience=patience, correlation_length=correlation_length,
                   relaxation=relaxation, theta_res_deg=theta_res_deg, phi_sectors_fine=phi_sectors_fine,
                   stretched_sectors=stretched_sectors, empirical_sectors=empirical_sectors,
                   lattice_max_levels=lattice_max_levels, lattice_sweeps=lattice_sweeps,
                   lattice_anneal_sweeps=lattice_anneal_sweeps, lattice_t_start=lattice_t_start,
                   lattice_t_end=lattice_t_end)
    h0 = proj.heightfield
    fte, fpe = heldout_edges(loss_ndf.theta_edges, loss_ndf.phi_edges, heldout_factor)
    held_target = target.ndf(fte, fpe) if hasattr(target, "ndf") else None

    def held_err(h):
        return rel_error(fast_ndf(h, fte, fpe, boundary, dx), held_target) if held_target is not None else math.nan

    def coarse_mse(h):
        return mse(fast_ndf(h, loss_ndf.theta_edges, loss_ndf.phi_edges, boundary, dx), loss_ndf)

    info = {"projection_iters": proj.n_iters, "projection_status": proj.status,
            "projection_wall_time_s": proj.wall_time_s}
    remaining = None if time_budget_s is None else time_budget_s - (time.perf_counter() - t_start)
    if (proj.status in ("interrupted", "callback") or iterations == 0 or held_target is None
            or (remaining is not None and remaining <= 0)):
        info["polish"] = "skipped"
        return _combine(proj, None, h0, proj.loss, info, t_start, strategy)

    pte, ppe = heldout_edges(loss_ndf.theta_edges, loss_ndf.phi_edges, polish_refine) if polish_refine > 1 \
        else (loss_ndf.theta_edges, loss_ndf.phi_edges)
    polish_target = target.ndf(pte, ppe)
    if polish_step is None:
        sx, sy = facet_slopes(h0, boundary=boundary, dx=dx)
        polish_step = 0.1 * float(np.sqrt(np.mean(sx * sx + sy * sy))) * dx or 1e-3
    sched = Constant(0.0) if polish_schedule is None else make_schedule(polish_schedule)
    ann = Annealer(polish_target, h0, strategy=polish_strategy, step_size=polish_step, schedule=sched,
                   iterations=int(iterations), tolerance=0.0, boundary=boundary, dx=dx,
                   seed=kernel_seed(rng))
    every = int(guard_every) if guard_every else max(h0.size, 1 << 16)
    best_held = held_err(h0)
    guard = {"best": best_held, "h": h0.copy(), "stall": 0, "next": every,
             "checks": [(0, coarse_mse(h0), best_held)]}
    held_start = best_held

    def guard_cb(state: CallbackState):
        if callback is not None and callback(state):
            return True
        if state.iteration < guard["next"]:
            return False
        guard["next"] = state.iteration + every
        e = held_err(ann.state.best_h)
        guard["checks"].append((state.iteration, coarse_mse(ann.state.best_h), e))
        if e < guard["best"]:
            guard.update(best=e, h=ann.state.best_h.copy(), stall=0)
        else:
            guard["stall"] += 1
        return guard["stall"] >= guard_patience

    pol = run_annealer(ann, initial_loss=ann.exact_loss(h0), callback=guard_cb, time_budget_s=remaining,
                       record_points=record_points, phase="polish")
    e_end = held_err(pol.heightfield)
    guard["checks"].append((pol.n_iters, coarse_mse(pol.heightfield), e_end))
    if e_end < guard["best"]:
        guard.update(best=e_end, h=pol.heightfield.copy())
    h = guard["h"]
    info.update(polish_moves=pol.n_iters, polish_accepted=pol.n_accepted, polish_status=pol.status,
                polish_step=polish_step, heldout_rel_error_after_projection=held_start,
                heldout_rel_error_after_polish=guard["best"], guard_checks=len(guard["checks"]),
                polish_stopped_by_guard=pol.status == "callback")
    loss = mse(measure_ndf(h, theta_edges=loss_ndf.theta_edges, phi_edges=loss_ndf.phi_edges,
                           boundary=boundary, dx=dx), loss_ndf)
    info["guard_curve"] = [[int(i), float(m), float(e)] for i, m, e in guard["checks"]]
    return _combine(proj, pol, h, loss, info, t_start, strategy, guard["checks"])


def _combine(proj: SynthesisResult, pol: SynthesisResult | None, h, loss, info, t_start, strategy,
             checks=()) -> SynthesisResult:
    """One result. The curve is the projection's, then the polish's guard checks (iterations offset
    past the projection's), each the loss-bin ``mse`` of the polish's best heightfield then."""
    parts = [proj.history]
    n_iters, n_acc, status, message = proj.n_iters, proj.n_accepted, proj.status, proj.message
    if pol is not None:
        c = np.array([(i, m) for i, m, _ in checks[1:]], dtype=np.float64).reshape(-1, 2)
        it = c[:, 0].astype(np.int64) + proj.n_iters
        parts.append(History(it, c[:, 1], c[:, 1], np.zeros(len(c)), np.full(len(c), np.nan)))
        n_iters += pol.n_iters
        n_acc += pol.n_accepted
        status = pol.status if pol.status != "callback" or not info.get("polish_stopped_by_guard") else "converged"
        message = (f"projection: {proj.message}; polish: "
                   + ("held-out error stopped improving" if info.get("polish_stopped_by_guard") else pol.message))
    hist = History.concat(parts)
    # best-so-far must be non-increasing across the joint
    hist = History(hist.iteration, hist.mse, np.minimum.accumulate(hist.best_mse), hist.temperature,
                   hist.acceptance_rate)
    return SynthesisResult(
        heightfield=h, loss=float(loss), initial_loss=proj.initial_loss, n_iters=int(n_iters),
        n_accepted=int(n_acc), history=hist, message=message, success=status != "interrupted",
        status=status, wall_time_s=time.perf_counter() - t_start, strategy=strategy, info=info,
    )
