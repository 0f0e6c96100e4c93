"""Ray casting on periodic triangulated heightfields: sample points, the visibility kernels, a reference.

Facets are the triangles of the periodic triangulation of :mod:`ndf2hf.geometry`; directions
``(theta_i, phi_i)`` are in degrees (:mod:`ndf2hf.directions`). A sample point is *visible* from
``omega`` if its facet faces ``omega`` and the ray from it towards ``omega`` never passes below the
periodically tiled surface.

Ray casting
-----------
The triangulated surface is continuous and linear on each triangle, so along a ray the height
difference ``f(s) = z_ray(s) - h(x(s), y(s))`` is piecewise linear in the horizontal distance ``s``
with breakpoints where the ray's ground track crosses a cell edge or a cell diagonal (``x - y`` an
integer in grid units). The kernel (:func:`_visibility_kernel`) walks the cells of the ground track
with a 2-D DDA (Amanatides & Woo 1987) in unwrapped cell coordinates, wrapping indices into the
periodic field, and evaluates ``f`` at every breakpoint; the ray is occluded iff some
``f < -tol`` (``tol`` ~1e-10 of the height scale, so a ray grazing a ridge counts as visible). It
stops once ``z_ray > max(h)``. This is exact for the triangulation (no fixed step). Rays at
``theta_i = 0`` are vertical and never occluded (the field is single valued): the result is exactly
1 there. The plain-Python reference :func:`visibility_reference` intersects each ray with every
triangle of every periodic copy of the field it can reach (Moeller & Trumbore 1997).

Sample points (:func:`sample_points`): ``k = m^2`` points per triangle, one in each of the
``m^2`` sub-triangles of a regular subdivision: a term of Roberts' R2 sequence (``rng`` None), or one uniform random point in each
sub-triangle (stratified sampling, deterministic per seed); if fewer rays than triangles are asked
for, a stratified subset of triangles with one point each (one triangle drawn from each of ``N`` strata
of consecutive triangles in Z-order of their cells, i.e. compact 2-D blocks; each stands for its
stratum). Each point stands for ``1/k`` of its facet.

Bounded marching (max pyramid)
-----------------------------
:func:`tile_maxima` stores, per tile of ``T x T`` cells (``T`` in :data:`TILE_SIZES`, coarse first), the
maximum height of the tile's vertices (including the far edges, so every triangle of the tile lies
below it; partial tiles at the field's edges when ``T`` does not divide it). The surface on a
triangle is a convex combination of its vertices, and the ray rises monotonically, so once the
ray's height where it enters a tile exceeds that tile's maximum, it cannot meet the surface inside
the tile: :func:`_visibility_kernel_tiled` jumps to the tile's exit and restarts the cell DDA there.
Coarse tiles are tried first. A ray along a row, a column or (on a square field) a diagonal
only ever visits a band of a few lines (:func:`line_tops`), so it stops once it is above that
band's maximum instead of the field's: a GGX surface has a few spikes hundreds of RMS heights
tall, and climbing to them cost visible grazing rays about a hundred tile jumps. The decisions are those of the global-max kernel (only the DDA's
floating-point bookkeeping differs after a jump; tested equal, and equal to the reference); ``method="global"`` keeps the previous kernel,
which marches every cell until the ray passes the field's global maximum.

Kernels run in chunks of :data:`_CHUNK` rays on a thread pool (they release the GIL); the result
does not depend on the number of workers.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from numbers import Integral

import numpy as np
from numba import njit

from .threads import max_threads
from .directions import DEG, check_directions, check_theta
from .directions import omega as _omega
from .geometry import check_dx, check_heightfield
from .geometry import facet_slopes as _facet_slopes

__all__ = [
    "METHODS",
    "SamplePoints",
    "TILE_SIZES",
    "cast",
    "front_factor",
    "line_tops",
    "sample_points",
    "tile_maxima",
    "visibility",
    "visibility_reference",
]

#: Rays per thread chunk; smaller jobs run in one call.
_CHUNK = 1 << 15

#: Tile sizes of the max pyramid, in cells, coarse first.
TILE_SIZES = (64, 8)

#: Kernels: ``"tiled"`` (max pyramid, default) and ``"global"`` (march until above the global max).
METHODS = ("tiled", "global")


# --------------------------------------------------------------------------------------------
# sample points
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SamplePoints:
    """Ray origins on the facets of a periodic ``(ny, nx)`` field, each array of shape ``(N,)``.

    Attributes
    ----------
    shape : (int, int)
        ``(ny, nx)`` of the heightfield they belong to.
    cell_x, cell_y : numpy.ndarray of int64
        The cell (column, row) of each point.
    tri : numpy.ndarray of int64
        Triangle ``k`` in its cell (0: ``T1 = (p00, p10, p11)``, 1: ``T2 = (p00, p11, p01)``).
    a, b : numpy.ndarray of float64
        Local coordinates in the cell, in ``[0, 1]`` (``a >= b`` in ``T1``, ``a <= b`` in ``T2``).
    facet : numpy.ndarray of int64
        Triangle number ``2 * (cell_y * nx + cell_x) + tri`` (the order of
        :func:`ndf2hf.geometry.facet_slopes`).
    weight : numpy.ndarray of float64
        Share of its facet each point stands for (``1/k``, or its stratum's size for a subset),
        so ``sum(weight * q[facet])`` estimates ``sum_f q_f`` for any per-facet ``q``.
    """

    shape: tuple[int, int]
    cell_x: np.ndarray
    cell_y: np.ndarray
    tri: np.ndarray
    a: np.ndarray
    b: np.ndarray
    facet: np.ndarray
    weight: np.ndarray

    @property
    def size(self) -> int:
        return int(self.facet.size)


_R2_G = 1.324717957244746  # plastic number, x^3 = x + 1
_R2_A1, _R2_A2 = 1.0 / _R2_G, 1.0 / _R2_G**2


def _subtriangles(m: int) -> np.ndarray:
    """Corners ``(p, q)`` of the ``m^2`` sub-triangles of the reference triangle, shape ``(m^2, 3, 2)``."""
    out = []
    for i in range(m):
        for j in range(m - i):
            out.append([(i, j), (i + 1, j), (i, j + 1)])
            if i + j <= m - 2:
                out.append([(i + 1, j), (i, j + 1), (i + 1, j + 1)])
    return np.asarray(out, dtype=np.float64) / m


def _morton(cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
    """Z-order (Morton) code of cells ``(cx, cy)``, int64 (interleaved bits, x lowest)."""
    code = np.zeros(cx.shape, dtype=np.int64)
    top = int(max(cx.max(initial=0), cy.max(initial=0))).bit_length()  # the bits above are all 0
    for bit in range(min(top, 31)):
        code |= ((cx >> bit) & 1) << (2 * bit)
        code |= ((cy >> bit) & 1) << (2 * bit + 1)
    return code


def _stratified_subset(ny: int, nx: int, n: int, gen) -> tuple[np.ndarray, np.ndarray]:
    """``n`` of the ``2 ny nx`` triangles, one uniformly drawn from each of ``n`` strata of consecutive
    triangles in Z-order of their cells (compact 2-D blocks), sorted; weights: the strata sizes."""
    n_tri = 2 * ny * nx
    cell = np.arange(ny * nx, dtype=np.int64)
    order = np.argsort(_morton(cell % nx, cell // nx), kind="stable")
    tri_order = (2 * order[:, None] + np.arange(2)[None, :]).ravel()  # both triangles of a cell together
    edges = (np.arange(n + 1, dtype=np.int64) * n_tri) // n
    size = np.diff(edges)
    pick = edges[:-1] + np.minimum((gen.random(n) * size).astype(np.int64), size - 1)
    facet = tri_order[pick]
    srt = np.argsort(facet, kind="stable")
    return facet[srt].astype(np.int64), size[srt].astype(np.float64)


def sample_points(shape, *, n_samples=None, rng=None) -> SamplePoints:
    """Ray origins on the ``2 * ny * nx`` triangles of a periodic field of shape ``(ny, nx)``.

    Parameters
    ----------
    shape : (int, int)
        ``(ny, nx)``.
    n_samples : int or None
        Rays per direction, roughly. None: one per triangle. At least the number of triangles:
        ``k = m^2`` per triangle with ``m = floor(sqrt(n_samples / n_triangles))``. Fewer: a stratified
        subset of ``n_samples`` triangles (one per Z-order stratum, drawn from ``rng``, or seed 0 if
        ``rng`` is None), one
        point each.
    rng : numpy.random.Generator, int or None
        None: each point is a term of Roberts' R2 sequence folded into its sub-triangle (fully
        deterministic). Otherwise one
        uniform random point per sub-triangle (stratified), deterministic per seed.

    Returns
    -------
    SamplePoints
    """
    ny, nx = (int(shape[0]), int(shape[1]))
    n_tri = 2 * ny * nx
    gen = None if rng is None else np.random.default_rng(rng)
    if n_samples is None:
        n_samples = n_tri
    if isinstance(n_samples, bool) or not isinstance(n_samples, (Integral, np.integer)) or n_samples < 1:
        raise ValueError(f"n_samples must be a positive integer or None, got {n_samples!r}")
    n_samples = int(n_samples)
    if n_samples >= n_tri:
        m = max(1, math.isqrt(n_samples // n_tri))
        facet = np.repeat(np.arange(n_tri, dtype=np.int64), m * m)
        sub = _subtriangles(m)  # (k, 3, 2)
        k = sub.shape[0]
        corners = np.broadcast_to(sub[None], (n_tri, k, 3, 2)).reshape(-1, 3, 2)
        weight = np.full(facet.size, 1.0 / k)
    else:
        facet, weight = _stratified_subset(ny, nx, n_samples, gen if gen is not None else np.random.default_rng(0))
        corners = np.broadcast_to(_subtriangles(1), (facet.size, 3, 2))
    v0, v1, v2 = corners[:, 0], corners[:, 1], corners[:, 2]
    if gen is None:
        # Roberts' R2 sequence (the 2-D golden-ratio Kronecker sequence), one term per point
        i = np.arange(facet.size, dtype=np.float64)
        r1 = np.mod(0.5 + i * _R2_A1, 1.0)
        r2 = np.mod(0.5 + i * _R2_A2, 1.0)
    else:
        r1 = gen.random(facet.size)
        r2 = gen.random(facet.size)
    fold = r1 + r2 > 1.0
    r1 = np.where(fold, 1.0 - r1, r1)
    r2 = np.where(fold, 1.0 - r2, r2)
    pq = v0 + r1[:, None] * (v1 - v0) + r2[:, None] * (v2 - v0)
    p, q = pq[:, 0], pq[:, 1]
    tri = facet % 2
    cell = facet // 2
    # T1 = (p00, p10, p11): (a, b) = p (1, 0) + q (1, 1); T2 = (p00, p11, p01): p (1, 1) + q (0, 1)
    a = np.where(tri == 0, p + q, p)
    b = np.where(tri == 0, q, p + q)
    return SamplePoints(
        shape=(ny, nx),
        cell_x=(cell % nx).astype(np.int64),
        cell_y=(cell // nx).astype(np.int64),
        tri=tri.astype(np.int64),
        a=np.clip(a, 0.0, 1.0),
        b=np.clip(b, 0.0, 1.0),
        facet=facet,
        weight=weight,
    )


# --------------------------------------------------------------------------------------------
# the kernel
# --------------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _wrap(k, n):
    """Index ``k`` of a periodic axis of ``n`` cells, in ``[0, n)``."""
    k = k % n
    if k < 0:
        k += n
    return k


@njit(cache=True, inline="always")
def _step(k, step, n):
    """Wrapped index ``k`` (in ``[0, n)``) moved by ``step`` (-1, 0 or 1) on a periodic axis of
    ``n`` cells, without a division (the walk's per-cell update; :func:`_wrap` for any ``k``)."""
    k += step
    if k == n:
        return 0
    if k < 0:
        return n - 1
    return k


@njit(cache=True, inline="always")
def _axis_start(c, k, w0, big):
    """Where a ray starts marching along one axis (a DDA): direction component ``c``, current cell
    ``k``, position ``w0`` (in cells). Returns ``(step, s to the next cell edge, s between
    edges)``; a ray that does not move along the axis never reaches an edge (``big``)."""
    if c > 0.0:
        return 1, (k + 1 - w0) / c, 1.0 / c
    if c < 0.0:
        return -1, (w0 - k) / -c, -1.0 / c
    return 0, big, big


@njit(cache=True, inline="always")
def _cell_height(h, i, j, a, b):
    """Surface height at local ``(a, b)`` of unwrapped cell ``(i, j)`` (column, row) of periodic ``h``."""
    ny, nx = h.shape
    ii = _wrap(i, nx)
    jj = _wrap(j, ny)
    return _wrapped_height(h, ii, jj, _step(ii, 1, nx), _step(jj, 1, ny), a, b)


@njit(cache=True, inline="always")
def _wrapped_height(h, ii, jj, i1, j1, a, b):
    """:func:`_cell_height` of the cell with wrapped indices ``(ii, jj)`` and far corner ``(i1, j1)``
    (``ii + 1``, ``jj + 1`` wrapped): the same arithmetic, no index wrapping."""
    h00 = h[jj, ii]
    if a >= b:  # T1 = (p00, p10, p11)
        h10 = h[jj, i1]
        return h00 + a * (h10 - h00) + b * (h[j1, i1] - h10)
    h01 = h[j1, ii]  # T2 = (p00, p11, p01)
    return h00 + a * (h[j1, i1] - h01) + b * (h01 - h00)


@njit(cache=True, inline="always")
def _clamp01(x):
    if x < 0.0:
        return 0.0
    if x > 1.0:
        return 1.0
    return x


@njit(cache=True, nogil=True)
def _visibility_kernel(h, cell_x, cell_y, a0, b0, active, cx, cy, rise, hmax, tol, out):
    """Visibility of rays from sample points towards one direction over the periodic surface.

    Parameters
    ----------
    h : float64 (ny, nx)
        Heights, periodic.
    cell_x, cell_y : int64 (N,)
        Cell of each ray origin.
    a0, b0 : float64 (N,)
        Local coordinates of the origins in their cells.
    active : uint8 (N,)
        1 for origins on front-facing facets; others are written 0 without casting.
    cx, cy : float
        Unit horizontal direction of the ray (``cos phi_i``, ``sin phi_i``); unused if ``rise`` is inf.
    rise : float
        Height gained per grid cell of horizontal travel, ``dx / tan(theta_i)`` (inf: vertical).
    hmax : float
        Maximum height of the field; a ray above it is visible.
    tol : float
        An origin is occluded iff the ray passes more than ``tol`` below the surface.
    out : uint8 (N,)
        1 visible, 0 occluded or inactive.
    """
    big = 1e300
    for n in range(cell_x.size):
        if active[n] == 0:
            out[n] = 0
            continue
        if not rise < big:
            out[n] = 1
            continue
        i = cell_x[n]
        j = cell_y[n]
        ua = a0[n]
        vb = b0[n]
        z0 = _cell_height(h, i, j, ua, vb)
        u0 = i + ua
        v0 = j + vb
        step_i, tmax_x, tdel_x = _axis_start(cx, i, u0, big)
        step_j, tmax_y, tdel_y = _axis_start(cy, j, v0, big)
        dg = cx - cy
        s_in = 0.0
        vis = 1
        while z0 + s_in * rise <= hmax:
            s_out = tmax_x if tmax_x < tmax_y else tmax_y
            # the cell diagonal a = b, where the ray passes from one triangle to the other
            if dg != 0.0:
                s_d = ((v0 - j) - (u0 - i)) / dg
                if s_d > s_in and s_d < s_out:
                    a = _clamp01(u0 + s_d * cx - i)
                    zs = _cell_height(h, i, j, a, a)
                    if z0 + s_d * rise - zs < -tol:
                        vis = 0
                        break
            a = _clamp01(u0 + s_out * cx - i)
            b = _clamp01(v0 + s_out * cy - j)
            zs = _cell_height(h, i, j, a, b)
            if z0 + s_out * rise - zs < -tol:
                vis = 0
                break
            if tmax_x < tmax_y:
                i += step_i
                s_in = tmax_x
                tmax_x += tdel_x
            else:
                j += step_j
                s_in = tmax_y
                tmax_y += tdel_y
        out[n] = vis


@njit(cache=True, nogil=True)
def _visibility_kernel_tiled(h, cell_x, cell_y, a0, b0, active, cx, cy, rise, hmax, tol,
                             tmax_c, t_c, tmax_f, t_f, line_kind, line_top, out):
    """:func:`_visibility_kernel` with a two-level max pyramid: skip tiles the ray passes above.

    Parameters
    ----------
    h, cell_x, cell_y, a0, b0, active, cx, cy, rise, hmax, tol, out
        As :func:`_visibility_kernel`.
    tmax_c : float64 (ceil(ny / t_c), ceil(nx / t_c))
        Maximum vertex height per coarse tile of ``t_c x t_c`` cells (:func:`tile_maxima`).
    t_c : int
        Coarse tile size in cells.
    tmax_f, t_f
        The same for the fine tiles.
    line_kind : int
        Which cells the ray can ever visit, for a tighter stop than ``hmax`` (:func:`line_tops`):
        0 any (stop above ``hmax``), 1 a band of rows (``cy == 0``; ``line_top`` by the origin's
        ``cell_y``), 2 a band of columns (``cx == 0``; by ``cell_x``), 3 a band of diagonals of a
        square field (``cx == cy``; by ``(cell_x - cell_y) mod n``), 4 of anti-diagonals
        (``cx == -cy``; by ``(cell_x + cell_y) mod n``).
    line_top : float64 (n_lines,)
        The maximum vertex height over the cells of each band (unused if ``line_kind`` is 0).

    Where the ray enters a tile (its lowest point there, the ray rises) strictly above the tile's
    maximum, it cannot meet any triangle of the tile: the walk jumps to the cell where the ray leaves
    the tile and restarts the DDA there. Otherwise the cell is checked as in the plain kernel.
    The walk stops once the ray is above every cell it can still visit (``line_top`` of its band,
    else ``hmax``): the decisions are those of the global kernel.
    """
    big = 1e300
    ny, nx = h.shape
    # tile of each wrapped column / row, per level (no integer division in the walk)
    tile_cx = np.arange(nx) // t_c
    tile_cy = np.arange(ny) // t_c
    tile_fx = np.arange(nx) // t_f
    tile_fy = np.arange(ny) // t_f
    for n in range(cell_x.size):
        if active[n] == 0:
            out[n] = 0
            continue
        if not rise < big:
            out[n] = 1
            continue
        i = cell_x[n]
        j = cell_y[n]
        if line_kind == 1:
            top = line_top[j]
        elif line_kind == 2:
            top = line_top[i]
        elif line_kind == 3:
            top = line_top[(i - j) % nx]
        elif line_kind == 4:
            top = line_top[(i + j) % nx]
        else:
            top = hmax
        ua = a0[n]
        vb = b0[n]
        z0 = _cell_height(h, i, j, ua, vb)
        u0 = i + ua
        v0 = j + vb
        step_i, tmax_x, tdel_x = _axis_start(cx, i, u0, big)
        step_j, tmax_y, tdel_y = _axis_start(cy, j, v0, big)
        dg = cx - cy
        s_in = 0.0
        vis = 1
        # wrapped indices of the current cell and of its far corner, kept in step with (i, j)
        ii = _wrap(i, nx)
        jj = _wrap(j, ny)
        i1 = _step(ii, 1, nx)
        j1 = _step(jj, 1, ny)
        while z0 + s_in * rise <= top:
            z_in = z0 + s_in * rise
            jumped = False
            for level in range(2):
                if level == 0:
                    t = t_c
                    ti = tile_cx[ii]
                    tj = tile_cy[jj]
                    m = tmax_c[tj, ti]
                else:
                    t = t_f
                    ti = tile_fx[ii]
                    tj = tile_fy[jj]
                    m = tmax_f[tj, ti]
                if not z_in > m:
                    continue
                # the tile's cells, unwrapped: [x_lo, x_hi) x [y_lo, y_hi)
                x_lo = i - ii + ti * t
                x_hi = i - ii + min(ti * t + t, nx)
                y_lo = j - jj + tj * t
                y_hi = j - jj + min(tj * t + t, ny)
                if cx > 0.0:
                    sx = (x_hi - u0) / cx
                elif cx < 0.0:
                    sx = (x_lo - u0) / cx
                else:
                    sx = big
                if cy > 0.0:
                    sy = (y_hi - v0) / cy
                elif cy < 0.0:
                    sy = (y_lo - v0) / cy
                else:
                    sy = big
                if sx <= sy:
                    s_new = sx
                    i = x_hi if cx > 0.0 else x_lo - 1
                    j = int(math.floor(v0 + s_new * cy))
                    j = min(max(j, y_lo), y_hi - 1)
                else:
                    s_new = sy
                    j = y_hi if cy > 0.0 else y_lo - 1
                    i = int(math.floor(u0 + s_new * cx))
                    i = min(max(i, x_lo), x_hi - 1)
                if s_new > s_in:
                    s_in = s_new
                _, tmax_x, _ = _axis_start(cx, i, u0, big)
                _, tmax_y, _ = _axis_start(cy, j, v0, big)
                ii = _wrap(i, nx)
                jj = _wrap(j, ny)
                i1 = _step(ii, 1, nx)
                j1 = _step(jj, 1, ny)
                jumped = True
                break
            if jumped:
                continue
            s_out = tmax_x if tmax_x < tmax_y else tmax_y
            # the cell diagonal a = b, where the ray passes from one triangle to the other
            if dg != 0.0:
                s_d = ((v0 - j) - (u0 - i)) / dg
                if s_d > s_in and s_d < s_out:
                    a = _clamp01(u0 + s_d * cx - i)
                    zs = _wrapped_height(h, ii, jj, i1, j1, a, a)
                    if z0 + s_d * rise - zs < -tol:
                        vis = 0
                        break
            a = _clamp01(u0 + s_out * cx - i)
            b = _clamp01(v0 + s_out * cy - j)
            zs = _wrapped_height(h, ii, jj, i1, j1, a, b)
            if z0 + s_out * rise - zs < -tol:
                vis = 0
                break
            if tmax_x < tmax_y:
                i += step_i
                s_in = tmax_x
                tmax_x += tdel_x
                i1 = ii if step_i < 0 else _step(i1, 1, nx)
                ii = _step(ii, step_i, nx)
            else:
                j += step_j
                s_in = tmax_y
                tmax_y += tdel_y
                j1 = jj if step_j < 0 else _step(j1, 1, ny)
                jj = _step(jj, step_j, ny)
        out[n] = vis


@njit(cache=True)
def _weighted_sums(vis, w):
    """``(sum w[vis == 1], sum w)`` in one sequential pass (so all-visible gives exactly equal sums)."""
    num = 0.0
    den = 0.0
    for n in range(w.size):
        den += w[n]
        if vis[n] != 0:
            num += w[n]
    return num, den


# --------------------------------------------------------------------------------------------
# visibility: kernel wrapper and reference
# --------------------------------------------------------------------------------------------
def front_factor(s_x: np.ndarray, s_y: np.ndarray, omega) -> np.ndarray:
    """``max(0, omega_z - s_x omega_x - s_y omega_y)`` per triangle, the shape of ``s_x``.

    Times ``dx^2 / 2`` it is ``A_f <omega, m_f>+`` (true area times the cosine with the facet normal).
    """
    ox, oy, oz = omega
    return np.maximum(0.0, oz - s_x * ox - s_y * oy)


def _front_factor(h: np.ndarray, dx: float, omega) -> np.ndarray:
    """:func:`front_factor` of the periodic facets of ``h``, shape ``(2 ny nx,)``."""
    return front_factor(*_facet_slopes(h, boundary="periodic", dx=dx), omega)


def _height_tol(h: np.ndarray, dx: float) -> float:
    return 1e-10 * (float(np.max(np.abs(h))) + float(np.ptp(h)) + dx)


def _check_points(points: SamplePoints, h: np.ndarray) -> None:
    if not isinstance(points, SamplePoints):
        raise ValueError(f"points must be SamplePoints, got {type(points).__name__}")
    if tuple(points.shape) != h.shape:
        raise ValueError(f"sample points are for shape {points.shape}, the heightfield has {h.shape}")


def _check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
    return method


def tile_maxima(h, tile: int) -> np.ndarray:
    """Maximum vertex height of each ``tile x tile`` block of cells of periodic ``h``.

    Block ``(J, I)`` holds cells ``[J tile, min((J + 1) tile, ny)) x [I tile, min((I + 1) tile, nx))``
    (the last block of a side is partial if ``tile`` does not divide it); its maximum is over the
    vertices of those cells, i.e. rows ``J tile .. min((J + 1) tile, ny)`` inclusive (row ``ny`` is
    row 0, periodic) and the same for columns, so every triangle of the block lies below it.

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``, shape ``(ny, nx)``.
    tile : int
        Block size in cells, positive.

    Returns
    -------
    numpy.ndarray
        Shape ``(ceil(ny / tile), ceil(nx / tile))``, float64.
    """
    h = check_heightfield(h)
    if isinstance(tile, bool) or not isinstance(tile, (Integral, np.integer)) or tile < 1:
        raise ValueError(f"tile must be a positive integer, got {tile!r}")
    ny, nx = h.shape
    hp = np.pad(h, ((0, 1), (0, 1)), mode="wrap")  # (ny + 1, nx + 1)
    rows = np.arange(0, ny, tile)
    cols = np.arange(0, nx, tile)
    r = np.maximum.reduceat(hp, rows, axis=0)  # rows [J t, (J + 1) t) and the last to ny inclusive
    r[:-1] = np.maximum(r[:-1], hp[rows[1:]])
    c = np.maximum.reduceat(r, cols, axis=1)
    c[:, :-1] = np.maximum(c[:, :-1], r[:, cols[1:]])
    return np.ascontiguousarray(c)


def visibility(h, points: SamplePoints, theta_deg: float, phi_deg: float, *, dx: float = 1.0,
               workers: int | None = None, method: str = "tiled") -> np.ndarray:
    """Which sample points of periodic ``h`` see direction ``(theta_deg, phi_deg)`` (numba kernel).

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``, shape ``(ny, nx)``, periodic.
    points : SamplePoints
        Ray origins (see :func:`sample_points`).
    theta_deg, phi_deg : float
        Direction, degrees, ``0 <= theta_deg < 90``.
    dx : float
        Grid spacing.
    workers : int or None
        Threads (the kernel releases the GIL); default: all cores. The result does not depend on it.
    method : {"tiled", "global"}
        Kernel (see the module docstring); both give the same decisions.

    Returns
    -------
    numpy.ndarray of bool, shape ``(N,)``
        True where the point's facet faces ``omega`` and the ray is not occluded.
    """
    return cast(h, points, [(theta_deg, phi_deg)], dx=dx, workers=workers, method=method)[0].astype(bool)


def cast(h, points: SamplePoints, directions, *, dx: float = 1.0, workers: int | None = None,
         method: str = "tiled", facet_slopes=None) -> np.ndarray:
    """Visibility of every sample point from every direction, each direction cast once.

    The facets, the tolerance and the max pyramid are computed once for all directions.

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``, shape ``(ny, nx)``, periodic.
    points : SamplePoints
        Ray origins, ``N`` of them.
    directions : array_like, shape ``(n_dirs, 2)`` (or ``(..., 2)``, flattened)
        ``(theta_i, phi_i)`` in degrees, ``0 <= theta_i < 90``.
    dx : float
        Grid spacing.
    workers : int or None
        Threads; default all cores. The result does not depend on it.
    method : {"tiled", "global"}
        Kernel; both give the same decisions.
    facet_slopes : (numpy.ndarray, numpy.ndarray), optional
        ``(s_x, s_y)`` of the periodic facets of ``h`` if the caller already has them.

    Returns
    -------
    numpy.ndarray of uint8, shape ``(n_dirs, N)``
        1 where the point's facet faces the direction and the ray is not occluded, else 0.
    """
    h = check_heightfield(h)
    dx = check_dx(dx)
    _check_points(points, h)
    method = _check_method(method)
    theta, phi, _ = check_directions(directions)
    if facet_slopes is None:
        facet_slopes = _facet_slopes(h, boundary="periodic", dx=dx)
    s_x, s_y = facet_slopes[0][points.facet], facet_slopes[1][points.facet]
    prep = _prepare(h, dx, method)
    out = np.empty((theta.size, points.size), dtype=np.uint8)
    workers = workers or max_threads()
    with ThreadPoolExecutor(max_workers=workers) as pool:  # one pool for all directions
        for q in range(theta.size):
            active = (front_factor(s_x, s_y, _omega(theta[q], phi[q])) > 0.0).astype(np.uint8)
            out[q] = _run_kernel(h, dx, points, theta[q], phi[q], active, workers, method=method, prep=prep,
                                 pool=pool)
    return out


#: Bands of :func:`line_tops`, in lines either side of a ray's origin line: ``(lo, hi)`` per kind.
#: Rows/columns: a ray with ``cy == 0`` stays in the cell rows ``j0`` and ``j0 + 1`` (a jump
#: restarts it at ``floor(v0)``), whose vertices are rows ``j0 .. j0 + 2``; one more row below
#: for margin. Diagonals: the line ``u - v = c`` (``u + v = c``) crosses the cells with ``i - j``
#: (``i + j``) within 2 of the origin cell's, whose vertices lie within 3 (within 4 above); one
#: more either side for a ray whose direction is not exactly diagonal (its drift is kept below one
#: cell over the whole walk, see :func:`_line_kind`).
LINE_BANDS = {1: (-1, 2), 2: (-1, 2), 3: (-5, 5), 4: (-5, 6)}


def line_tops(h, kind: int) -> np.ndarray:
    """Maximum vertex height over each band of lines of periodic ``h``, the stop of the tiled kernel.

    ``kind`` 1: per cell row ``j``, the maximum of vertex rows ``j + LINE_BANDS[1]`` (mod ``ny``);
    2: the same per column; 3: per diagonal ``d = (i - j) mod n`` of a square ``n x n`` field, the
    maximum over the vertices ``(x, y)`` with ``(x - y - d) mod n`` within ``LINE_BANDS[3]``; 4: per
    anti-diagonal ``(i + j) mod n``, over ``(x + y - d) mod n`` within ``LINE_BANDS[4]``.

    Returns
    -------
    numpy.ndarray of float64, shape ``(ny,)`` (kind 1) or ``(nx,)``.
    """
    h = check_heightfield(h)
    ny, nx = h.shape
    if kind == 1:
        line = h.max(axis=1)
    elif kind == 2:
        line = h.max(axis=0)
    elif kind in (3, 4):
        if ny != nx:
            raise ValueError(f"diagonal bands need a square field, got {h.shape}")
        y = np.arange(ny)[:, None]
        d = np.arange(nx)[None, :]
        line = h[y, (y + d) % nx if kind == 3 else (d - y) % nx].max(axis=0)  # vertices x -/+ y = d
    else:
        raise ValueError(f"kind must be 1, 2, 3 or 4, got {kind!r}")
    lo, hi = LINE_BANDS[kind]
    return np.max([np.roll(line, -e) for e in range(lo, hi + 1)], axis=0)  # [k] = max line[k + e]


def _line_kind(shape, cx: float, cy: float, rise: float, hmin: float, hmax: float) -> int:
    """The band a ray of horizontal direction ``(cx, cy)`` stays in (see :func:`line_tops`); 0: none."""
    if cy == 0.0:
        return 1
    if cx == 0.0:
        return 2
    if shape[0] == shape[1]:
        reach = (hmax - hmin) / rise + 2.0 * shape[0] + 2.0  # farther than any walk goes
        if abs(abs(cx) - abs(cy)) * reach < 1.0:
            return 3 if (cx > 0.0) == (cy > 0.0) else 4
    return 0


def _prepare(h, dx, method):
    """What the kernels need besides the rays: ``(hmax, tol, pyramid, line tops)``; the line tops
    (:func:`line_tops`) are filled per kind when a direction first needs them."""
    pyramid = tuple((tile_maxima(h, t), t) for t in TILE_SIZES) if method == "tiled" else None
    return float(h.max()), _height_tol(h, dx), pyramid, {}


def _run_kernel(h, dx, points, theta_deg, phi_deg, active, workers, *, method="tiled", prep=None,
                pool=None) -> np.ndarray:
    out = np.empty(points.size, dtype=np.uint8)
    if theta_deg == 0.0:
        rise, cx, cy = math.inf, 0.0, 0.0
    else:
        t = theta_deg * DEG
        p = phi_deg * DEG
        rise = dx / math.tan(t)
        cx, cy = math.cos(p), math.sin(p)
        # exact axis directions, so the DDA does not crawl along a cell edge at 1e-17 slopes
        cx = 0.0 if abs(cx) < 1e-15 else cx
        cy = 0.0 if abs(cy) < 1e-15 else cy
    hmax, tol, pyramid, tops = _prepare(h, dx, method) if prep is None else prep
    if method == "tiled":
        (tm_c, t_c), (tm_f, t_f) = pyramid
        kernel = _visibility_kernel_tiled
        kind = _line_kind(h.shape, cx, cy, rise, float(h.min()), hmax) if rise < math.inf else 0
        if kind and kind not in tops:
            tops[kind] = line_tops(h, kind)
        args = (cx, cy, rise, hmax, tol, tm_c, t_c, tm_f, t_f, kind, tops[kind] if kind else np.zeros(1))
    else:
        kernel = _visibility_kernel
        args = (cx, cy, rise, hmax, tol)
    n = points.size
    workers = workers or max_threads()
    if n <= _CHUNK or workers == 1:
        kernel(h, points.cell_x, points.cell_y, points.a, points.b, active, *args, out)
        return out
    bounds = list(range(0, n, _CHUNK)) + [n]

    def job(k):
        s, e = bounds[k], bounds[k + 1]
        kernel(h, points.cell_x[s:e], points.cell_y[s:e], points.a[s:e], points.b[s:e],
               active[s:e], *args, out[s:e])

    if pool is not None:
        list(pool.map(job, range(len(bounds) - 1)))
        return out
    with ThreadPoolExecutor(max_workers=workers) as own:
        list(own.map(job, range(len(bounds) - 1)))
    return out


def _triangles_periodic(h: np.ndarray, dx: float) -> np.ndarray:
    """Vertices of every triangle of the periodic field, shape ``(2 ny nx, 3, 3)``, triangle order."""
    ny, nx = h.shape
    x = np.arange(nx + 1) * dx
    y = np.arange(ny + 1) * dx
    hp = np.pad(h, ((0, 1), (0, 1)), mode="wrap")
    X, Y = np.meshgrid(x, y)
    P = np.stack([X, Y, hp], axis=-1)  # (ny+1, nx+1, 3)
    p00, p10, p01, p11 = P[:-1, :-1], P[:-1, 1:], P[1:, :-1], P[1:, 1:]
    t1 = np.stack([p00, p10, p11], axis=-2)
    t2 = np.stack([p00, p11, p01], axis=-2)
    return np.stack([t1, t2], axis=2).reshape(-1, 3, 3)


def visibility_reference(h, points: SamplePoints, theta_deg: float, phi_deg: float, *,
                         dx: float = 1.0) -> np.ndarray:
    """Slow reference for :func:`visibility`: brute-force ray/triangle intersection (Moeller-Trumbore).

    Each ray is tested against every triangle of every periodic copy of the field that the ray's
    ground track can reach before it rises above ``max(h)``, except its own triangle. Same
    arguments and result as :func:`visibility` (shape ``(N,)``, bool).
    """
    h = check_heightfield(h)
    dx = check_dx(dx)
    _check_points(points, h)
    theta_deg, phi_deg = float(theta_deg), float(phi_deg)
    check_theta(np.array([theta_deg]))
    omega = _omega(theta_deg, phi_deg)
    active = _front_factor(h, dx, omega)[points.facet] > 0.0
    out = np.zeros(points.size, dtype=bool)
    if theta_deg == 0.0:
        out[:] = active
        return out
    ny, nx = h.shape
    lx, ly = nx * dx, ny * dx
    tris = _triangles_periodic(h, dx)
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    d = np.array(omega)
    hmax = float(h.max())
    tan_t = math.tan(theta_deg * DEG)
    scale = float(np.ptp(h)) + dx
    pvec = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, pvec)
    ok = np.abs(det) > 1e-300
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    for n in np.nonzero(active)[0]:
        u, v = points.cell_x[n] + points.a[n], points.cell_y[n] + points.b[n]
        f = points.facet[n]
        x0, y0 = u * dx, v * dx
        t = tris[f]
        # the origin on its own triangle's plane (barycentric in the local coordinates)
        if points.tri[n] == 0:
            z0 = t[0, 2] + points.a[n] * (t[1, 2] - t[0, 2]) + points.b[n] * (t[2, 2] - t[1, 2])
        else:
            z0 = t[0, 2] + points.a[n] * (t[1, 2] - t[2, 2]) + points.b[n] * (t[2, 2] - t[0, 2])
        reach = max(0.0, hmax - z0) * tan_t + dx
        x1, y1 = x0 + reach * math.cos(phi_deg * DEG), y0 + reach * math.sin(phi_deg * DEG)
        origin = np.array([x0, y0, z0])
        hit = False
        for tx in range(math.floor(min(x0, x1) / lx) - 1, math.floor(max(x0, x1) / lx) + 2):
            for ty in range(math.floor(min(y0, y1) / ly) - 1, math.floor(max(y0, y1) / ly) + 2):
                o = origin - np.array([tx * lx, ty * ly, 0.0])
                tvec = o - v0
                bu = np.einsum("ij,ij->i", tvec, pvec) * inv
                qvec = np.cross(tvec, e1)
                bv = (qvec @ d) * inv
                tt = np.einsum("ij,ij->i", e2, qvec) * inv
                inside = ok & (bu >= 0.0) & (bv >= 0.0) & (bu + bv <= 1.0) & (tt > 1e-9 * scale)
                if tx == 0 and ty == 0:
                    inside[f] = False
                if np.any(inside):
                    hit = True
                    break
            if hit:
                break
        out[n] = not hit
    return out


