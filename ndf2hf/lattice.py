"""Height-quantised output for measurements stored in coarse height steps.

Many instruments store heights as integer multiples of a quantum ``q`` (an ADC step). After the
plane is removed, every edge difference of such a measurement lies on a shifted lattice,
``h[y, x+1] - h[y, x] = q (a + o_x)`` and ``h[y+1, x] - h[y, x] = q (c + o_y)`` with integers
``a, c`` and fixed fractional offsets ``o_x, o_y`` (the removed plane's slope in quanta). Its facet
slopes then take only the values ``((a + o_x) q / dx, (c + o_y) q / dy)``: the measured NDF is a
sum of spikes, and at bins finer than the lattice no smooth surface can follow it.

A surface on the same lattice can. :func:`lattice_of` finds ``q`` and the offsets from a target's
facets; a heightfield is put on the lattice by :func:`quantise` (``h = q (K + o_x x + o_y y)`` with
``K`` integer; for a periodic tile the offsets are rounded to multiples of ``1 / n``, so that the
ramp wraps by a whole number of quanta: at most ``1 / (2 n)`` quantum off the measurement's);
:func:`lattice_match` then moves single heights by one quantum to lower the squared deviation of
the tile's cumulative facet count (lattice pairs ``p = (a, c)`` sorted by slope radius) from the
measurement's (scaled to the tile's number of facets): simulated annealing first (optional;
:func:`anneal_temperatures`), then greedily, while a move lowers it. Equal counts per pair mean
equal NDFs at every binning, since facets with one slope pair have one true area.

The sweep is a numba kernel (:func:`lattice_sweep`); :func:`lattice_sweep_reference` is the plain
NumPy reference (full recompute of the loss for every trial move) that the tests compare with.
Periodic boundary only.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .geometry import facet_slopes
from .options import ProjectionOptions

_P = ProjectionOptions  # the lattice options' defaults (one home)

logger = logging.getLogger(__name__)

__all__ = ["Lattice", "heights", "lattice_for", "snap_to_lattice", "lattice_counts", "lattice_loss", "lattice_match", "lattice_of", "lattice_sweep",
           "lattice_sweep_reference", "anneal_temperatures", "class_ends", "deviation", "pair_classes", "quantise",
           "tile_offsets"]

#: A value is on the lattice when it is within this fraction of a quantum of a lattice point.
ON_LATTICE_TOL = 1e-4
#: Largest slope-pair table (pairs) a solver builds; a finer lattice is left smooth.
MAX_TABLE = 4_000_000
#: Margin (lattice steps) of the count table beyond the measurement's own pairs.
TABLE_MARGIN = 2


@dataclass(frozen=True)
class Lattice:
    """A measurement's height lattice: quantum ``q`` (height unit), offsets ``o_x, o_y`` in
    quanta (in [-0.5, 0.5)), and the measurement's facet count per lattice pair.

    Attributes:
        q: the height quantum.
        o_x, o_y: the fractional offsets of the x and y edge differences, in quanta.
        a_min, c_min: the lowest integer pair indices of the count table.
        counts: float64, shape ``(n_a, n_c)``: the measurement's facets per pair ``(a, c)``; None
            when the table would have more than ``MAX_TABLE`` pairs (a lattice too fine to tabulate).
        n_facets: the measurement's number of (valid) facets.
        rms_levels: RMS edge difference in quanta (how coarse the lattice is for this surface).
    """

    q: float
    o_x: float
    o_y: float
    a_min: int
    c_min: int
    counts: np.ndarray | None
    n_facets: int
    rms_levels: float


def _quantum(d: np.ndarray) -> tuple[float, float] | None:
    """``(q, offset)`` of values ``d`` on a shifted lattice ``q (k + offset)``, or None."""
    d = d[np.isfinite(d)]
    if d.size < 2:
        return None
    u = np.unique(d)
    du = np.diff(u)
    scale = max(float(np.max(np.abs(u))), 1e-300)
    du = du[du > 1e-9 * scale]
    if du.size == 0:
        return None
    q = float(np.min(du))
    k = (u - u[0]) / q
    if np.max(np.abs(k - np.rint(k))) > ON_LATTICE_TOL:
        return None
    off = float(u[0] / q - math.floor(u[0] / q + 0.5))
    return q, off


def lattice_of(target) -> Lattice | None:
    """The height lattice of a target with its own facets (``target.facets``, ``target.dx``,
    ``target.dy``), or None when its edge differences are not on one common lattice."""
    f = getattr(target, "facets", None)
    if f is None or getattr(target, "heightfield", None) is None:
        return None
    dx, dy = float(target.dx), float(getattr(target, "dy", target.dx))
    ex, ey = f.s_x * dx, f.s_y * dy
    qx, qy = _quantum(ex), _quantum(ey)
    if qx is None or qy is None or not math.isclose(qx[0], qy[0], rel_tol=1e-6):
        return None
    rms = float(np.sqrt(np.mean(np.concatenate([ex, ey]) ** 2))) / qx[0]
    q = qx[0]
    a = np.rint(ex / q - qx[1]).astype(np.int64)
    c = np.rint(ey / q - qy[1]).astype(np.int64)
    a_min, c_min = int(a.min()) - TABLE_MARGIN, int(c.min()) - TABLE_MARGIN
    n_a, n_c = int(a.max()) - a_min + 1 + TABLE_MARGIN, int(c.max()) - c_min + 1 + TABLE_MARGIN
    if n_a * n_c > MAX_TABLE:  # too fine to tabulate
        return Lattice(q, qx[1], qy[1], a_min, c_min, None, int(ex.size), rms)
    counts = np.zeros((n_a, n_c))
    np.add.at(counts, (a - a_min, c - c_min), 1.0)
    return Lattice(q, qx[1], qy[1], a_min, c_min, counts, int(ex.size), rms)


def tile_offsets(lat: Lattice, shape) -> tuple[float, float, int, int]:
    """The offsets ``(o_x, o_y)`` a periodic tile of ``shape`` can carry (multiples of ``1 / n``) and
    the wrap corrections ``(w_x, w_y)`` (integers): the lattice index of the wrapping edge is
    ``K[y, 0] - K[y, nx - 1] + w_x`` (and alike along y)."""
    ny, nx = shape
    mx, my = round(lat.o_x * nx), round(lat.o_y * ny)
    return mx / nx, my / ny, -int(mx), -int(my)


def quantise(h: np.ndarray, lat: Lattice) -> tuple[np.ndarray, np.ndarray]:
    """``(K, h_q)``: the integer field (int64) nearest ``h / q`` minus the tile's ramp, and the
    periodic heightfield ``q (K + o_x x + o_y y)`` it stands for."""
    ny, nx = h.shape
    ox, oy, _, _ = tile_offsets(lat, h.shape)
    y, x = np.mgrid[0:ny, 0:nx]
    ramp = ox * x + oy * y
    k = np.rint(h / lat.q - ramp).astype(np.int64)
    return k, heights(k, lat)


def heights(k: np.ndarray, lat: Lattice) -> np.ndarray:
    """The heightfield of integer field ``k`` on the lattice (see :func:`quantise`)."""
    ny, nx = k.shape
    ox, oy, _, _ = tile_offsets(lat, k.shape)
    y, x = np.mgrid[0:ny, 0:nx]
    return lat.q * (k + ox * x + oy * y)


def _pairs_numpy(k: np.ndarray, lat: Lattice) -> tuple[np.ndarray, np.ndarray]:
    """Per facet (triangle order), the lattice pair ``(a, c)`` of a periodic tile, from the
    contract's facet slopes of :func:`heights` (independent of the kernel's indexing)."""
    h = heights(k, lat)
    sx, sy = facet_slopes(h, boundary="periodic", dx=1.0, dy=1.0)
    ox, oy, _, _ = tile_offsets(lat, k.shape)
    return np.rint(sx / lat.q - ox).astype(np.int64), np.rint(sy / lat.q - oy).astype(np.int64)


def _flat_index(a, c, lat: Lattice):
    n_a, n_c = lat.counts.shape
    ia, ic = a - lat.a_min, c - lat.c_min
    inside = (ia >= 0) & (ia < n_a) & (ic >= 0) & (ic < n_c)
    return np.where(inside, ia * n_c + ic, n_a * n_c)


def pair_classes(lat: Lattice, shape, *, min_count: float, sectors: int = 1, dx: float = 1.0,
                 dy: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(cls, target, sector)``: the class of every flat pair (``n_a * n_c`` pairs, then the
    overflow slot, which is a class of its own with target 0, the last), each class's target count
    (the measurement's facets scaled to the tile's ``2 ny nx``) and each class's sector (classes
    numbered sector by sector, by slope radius within one; the overflow class a sector of its own).

    Within each of ``sectors`` equal azimuth sectors (``phi_m`` of the pair's slope), the pairs
    sorted by slope radius are cut into runs that each hold at least ``min_count`` scaled facets
    (the last run of a sector joins the one before it when it holds fewer). ``min_count`` 0: every
    pair is its own class."""
    ny, nx = shape
    n_a, n_c = lat.counts.shape
    scale = 2.0 * ny * nx / lat.n_facets
    t = lat.counts.ravel() * scale
    ox, oy, _, _ = tile_offsets(lat, shape)
    a = np.arange(n_a)[:, None] + lat.a_min + ox
    c = np.arange(n_c)[None, :] + lat.c_min + oy
    sx = np.broadcast_to(a * lat.q / dx, (n_a, n_c)).ravel()
    sy = np.broadcast_to(c * lat.q / dy, (n_a, n_c)).ravel()
    phi = np.degrees(np.arctan2(-sy, -sx)) % 360.0
    sector = np.minimum((phi / 360.0 * int(sectors)).astype(np.int64), int(sectors) - 1)
    r = np.hypot(sx, sy)
    cls = np.empty(t.size + 1, dtype=np.int64)
    targets, sec = [], []
    for sct in range(int(sectors)):
        idx = np.nonzero(sector == sct)[0]
        idx = idx[np.argsort(r[idx], kind="stable")]
        acc, members = 0.0, []
        for j in idx:
            members.append(j)
            acc += t[j]
            if acc >= min_count:
                cls[members] = len(targets)
                targets.append(acc)
                sec.append(sct)
                acc, members = 0.0, []
        if members:
            if sec and sec[-1] == sct:  # a short last run joins the one before it
                cls[members] = len(targets) - 1
                targets[-1] += acc
            else:
                cls[members] = len(targets)
                targets.append(acc)
                sec.append(sct)
    cls[-1] = len(targets)
    targets.append(0.0)
    sec.append(int(sectors))
    return cls, np.asarray(targets), np.asarray(sec, dtype=np.int64)


def lattice_counts(k: np.ndarray, lat: Lattice, cls: np.ndarray, n_classes: int) -> np.ndarray:
    """The tile's facet count per class (``cls`` from :func:`pair_classes`)."""
    a, c = _pairs_numpy(k, lat)
    return np.bincount(cls[_flat_index(a, c, lat)], minlength=n_classes).astype(np.float64)


# --- the sweep kernel -----------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _pair(k, wx, wy, cy, cx, tri, a_min, c_min, n_a, n_c):
    """Flat pair index of triangle ``tri`` (0: T1, 1: T2) of cell ``(cy, cx)`` (periodic)."""
    ny, nx = k.shape
    cy = (cy + ny) % ny
    cx = (cx + nx) % nx
    if tri == 0:  # T1 (p00, p10, p11): x edge of row cy, y edge of column cx + 1
        ya, xa, yc, xc = cy, cx, cy, (cx + 1) % nx
    else:  # T2 (p00, p11, p01): x edge of row cy + 1, y edge of column cx
        ya, xa, yc, xc = (cy + 1) % ny, cx, cy, cx
    a = k[ya, (xa + 1) % nx] - k[ya, xa]
    if xa == nx - 1:
        a += wx
    c = k[(yc + 1) % ny, xc] - k[yc, xc]
    if yc == ny - 1:
        c += wy
    ia = a - a_min
    ic = c - c_min
    if ia < 0 or ia >= n_a or ic < 0 or ic >= n_c:
        return n_a * n_c
    return ia * n_c + ic


@njit(cache=True, inline="always")
def _six(k, wx, wy, y, x, a_min, c_min, n_a, n_c, out):
    """The pairs of the six triangles that have point ``(y, x)`` as a vertex."""
    out[0] = _pair(k, wx, wy, y, x, 0, a_min, c_min, n_a, n_c)
    out[1] = _pair(k, wx, wy, y, x, 1, a_min, c_min, n_a, n_c)
    out[2] = _pair(k, wx, wy, y, x - 1, 0, a_min, c_min, n_a, n_c)
    out[3] = _pair(k, wx, wy, y - 1, x - 1, 0, a_min, c_min, n_a, n_c)
    out[4] = _pair(k, wx, wy, y - 1, x - 1, 1, a_min, c_min, n_a, n_c)
    out[5] = _pair(k, wx, wy, y - 1, x, 1, a_min, c_min, n_a, n_c)


@njit(cache=True, inline="always")
def _shift(dev, lo, hi, s, apply):
    """``sum_k ((dev_k + s)^2 - dev_k^2)`` over ``k`` in ``[lo, hi)``; with ``apply``, ``dev += s`` there."""
    d = 0.0
    for k in range(lo, hi):
        d += 2.0 * s * dev[k] + 1.0
        if apply:
            dev[k] += s
    return d


@njit(cache=True, inline="always")
def _move(dev, end, i, j, apply):
    """One facet from class ``i`` to class ``j``: the change of ``sum dev^2``, ``dev`` being the
    cumulative count minus the cumulative target within each sector (``end[k]``: one past the last
    class of ``k``'s sector)."""
    if i == j:
        return 0.0
    if end[i] == end[j]:
        if i < j:
            return _shift(dev, i, j, -1.0, apply)
        return _shift(dev, j, i, 1.0, apply)
    return _shift(dev, i, end[i], -1.0, apply) + _shift(dev, j, end[j], 1.0, apply)


@njit(cache=True)
def lattice_sweep(k, wx, wy, cls, end, dev, a_min, c_min, n_a, n_c, order, u, temperature, costs):
    """One sweep over the points in ``order`` (flat indices): at each point the one-quantum move
    (+1 or -1; +1 on a tie) that changes ``sum dev^2`` least is made if it lowers it (by more than
    1e-9), or, at ``temperature`` T > 0, with the Metropolis probability: when ``u[j] < exp(-d / T)``
    (``d`` its change, ``u`` uniforms in [0, 1), one per point of ``order``; not read at T = 0,
    which is the greedy sweep).
    ``dev[k]`` is the tile's cumulative facet count minus the target's, over the classes of ``k``'s
    sector up to ``k`` (``end[k]``: one past the sector's last class); ``cls[p]`` is the class of
    flat pair ``p`` (the overflow slot ``n_a * n_c`` included). ``k`` and ``dev`` are updated in
    place; ``costs`` (length of ``order``) receives each point's best change ``d``.
    Returns ``(moves, loss change)``."""
    ny, nx = k.shape
    old = np.empty(6, np.int64)
    new = np.empty(6, np.int64)
    moves = 0
    total = 0.0
    for j in range(order.shape[0]):
        y = order[j] // nx
        x = order[j] % nx
        _six(k, wx, wy, y, x, a_min, c_min, n_a, n_c, old)
        for i in range(6):
            old[i] = cls[old[i]]
        best_d = np.inf
        best_s = 0
        for s in (1, -1):
            k[y, x] += s
            _six(k, wx, wy, y, x, a_min, c_min, n_a, n_c, new)
            k[y, x] -= s
            d = 0.0
            for i in range(6):
                new[i] = cls[new[i]]
                d += _move(dev, end, old[i], new[i], True)
            for i in range(5, -1, -1):
                _move(dev, end, new[i], old[i], True)
            if d < best_d:
                best_d = d
                best_s = s
        costs[j] = best_d
        if not (best_d < -1e-9 or (temperature > 0.0 and u[j] < math.exp(-best_d / temperature))):
            best_s = 0
        if best_s != 0:
            k[y, x] += best_s
            _six(k, wx, wy, y, x, a_min, c_min, n_a, n_c, new)
            for i in range(6):
                _move(dev, end, old[i], cls[new[i]], True)
            moves += 1
            total += best_d
    return moves, total


def class_ends(cls_sector: np.ndarray) -> np.ndarray:
    """``end[k]``: one past the last class of class ``k``'s sector (classes numbered per sector
    in order; ``cls_sector[k]`` is class ``k``'s sector)."""
    cls_sector = np.asarray(cls_sector)
    last = np.r_[np.nonzero(np.diff(cls_sector))[0] + 1, cls_sector.size]
    return last[np.searchsorted(last, np.arange(cls_sector.size), side="right")]


def deviation(counts: np.ndarray, target: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Per class, the cumulative ``counts - target`` within its sector (the sweep's ``dev``)."""
    d = counts - target
    out = np.empty_like(d)
    start = 0
    for e in np.unique(end):
        out[start:e] = np.cumsum(d[start:e])
        start = e
    return out


def lattice_loss(k: np.ndarray, lat: Lattice, cls: np.ndarray, target: np.ndarray, end: np.ndarray) -> float:
    """``sum dev^2`` of integer field ``k`` (the sweep's objective, see :func:`lattice_sweep`)."""
    n = lattice_counts(k, lat, cls, target.size)
    return float(np.sum(deviation(n, target, end) ** 2))


def lattice_sweep_reference(k: np.ndarray, lat: Lattice, cls: np.ndarray, target: np.ndarray, end: np.ndarray,
                            order: np.ndarray, u: np.ndarray | None = None, temperature: float = 0.0) -> int:
    """:func:`lattice_sweep` in plain NumPy, recomputing the whole loss (:func:`lattice_loss`,
    from the contract's facet slopes) for every trial move. ``k`` is updated in place; returns the
    number of moves. For small tiles (tests)."""
    ny, nx = k.shape
    moves = 0
    for j, idx in enumerate(order):
        y, x = divmod(int(idx), nx)
        base = lattice_loss(k, lat, cls, target, end)
        best_d, best_s = math.inf, 0
        for s in (1, -1):
            k[y, x] += s
            d = lattice_loss(k, lat, cls, target, end) - base
            k[y, x] -= s
            if d < best_d:
                best_d, best_s = d, s
        if not (best_d < -1e-9 or (temperature > 0 and u[j] < math.exp(-best_d / temperature))):
            best_s = 0
        if best_s:
            k[y, x] += best_s
            moves += 1
    return moves


def anneal_temperatures(costs: np.ndarray, sweep: int, anneal_sweeps: int, t_start: float, t_end: float) -> float:
    """The temperature of annealed sweep ``sweep`` (1 .. ``anneal_sweeps - 1``; sweep 0 is greedy):
    the median positive move cost ``d`` of the sweep before (``costs``, :func:`lattice_sweep`)
    times a factor falling geometrically from ``t_start`` (sweep 1) to ``t_end`` (the last), so
    the schedule scales itself to the tile and the lattice; 0 when no move would cost anything."""
    pos = costs[costs > 0]
    if pos.size == 0:
        return 0.0
    f = t_start * (t_end / t_start) ** ((sweep - 1) / max(anneal_sweeps - 2, 1))
    return float(f * np.median(pos))


def lattice_match(k: np.ndarray, lat: Lattice, *, sweeps: int, rng: np.random.Generator, min_count: float,
                  sectors: int = 1, dx: float = 1.0, dy: float = 1.0, anneal_sweeps: int = 0,
                  t_start: float = _P.lattice_t_start, t_end: float = _P.lattice_t_end) -> tuple[np.ndarray, int]:
    """One-quantum moves (:func:`lattice_sweep`) from integer field ``k`` (not changed) over the
    classes of :func:`pair_classes`: first ``anneal_sweeps`` sweeps of simulated annealing (the
    first greedy, then the temperatures of :func:`anneal_temperatures`), which get out of the
    greedy moves' local minima (top-1: the greedy sweeps alone stop with the cumulative counts
    off by up to 97 facets in waves 2-3 quanta long across the radii 3-13 quanta, where every single move
    would shift some of its six facets the wrong way); then at most ``sweeps`` greedy sweeps, until one
    moves nothing. Each sweep visits the points in an order drawn from ``rng`` (and, annealing, one
    uniform per point), so a seed gives one result. Returns ``(k, total moves)``."""
    k = np.array(k, dtype=np.int64, copy=True)
    _, _, wx, wy = tile_offsets(lat, k.shape)
    cls, target, sector = pair_classes(lat, k.shape, min_count=min_count, sectors=sectors, dx=dx, dy=dy)
    end = class_ends(sector)
    dev = deviation(lattice_counts(k, lat, cls, target.size), target, end)
    n_a, n_c = lat.counts.shape
    args = (np.int64(wx), np.int64(wy), cls, end, dev, np.int64(lat.a_min), np.int64(lat.c_min), np.int64(n_a),
            np.int64(n_c))
    total = 0
    costs = np.zeros(k.size)
    for i in range(int(anneal_sweeps)):
        order = rng.permutation(k.size).astype(np.int64)
        u = rng.random(k.size)
        temp = 0.0 if i == 0 else anneal_temperatures(costs, i, int(anneal_sweeps), t_start, t_end)
        moves, d = lattice_sweep(k, *args, order, u, temp, costs)
        total += int(moves)
        logger.debug("lattice annealing sweep %d (T %.4g): %d moves, loss change %.6g", i, temp, moves, d)
    for i in range(int(sweeps)):
        order = rng.permutation(k.size).astype(np.int64)
        moves, d = lattice_sweep(k, *args, order, np.empty(0), 0.0, costs)
        total += int(moves)
        logger.debug("lattice sweep %d: %d moves, loss change %.6g", i, moves, d)
        if moves == 0:
            break
    return k, total


def lattice_for(target, *, max_levels: float, boundary: str, dx: float, dy: float) -> Lattice | None:
    """The target's height lattice when a solver's output should be put on it: ``max_levels`` > 0,
    a periodic output at the target's own spacing, the target's heights on a lattice whose RMS edge
    difference is at most ``max_levels`` quanta, and a slope-pair table of at most ``MAX_TABLE``
    pairs. Else None (the reason logged)."""
    if max_levels <= 0 or boundary != "periodic" or getattr(target, "heightfield", None) is None:
        return None
    if not (np.isclose(float(target.dx), dx, rtol=1e-9)
            and np.isclose(float(getattr(target, "dy", target.dx)), dy, rtol=1e-9)):
        return None
    lat = lattice_of(target)
    if lat is None:
        return None
    if lat.rms_levels > max_levels:
        logger.info("target heights on a lattice of %d levels per RMS edge difference (> %g): smooth output",
                    round(lat.rms_levels), max_levels)
        return None
    if lat.counts is None:
        logger.info("target's lattice slope table would have more than %d pairs: smooth output", MAX_TABLE)
        return None
    return lat


def snap_to_lattice(h: np.ndarray, lat: Lattice, *, sweeps: int, rng: np.random.Generator, sectors: int,
                    dx: float, dy: float, anneal_sweeps: int = 0, t_start: float = _P.lattice_t_start,
                    t_end: float = _P.lattice_t_end) -> tuple[np.ndarray, dict]:
    """``h`` put on the lattice (:func:`quantise`) and matched (:func:`lattice_match`, classes per
    slope pair within ``sectors`` azimuth sectors). Returns ``(heights, info)``, info
    ``lattice_quantum`` and ``lattice_moves``."""
    k, _ = quantise(h, lat)
    k, moves = lattice_match(k, lat, sweeps=sweeps, rng=rng, min_count=0.0, sectors=sectors, dx=dx, dy=dy,
                             anneal_sweeps=anneal_sweeps, t_start=t_start, t_end=t_end)
    return heights(k, lat), {"lattice_quantum": lat.q, "lattice_moves": moves}
