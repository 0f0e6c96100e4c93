"""Masking of periodic heightfields: ray-cast measurement against Smith's G1 and the V-cavity model.

Definitions
-----------
Directions ``omega = (sin t cos p, sin t sin p, cos t)`` point from the surface towards the viewer
(or light), with ``t = theta_i`` in ``[0, 90)`` and ``p = phi_i`` (any real) in **degrees**, ``p``
measured like ``phi_m`` (``atan2(y, x)``, x along columns of ``h[y, x]``). Facets are the triangles
of the periodic triangulation of :mod:`ndf2hf.geometry`; facet ``f`` has true area ``A_f`` and
upward unit normal ``m_f``. With ``A_f <omega, m_f>`` written out,
``A_f max(0, m_f . omega) = dx^2 / 2 * max(0, omega_z - s_x omega_x - s_y omega_y)``.

:func:`masking_measured` estimates, for each direction,

    G1_meas(omega) = sum_f V_f(omega) A_f <omega, m_f>+  /  sum_f A_f <omega, m_f>+

where ``V_f`` is the visible fraction of facet ``f`` (a point is visible if the ray from it towards
``omega`` never passes below the periodically tiled surface) and ``<a, b>+ = max(0, a . b)``:
the visible share of the projected area of the front-facing facets. Back-facing facets contribute 0
to both sums.

Normalisation (why this ratio is the quantity to compare with Smith's G1)
------------------------------------------------------------------------
Heitz 2014, "Understanding the masking-shadowing function in microfacet-based BRDFs" (JCGT 3(2)):
the visible projected area of a microsurface equals the projected area of its macro-surface,

    integral G1(omega, m) <omega, m>+ D(m) dm = cos(theta_i),

with ``D`` normalised by projected area (``integral D(m) cos(theta_m) dm = 1``, as
:meth:`ndf2hf.ndf.NDF.density` and :class:`ndf2hf.targets.MicrofacetTarget`). For a heightfield
this is exact geometry, not a model: every line parallel to ``omega`` meets the (tiled, single-valued)
surface, its first meeting point is a visible point on a front-facing facet, and visible points
project one-to-one onto the plane perpendicular to ``omega``. Per unit macro area, with
``D_h`` the heightfield's own NDF (a sum of deltas at the ``m_f`` with weights
``A_f / A_macro``), the denominator above is ``integral <omega, m>+ D_h(m) dm`` and the numerator is
``cos(theta_i)``. Hence

    G1_meas(omega) = cos(theta_i) / integral <omega, m>+ D_h(m) dm       (exactly, for any surface)

which is Smith's G1 formula, ``G1 = cos(theta_i) / integral <omega, m>+ D(m) dm = 1 / (1 + Lambda)``,
applied to the surface's own NDF; :func:`smith_g1_heightfield` evaluates it exactly from the facets
and :func:`masking_measurement` reports the projected areas so the identity can be checked
(``visible_projected ~= cos(theta_i)``). Consequences:

- the ratio is the right, like-for-like comparison with Smith's ``G1(omega)`` (the same
  projected-area normalisation): a flat surface gives 1 for every ``theta_i`` and a periodic V-groove
  gives the V-cavity formula (Torrance & Sparrow 1967 as written by Heitz 2014), both tested;
- dividing the visible projected area by ``cos(theta_i)`` instead would always give 1 (it is the
  constraint itself), and a true-area (unprojected) ratio is not what Smith's G1 is;
- ``G1_meas - smith_g1(target)`` measures how far the surface's NDF is from the target's in this
  projected-area moment, plus sampling error of the ray caster; the *average* masking cannot reveal
  Smith's other assumption (masking independent of ``m`` and of height). That would show only in the
  per-orientation masking ``G1(omega, m)``, which this module does not tabulate.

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

Sample points (:func:`sample_points`): ``k = m^2`` points per triangle at the centroids of the
``m^2`` sub-triangles of a regular subdivision (``rng`` None), or one uniform random point in each
sub-triangle (stratified sampling, deterministic per seed); if fewer rays than triangles are asked
for, a random subset of triangles with one point each. Each point stands for ``1/k`` of its facet.

Closed forms
------------
- :func:`smith_g1_beckmann`: ``Lambda = (erf(a) - 1) / 2 + exp(-a^2) / (2 a sqrt(pi))``,
  ``a = 1 / (alpha_o tan theta_i)``, ``alpha_o^2 = cos^2(phi_i) alpha_x^2 + sin^2(phi_i) alpha_y^2``
  (Walter et al. 2007; Heitz 2014).
- :func:`smith_g1_ggx`: ``Lambda = (-1 + sqrt(1 + alpha_o^2 tan^2 theta_i)) / 2``.
- :func:`smith_g1_numerical`: ``cos(theta_i) / integral <omega, m>+ D(m) dm`` by quadrature, for a
  callable ``D(theta_m, phi_m)`` (radians) or a binned :class:`ndf2hf.ndf.NDF`.
- :func:`v_groove_g1`: V-cavity masking of an extruded periodic V-groove,
  ``G1(omega, m) = min(1, 2 <m, z> <omega, z> / <omega, m>)`` per front-facing facet, averaged over
  the two facets with weights ``A <omega, m>+``.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np
from numba import njit
from scipy.special import erfc

from .geometry import check_dx, check_heightfield, facets, n_cells
from .ndf import NDF, uniform_edges

logger = logging.getLogger(__name__)

__all__ = [
    "MASKING_CSV_COLUMNS",
    "MaskingMeasurement",
    "SamplePoints",
    "direction_grid",
    "masking_curves",
    "masking_curves_to_csv",
    "masking_by_orientation",
    "masking_measured",
    "masking_measured_reference",
    "masking_measurement",
    "sample_points",
    "smith_g1",
    "smith_g1_beckmann",
    "smith_g1_ggx",
    "smith_g1_heightfield",
    "smith_g1_numerical",
    "v_groove_g1",
    "v_groove_heightfield",
    "visibility",
    "visibility_reference",
]

#: Columns of the table :func:`masking_curves` returns under ``"table"``.
MASKING_CSV_COLUMNS = ("theta_i_deg", "phi_i_deg", "g1_measured", "g1_smith")

#: Rays per thread chunk; smaller jobs run in one call.
_CHUNK = 1 << 15

_DEG = math.pi / 180.0


# --------------------------------------------------------------------------------------------
# directions
# --------------------------------------------------------------------------------------------
def _check_directions(directions) -> tuple[np.ndarray, np.ndarray, tuple]:
    """``(theta_deg, phi_deg, shape)`` from an array of shape ``(..., 2)``; raises ``ValueError``."""
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim < 1 or d.shape[-1] != 2:
        raise ValueError(
            f"directions must have shape (..., 2) holding (theta_i_deg, phi_i_deg), got shape {d.shape}"
        )
    theta = d[..., 0].ravel()
    phi = d[..., 1].ravel()
    _check_theta(theta)
    if not np.all(np.isfinite(phi)):
        raise ValueError("phi_i contains NaN or infinite values")
    return theta, phi, d.shape[:-1]


def _check_theta(theta: np.ndarray) -> None:
    if not np.all(np.isfinite(theta)):
        raise ValueError("theta_i contains NaN or infinite values")
    if np.any((theta < 0.0) | (theta >= 90.0)):
        raise ValueError(
            f"theta_i must be in [0, 90) degrees, got values from {theta.min():g} to {theta.max():g}"
        )


def direction_grid(theta_deg, phi_deg) -> np.ndarray:
    """All ``(theta_i, phi_i)`` pairs, theta-major, shape ``(n_theta * n_phi, 2)`` (degrees)."""
    t = np.atleast_1d(np.asarray(theta_deg, dtype=np.float64)).ravel()
    p = np.atleast_1d(np.asarray(phi_deg, dtype=np.float64)).ravel()
    tt, pp = np.meshgrid(t, p, indexing="ij")
    return np.stack([tt.ravel(), pp.ravel()], axis=-1)


def _omega(theta_deg: float, phi_deg: float) -> tuple[float, float, float]:
    t = theta_deg * _DEG
    p = phi_deg * _DEG
    st = math.sin(t)
    return st * math.cos(p), st * math.sin(p), math.cos(t)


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
        Share of its facet each point stands for (``1/k``, or ``n_triangles / N`` for a subset),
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


def sample_points(shape, *, n_samples=None, rng=None) -> SamplePoints:
    """Ray origins on the ``2 * ny * nx`` triangles of a periodic field of shape ``(ny, nx)``.

    Parameters
    ----------
    shape : (int, int)
        ``(ny, nx)``.
    n_samples : int or None
        Rays per direction, roughly. None: one per triangle. At least the number of triangles:
        ``k = m^2`` per triangle with ``m = floor(sqrt(n_samples / n_triangles))``. Fewer: a random
        subset of ``n_samples`` triangles (drawn from ``rng``, or seed 0 if ``rng`` is None), one
        point each.
    rng : numpy.random.Generator, int or None
        None: each point is the centroid of its sub-triangle (fully deterministic). Otherwise one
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
        sel_rng = gen if gen is not None else np.random.default_rng(0)
        facet = np.sort(sel_rng.choice(n_tri, size=n_samples, replace=False)).astype(np.int64)
        corners = np.broadcast_to(_subtriangles(1), (facet.size, 3, 2))
        weight = np.full(facet.size, n_tri / n_samples)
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
def _cell_height(h, i, j, a, b):
    """Surface height at local ``(a, b)`` of unwrapped cell ``(i, j)`` (column, row) of periodic ``h``."""
    ny, nx = h.shape
    ii = i % nx
    if ii < 0:
        ii += nx
    jj = j % ny
    if jj < 0:
        jj += ny
    i1 = ii + 1
    if i1 == nx:
        i1 = 0
    j1 = jj + 1
    if j1 == ny:
        j1 = 0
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
        if cx > 0.0:
            step_i = 1
            tmax_x = (i + 1 - u0) / cx
            tdel_x = 1.0 / cx
        elif cx < 0.0:
            step_i = -1
            tmax_x = (u0 - i) / -cx
            tdel_x = -1.0 / cx
        else:
            step_i = 0
            tmax_x = big
            tdel_x = big
        if cy > 0.0:
            step_j = 1
            tmax_y = (j + 1 - v0) / cy
            tdel_y = 1.0 / cy
        elif cy < 0.0:
            step_j = -1
            tmax_y = (v0 - j) / -cy
            tdel_y = -1.0 / cy
        else:
            step_j = 0
            tmax_y = big
            tdel_y = big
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
def _front_factor(h: np.ndarray, dx: float, omega) -> np.ndarray:
    """``max(0, omega_z - s_x omega_x - s_y omega_y)`` per triangle, shape ``(2 ny nx,)``.

    Times ``dx^2 / 2`` it is ``A_f <omega, m_f>+``.
    """
    f = facets(h, boundary="periodic", dx=dx)
    ox, oy, oz = omega
    return np.maximum(0.0, oz - f.s_x * ox - f.s_y * oy)


def _height_tol(h: np.ndarray, dx: float) -> float:
    return 1e-10 * (float(np.max(np.abs(h))) + float(np.ptp(h)) + dx)


def _check_points(points: SamplePoints, h: np.ndarray) -> None:
    if not isinstance(points, SamplePoints):
        raise ValueError(f"points must be SamplePoints, got {type(points).__name__}")
    if tuple(points.shape) != h.shape:
        raise ValueError(f"sample points are for shape {points.shape}, the heightfield has {h.shape}")


def visibility(h, points: SamplePoints, theta_deg: float, phi_deg: float, *, dx: float = 1.0,
               workers: int | None = None) -> np.ndarray:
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

    Returns
    -------
    numpy.ndarray of bool, shape ``(N,)``
        True where the point's facet faces ``omega`` and the ray is not occluded.
    """
    h = check_heightfield(h)
    dx = check_dx(dx)
    _check_points(points, h)
    _check_theta(np.array([float(theta_deg)]))
    omega = _omega(float(theta_deg), float(phi_deg))
    active = (_front_factor(h, dx, omega)[points.facet] > 0.0).astype(np.uint8)
    return _run_kernel(h, dx, points, float(theta_deg), float(phi_deg), active, workers).astype(bool)


def _run_kernel(h, dx, points, theta_deg, phi_deg, active, workers) -> np.ndarray:
    out = np.empty(points.size, dtype=np.uint8)
    if theta_deg == 0.0:
        rise, cx, cy = math.inf, 0.0, 0.0
    else:
        t = theta_deg * _DEG
        p = phi_deg * _DEG
        rise = dx / math.tan(t)
        cx, cy = math.cos(p), math.sin(p)
        # exact axis directions, so the DDA does not crawl along a cell edge at 1e-17 slopes
        cx = 0.0 if abs(cx) < 1e-15 else cx
        cy = 0.0 if abs(cy) < 1e-15 else cy
    hmax = float(h.max())
    tol = _height_tol(h, dx)
    args = (cx, cy, rise, hmax, tol)
    n = points.size
    workers = workers or (os.cpu_count() or 1)
    if n <= _CHUNK or workers == 1:
        _visibility_kernel(h, points.cell_x, points.cell_y, points.a, points.b, active, *args, out)
        return out
    bounds = list(range(0, n, _CHUNK)) + [n]

    def job(k):
        s, e = bounds[k], bounds[k + 1]
        _visibility_kernel(h, points.cell_x[s:e], points.cell_y[s:e], points.a[s:e], points.b[s:e],
                           active[s:e], *args, out[s:e])

    with ThreadPoolExecutor(max_workers=workers) as pool:
        list(pool.map(job, range(len(bounds) - 1)))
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
    _check_theta(np.array([theta_deg]))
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
    tan_t = math.tan(theta_deg * _DEG)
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
        x1, y1 = x0 + reach * math.cos(phi_deg * _DEG), y0 + reach * math.sin(phi_deg * _DEG)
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


# --------------------------------------------------------------------------------------------
# measurement
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MaskingMeasurement:
    """Ray-cast masking of a periodic heightfield; arrays have the shape of the directions given.

    Attributes
    ----------
    theta_deg, phi_deg : numpy.ndarray
        Directions (degrees).
    g1 : numpy.ndarray
        ``visible_projected / front_projected``: the measured ``G1``.
    visible_projected : numpy.ndarray
        Estimated ``sum_f V_f A_f <omega, m_f>+ / A_macro``; equals ``cos(theta_i)`` exactly for a
        perfect ray caster (Heitz 2014's constraint), so its deviation is the sampling error.
    front_projected : numpy.ndarray
        ``sum_f A_f <omega, m_f>+ / A_macro = integral <omega, m>+ D_h(m) dm`` over the sampled
        facets.
    n_rays : numpy.ndarray of int64
        Rays cast (origins on front-facing facets).
    """

    theta_deg: np.ndarray
    phi_deg: np.ndarray
    g1: np.ndarray
    visible_projected: np.ndarray
    front_projected: np.ndarray
    n_rays: np.ndarray

    @property
    def cos_theta(self) -> np.ndarray:
        return np.cos(np.radians(self.theta_deg))


def _measure(h, directions, dx, n_samples, rng, points, reference: bool, workers=None) -> MaskingMeasurement:
    h = check_heightfield(h)
    dx = check_dx(dx)
    theta, phi, shape = _check_directions(directions)
    if points is None:
        points = sample_points(h.shape, n_samples=n_samples, rng=rng)
    else:
        _check_points(points, h)
    ny, nx = h.shape
    a_macro = ny * nx * dx * dx
    g1 = np.empty(theta.size)
    vis_p = np.empty(theta.size)
    front_p = np.empty(theta.size)
    n_rays = np.empty(theta.size, dtype=np.int64)
    t_start = time.perf_counter()
    for q in range(theta.size):
        omega = _omega(theta[q], phi[q])
        w = 0.5 * dx * dx * _front_factor(h, dx, omega)[points.facet] * points.weight
        active = (w > 0.0).astype(np.uint8)
        if reference:
            vis = visibility_reference(h, points, theta[q], phi[q], dx=dx).astype(np.uint8)
        else:
            vis = _run_kernel(h, dx, points, theta[q], phi[q], active, workers)
        num, den = _weighted_sums(vis, w)
        g1[q] = 1.0 if theta[q] == 0.0 else (num / den if den > 0 else math.nan)
        vis_p[q] = num / a_macro
        front_p[q] = den / a_macro
        n_rays[q] = int(active.sum())
    logger.debug(
        "masking: %d directions x %d sample points on %s in %.3f s%s",
        theta.size, points.size, h.shape, time.perf_counter() - t_start, " (reference)" if reference else "",
    )
    return MaskingMeasurement(
        theta_deg=theta.reshape(shape), phi_deg=phi.reshape(shape), g1=g1.reshape(shape),
        visible_projected=vis_p.reshape(shape), front_projected=front_p.reshape(shape),
        n_rays=n_rays.reshape(shape),
    )


def masking_measurement(h, directions, *, dx: float = 1.0, n_samples=None, rng=None,
                        points: SamplePoints | None = None, workers: int | None = None) -> MaskingMeasurement:
    """Ray-cast masking of periodic ``h`` with its projected areas (see :class:`MaskingMeasurement`).

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``, shape ``(ny, nx)``; the field is tiled periodically.
    directions : array_like, shape ``(..., 2)``
        ``(theta_i, phi_i)`` in degrees, ``0 <= theta_i < 90``.
    dx : float
        Grid spacing.
    n_samples, rng
        Ray origins, see :func:`sample_points` (ignored if ``points`` is given). The same points
        serve every direction.
    points : SamplePoints, optional
        Explicit ray origins.
    workers : int or None
        Threads for the kernel (default all cores); results do not depend on it.

    Returns
    -------
    MaskingMeasurement
        Arrays of shape ``directions.shape[:-1]``.
    """
    return _measure(h, directions, dx, n_samples, rng, points, False, workers)


def masking_measured(h, directions, *, dx: float = 1.0, n_samples=None, rng=None) -> np.ndarray:
    """Measured masking ``G1(omega)`` of periodic ``h`` by ray casting (see the module docstring).

    ``G1 = sum_f V_f A_f <omega, m_f>+ / sum_f A_f <omega, m_f>+``: the visible share of the
    projected area of the front-facing facets, directly comparable with Smith's G1. Exactly 1 at
    ``theta_i = 0``.

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``, shape ``(ny, nx)``; the field is tiled periodically.
    directions : array_like, shape ``(..., 2)``
        ``(theta_i, phi_i)`` in degrees, ``0 <= theta_i < 90`` (e.g. :func:`direction_grid`).
    dx : float
        Grid spacing.
    n_samples : int or None
        Rays per direction (see :func:`sample_points`); None: one per triangle.
    rng : numpy.random.Generator, int or None
        None: fixed stratified points; otherwise stratified random points, deterministic per seed.

    Returns
    -------
    numpy.ndarray
        ``G1`` in ``[0, 1]``, shape ``directions.shape[:-1]``.
    """
    return masking_measurement(h, directions, dx=dx, n_samples=n_samples, rng=rng).g1


def masking_measured_reference(h, directions, *, dx: float = 1.0, n_samples=None, rng=None,
                               points: SamplePoints | None = None) -> np.ndarray:
    """:func:`masking_measured` with :func:`visibility_reference` instead of the kernel (slow)."""
    return _measure(h, directions, dx, n_samples, rng, points, True).g1


# --------------------------------------------------------------------------------------------
# masking by facet orientation
# --------------------------------------------------------------------------------------------
def masking_by_orientation(h, directions, *, theta_m_edges=(0, 10, 20, 30, 40, 50, 90), dx: float = 1.0,
                           n_samples=None, rng=None) -> dict:
    """Measured masking ``G1(omega, m)`` of periodic ``h`` per bin of facet orientation.

    Smith's model assumes the masking of a facet is independent of its normal ``m``, so
    ``G1(omega, m) = G1(omega)`` for every front-facing ``m``. The average ``G1(omega)`` of a periodic
    heightfield cannot test that (it equals Smith's formula on the surface's own NDF exactly, see the
    module docstring); this tabulates it per orientation bin with the same ray caster and sample
    points as :func:`masking_measured`:

        G1(omega, bin) = sum_{f in bin} V_f A_f <omega, m_f>+ / sum_{f in bin} A_f <omega, m_f>+

    Bins are by facet tilt ``theta_m`` (``theta_m_edges``, degrees; bins ``[e_k, e_k+1)``, the last
    one closed; facets outside the edges are left out of the bins but not of ``overall``) and, in
    ``g1_by_bin_split``, by side: index 0 "towards" (the facet's horizontal normal component along the
    incidence azimuth, ``-(s_x cos phi_i + s_y sin phi_i)``, is ``>= 0``: it leans towards omega's
    horizontal direction; level facets count here) and index 1 "away" (``< 0``).

    Note that the V-cavity model (and the exact V-groove) masks the *towards* facet: when
    ``slope tan(theta_i) > 1`` the away facet is back-facing and the towards facet's lower part is
    hidden by the opposite ridge, ``G1 = 2 / (1 + slope tan(theta_i))``.

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``, shape ``(ny, nx)``, tiled periodically.
    directions : array_like, shape ``(..., 2)``
        ``(theta_i, phi_i)`` in degrees, ``0 <= theta_i < 90``; flattened to ``n_dirs``.
    theta_m_edges : array_like
        Increasing tilt bin edges in degrees within ``[0, 90]``, at least two.
    dx, n_samples, rng
        As :func:`masking_measured`.

    Returns
    -------
    dict
        - ``theta``, ``phi``: directions (degrees), shape ``(n_dirs,)``;
        - ``theta_m_edges``: the edges, shape ``(n_bins + 1,)``;
        - ``g1_by_bin``: shape ``(n_dirs, n_bins)``, tilt bins only;
        - ``g1_by_bin_split``: shape ``(n_dirs, n_bins, 2)``, ``[..., 0]`` towards, ``[..., 1]`` away;
        - ``front_projected_by_bin``: shape ``(n_dirs, n_bins, 2)``, each split bin's
          ``sum A_f <omega, m_f>+ / A_macro`` (the weights);
        - ``overall``: ``G1(omega)``, shape ``(n_dirs,)`` (identical to :func:`masking_measured`);
        - ``orientation_spread``: shape ``(n_dirs,)``, the RMS over the populated *split* bins of
          ``g1_by_bin_split - overall`` weighted by ``front_projected_by_bin`` (0 under Smith's
          assumption, up to sampling error);
        - ``orientation_spread_tilt``: the same over the tilt bins only;
        - ``orientation_spread_rms``: RMS of ``orientation_spread`` over all directions (float).

        Bins without front-facing area are NaN.
    """
    h = check_heightfield(h)
    dx = check_dx(dx)
    theta, phi, _ = _check_directions(directions)
    edges = np.asarray(theta_m_edges, dtype=np.float64).ravel()
    if edges.size < 2 or not np.all(np.isfinite(edges)) or np.any(np.diff(edges) <= 0) \
            or edges[0] < 0.0 or edges[-1] > 90.0:
        raise ValueError(f"theta_m_edges must be at least two increasing values in [0, 90], got {edges}")
    n_bins = edges.size - 1
    points = sample_points(h.shape, n_samples=n_samples, rng=rng)
    f = facets(h, boundary="periodic", dx=dx)
    theta_m = np.degrees(np.arctan(np.hypot(f.s_x, f.s_y)))[points.facet]
    tilt_bin = np.searchsorted(edges, theta_m, side="right") - 1
    tilt_bin[theta_m == edges[-1]] = n_bins - 1
    inside = (tilt_bin >= 0) & (tilt_bin < n_bins)
    sx, sy = f.s_x[points.facet], f.s_y[points.facet]
    a_macro = h.size * dx * dx
    n_dirs = theta.size
    split = np.full((n_dirs, n_bins, 2), math.nan)
    tilt = np.full((n_dirs, n_bins), math.nan)
    proj = np.zeros((n_dirs, n_bins, 2))
    overall = np.empty(n_dirs)
    spread = np.zeros(n_dirs)
    spread_tilt = np.zeros(n_dirs)
    for q in range(n_dirs):
        omega = _omega(theta[q], phi[q])
        w = 0.5 * dx * dx * _front_factor(h, dx, omega)[points.facet] * points.weight
        active = (w > 0.0).astype(np.uint8)
        vis = _run_kernel(h, dx, points, theta[q], phi[q], active, None)
        num, den = _weighted_sums(vis, w)
        overall[q] = 1.0 if theta[q] == 0.0 else (num / den if den > 0 else math.nan)
        p = phi[q] * _DEG
        away = (-(sx * math.cos(p) + sy * math.sin(p)) < 0.0).astype(np.int64)
        idx = (tilt_bin * 2 + away)[inside]
        wi = w[inside]
        num_b = np.bincount(idx, weights=wi * vis[inside], minlength=2 * n_bins).reshape(n_bins, 2)
        den_b = np.bincount(idx, weights=wi, minlength=2 * n_bins).reshape(n_bins, 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            split[q] = np.where(den_b > 0, num_b / den_b, math.nan)
            tilt[q] = np.where(den_b.sum(1) > 0, num_b.sum(1) / den_b.sum(1), math.nan)
        proj[q] = den_b / a_macro
        for g, d, out in ((split[q], den_b, spread), (tilt[q], den_b.sum(1), spread_tilt)):
            pop = d > 0
            out[q] = math.sqrt(np.sum(d[pop] * (g[pop] - overall[q]) ** 2) / np.sum(d[pop])) if pop.any() \
                else math.nan
    fin = np.isfinite(spread)
    return {
        "theta": theta.copy(),
        "phi": phi.copy(),
        "theta_m_edges": edges,
        "g1_by_bin": tilt,
        "g1_by_bin_split": split,
        "front_projected_by_bin": proj,
        "overall": overall,
        "orientation_spread": spread,
        "orientation_spread_tilt": spread_tilt,
        "orientation_spread_rms": float(np.sqrt(np.mean(spread[fin] ** 2))) if fin.any() else math.nan,
    }


# --------------------------------------------------------------------------------------------
# Smith G1
# --------------------------------------------------------------------------------------------
def _alpha_o(phi_rad, alpha_x, alpha_y):
    return np.sqrt(np.cos(phi_rad) ** 2 * alpha_x**2 + np.sin(phi_rad) ** 2 * alpha_y**2)


def _check_alpha(name, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (Real, np.floating, np.integer)) or not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive finite number, got {v!r}")
    return float(v)


def _angles(theta_i, phi_i):
    t = np.asarray(theta_i, dtype=np.float64)
    p = np.asarray(phi_i, dtype=np.float64)
    t, p = np.broadcast_arrays(t, p)
    _check_theta(t.ravel())
    return np.radians(t), np.radians(p)


def smith_g1_beckmann(theta_i, phi_i, alpha_x, alpha_y=None) -> np.ndarray:
    """Smith ``G1 = 1 / (1 + Lambda)`` for the Beckmann NDF (Walter et al. 2007, Heitz 2014).

    ``Lambda = (erf(a) - 1) / 2 + exp(-a^2) / (2 a sqrt(pi))`` with ``a = 1 / (alpha_o tan theta_i)``
    and ``alpha_o^2 = cos^2(phi_i) alpha_x^2 + sin^2(phi_i) alpha_y^2``.

    Parameters
    ----------
    theta_i, phi_i : array_like
        Direction in degrees (broadcast), ``0 <= theta_i < 90``.
    alpha_x, alpha_y : float
        Roughness along x and y (``alpha_y`` defaults to ``alpha_x``).

    Returns
    -------
    numpy.ndarray
        ``G1``, the broadcast shape; exactly 1 at ``theta_i = 0``.
    """
    ax = _check_alpha("alpha_x", alpha_x)
    ay = ax if alpha_y is None else _check_alpha("alpha_y", alpha_y)
    t, p = _angles(theta_i, phi_i)
    tan_t = np.tan(t)
    with np.errstate(divide="ignore", over="ignore", under="ignore"):
        a = 1.0 / (_alpha_o(p, ax, ay) * tan_t)
        lam = -0.5 * erfc(a) + np.exp(-a * a) / (2.0 * a * math.sqrt(math.pi))
    lam = np.where(np.isfinite(a), lam, 0.0)
    return 1.0 / (1.0 + lam)


def smith_g1_ggx(theta_i, phi_i, alpha_x, alpha_y=None) -> np.ndarray:
    """Smith ``G1 = 1 / (1 + Lambda)`` for GGX, ``Lambda = (-1 + sqrt(1 + alpha_o^2 tan^2 theta_i)) / 2``.

    Arguments and result as :func:`smith_g1_beckmann`.
    """
    ax = _check_alpha("alpha_x", alpha_x)
    ay = ax if alpha_y is None else _check_alpha("alpha_y", alpha_y)
    t, p = _angles(theta_i, phi_i)
    x2 = (_alpha_o(p, ax, ay) * np.tan(t)) ** 2
    lam = 0.5 * x2 / (1.0 + np.sqrt(1.0 + x2))  # = (-1 + sqrt(1 + x2)) / 2 without cancellation
    return 1.0 / (1.0 + lam)


# theta_m quadrature: 1-degree pieces plus tan(theta_m) = 2^k, 16 Gauss-Legendre nodes per piece
_GL16_X, _GL16_W = np.polynomial.legendre.leggauss(16)
_GL8_X, _GL8_W = np.polynomial.legendre.leggauss(8)


def _composite(breaks: np.ndarray, x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    b = np.unique(breaks)
    lo, hi = b[:-1], b[1:]
    half = 0.5 * (hi - lo)
    mid = 0.5 * (hi + lo)
    return (mid[:, None] + half[:, None] * x).ravel(), (half[:, None] * w).ravel()


def _theta_breaks(theta_i_rad: float | None, extra=None) -> np.ndarray:
    b = [np.radians(np.arange(0.0, 90.5, _THETA_PIECE_DEG)), np.arctan(2.0 ** np.arange(-8.0, 9.0))]
    if theta_i_rad is not None and theta_i_rad > 0:
        b.append([0.5 * np.pi - theta_i_rad])
    if extra is not None:
        b.append(np.radians(np.asarray(extra, dtype=np.float64).ravel()))
    b = np.concatenate([np.ravel(v) for v in b])
    return np.clip(b, 0.0, 0.5 * np.pi)


def _arc_halfwidth(theta_m: np.ndarray, theta_i: float) -> np.ndarray:
    """Half-width of the azimuth arc where ``<omega, m> > 0`` (pi when the whole circle is)."""
    if theta_i == 0.0:
        return np.full_like(theta_m, np.pi)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = -1.0 / (np.tan(theta_m) * math.tan(theta_i))
    c = np.where(np.isfinite(c), c, -1.0)
    return np.arccos(np.clip(c, -1.0, 1.0))


#: theta_m pieces (degrees) and azimuth pieces of the callable quadrature (16 and 8 GL nodes each)
_THETA_PIECE_DEG = 5.0
_PHI_PIECES = 24


def _arc_rule(n_pieces: int) -> tuple[np.ndarray, np.ndarray]:
    """Composite 8-node Gauss-Legendre on [-1, 1] in ``n_pieces`` pieces: nodes, weights (sum 2)."""
    lo = -1.0 + 2.0 * np.arange(n_pieces) / n_pieces
    x = (lo[:, None] + (1.0 + _GL8_X[None, :]) / n_pieces).ravel()
    w = np.broadcast_to(_GL8_W / n_pieces, (n_pieces, 8)).ravel()
    return x, w


def _eval_d(D, theta, phi) -> np.ndarray:
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        d = np.asarray(D(theta, phi), dtype=np.float64)
    d = np.broadcast_to(d, np.broadcast_shapes(np.shape(theta), np.shape(phi)))
    return np.where(np.isfinite(d), d, 0.0)


def _cos_integral_callable(D, theta_breaks=None) -> float:
    """``integral D(m) cos(theta_m) dm`` (1 for a projected-area normalised ``D``)."""
    th, wth = _composite(_theta_breaks(None, theta_breaks), _GL16_X, _GL16_W)
    x, wx = _arc_rule(2 * _PHI_PIECES)
    d = _eval_d(D, th[:, None], np.pi * x[None, :])
    return float(np.sum(np.sin(th) * np.cos(th) * wth * (d @ (np.pi * wx))))


def _projected_integral_callable(D, theta_i: float, phi_i: float, theta_breaks=None) -> float:
    """``integral <omega, m>+ D(m) dm`` for a callable ``D(theta_m, phi_m)`` (radians).

    theta_m: 16-node Gauss-Legendre on pieces split every :data:`_THETA_PIECE_DEG` degrees, at
    ``tan(theta_m) = 2^k`` (|k| <= 8), at the clipping angle ``90 - theta_i`` and at
    ``theta_breaks``; azimuth: 8-node Gauss-Legendre on :data:`_PHI_PIECES` pieces of the
    front-facing arc ``|phi_m - phi_i| < half-width(theta_m)``, where the integrand is smooth.
    """
    th, wth = _composite(_theta_breaks(theta_i, theta_breaks), _GL16_X, _GL16_W)
    half = _arc_halfwidth(th, theta_i)  # (T,)
    x, wx = _arc_rule(_PHI_PIECES)
    psi = half[:, None] * x[None, :]  # (T, F), azimuth relative to phi_i
    d = _eval_d(D, th[:, None], phi_i + psi)
    proj = np.cos(th)[:, None] * math.cos(theta_i) + np.sin(th)[:, None] * math.sin(theta_i) * np.cos(psi)
    proj = np.maximum(proj, 0.0)
    per_theta = half * ((d * proj) @ wx)
    return float(np.sum(np.sin(th) * wth * per_theta))


def _projected_integral_binned(ndf: NDF, dens: np.ndarray, theta_i: float, phi_i: float) -> float:
    """``integral <omega, m>+ D dm`` for the piecewise-constant density ``dens`` of ``ndf``.

    ``dens`` is ``ndf.density()``, shape ``(T, P)`` (``integral D cos = 1``). Per theta node
    (8-point Gauss-Legendre on pieces of at most 1 degree within every bin, split at
    ``theta_m = 90 - theta_i``), the azimuth integral over each phi bin's overlap with the
    front-facing arc is analytic.
    """
    phi_i = phi_i % (2.0 * np.pi)
    te = np.radians(ndf.theta_edges)
    pe = np.radians(ndf.phi_edges)
    fine = np.radians(np.arange(0.0, 90.5, 1.0))
    breaks = np.clip(np.concatenate([te, fine, [0.5 * np.pi - theta_i]]), 0.0, 0.5 * np.pi)
    th, wth = _composite(breaks, _GL8_X, _GL8_W)
    tbin = np.clip(np.searchsorted(te, th, side="right") - 1, 0, te.size - 2)
    half = _arc_halfwidth(th, theta_i)[:, None]  # (N, 1)
    A = (np.cos(th) * math.cos(theta_i))[:, None]
    B = (np.sin(th) * math.sin(theta_i))[:, None]
    lo_rel = (pe[:-1] - phi_i)[None, :]  # in [-2 pi, 2 pi]: arcs centred on -2 pi, 0, 2 pi suffice
    hi_rel = (pe[1:] - phi_i)[None, :]
    seg = np.zeros((th.size, pe.size - 1))
    for c in (-2.0 * np.pi, 0.0, 2.0 * np.pi):
        lo = np.maximum(lo_rel, c - half)
        hi = np.minimum(hi_rel, c + half)
        seg += np.where(hi > lo, A * (hi - lo) + B * (np.sin(hi - c) - np.sin(lo - c)), 0.0)
    total = np.einsum("np,np->n", seg, dens[tbin])
    return float(np.sum(total * np.sin(th) * wth))


def smith_g1_numerical(D, theta_i, phi_i, *, theta_breaks=None, normalize: bool = True) -> np.ndarray:
    """Smith ``G1 = cos(theta_i) / integral <omega, m>+ D(m) dm`` by quadrature, for any NDF.

    Parameters
    ----------
    D : callable or NDF
        ``D(theta_m, phi_m)`` per steradian (radians, broadcasting; e.g. ``BeckmannTarget(...).D``),
        or an :class:`ndf2hf.ndf.NDF`, whose piecewise-constant :meth:`~ndf2hf.ndf.NDF.density` is
        integrated exactly in azimuth.
    theta_i, phi_i : array_like
        Directions in degrees (broadcast), ``0 <= theta_i < 90``.
    theta_breaks : array_like, optional
        Extra theta_m breakpoints (degrees) for a callable with kinks or narrow peaks; the
        quadrature already splits at every degree, at ``tan(theta_m) = 2^k`` (|k| <= 12) and at the
        clipping angle ``90 - theta_i``.
    normalize : bool
        For a callable, divide by its numerical ``integral D(m) cos(theta_m) dm`` (1 for a properly
        normalised ``D``; this makes the result insensitive to the normalisation and cancels part
        of the quadrature error).

    Returns
    -------
    numpy.ndarray
        ``G1``, the broadcast shape of ``theta_i`` and ``phi_i``; exactly 1 at ``theta_i = 0``.
    """
    t, p = _angles(theta_i, phi_i)
    out = np.empty(t.shape)
    norm = dens = None
    for idx in np.ndindex(t.shape):
        ti, pi = float(t[idx]), float(p[idx])
        if ti == 0.0:
            out[idx] = 1.0
            continue
        if isinstance(D, NDF):
            if dens is None:
                dens = D.density()
            proj, norm = _projected_integral_binned(D, dens, ti, pi), 1.0
        elif callable(D):
            proj = _projected_integral_callable(D, ti, pi, theta_breaks)
            if norm is None:
                norm = _cos_integral_callable(D, theta_breaks) if normalize else 1.0
        else:
            raise ValueError(f"D must be callable D(theta_m, phi_m) or an NDF, got {type(D).__name__}")
        out[idx] = math.cos(ti) * norm / proj if proj > 0 else math.nan
    return out


def smith_g1_heightfield(h, theta_i, phi_i, *, dx: float = 1.0, boundary: str = "periodic") -> np.ndarray:
    """Smith's ``G1`` of a heightfield's own (unbinned) NDF, exactly from its facets.

    ``G1 = cos(theta_i) A_macro / sum_f A_f <omega, m_f>+``, with ``A_macro`` the cells' level area.
    For a periodic field this is exactly the value :func:`masking_measured` converges to (the
    visible projected area is ``cos(theta_i) A_macro``, see the module docstring).

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``, shape ``(ny, nx)``.
    theta_i, phi_i : array_like
        Directions in degrees (broadcast).
    dx : float
        Grid spacing.
    boundary : {"periodic", "open"}
        Which triangles make up the surface.

    Returns
    -------
    numpy.ndarray
        ``G1``, the broadcast shape; exactly 1 at ``theta_i = 0``.
    """
    h = check_heightfield(h)
    dx = check_dx(dx)
    f = facets(h, boundary=boundary, dx=dx)
    ncy, ncx = n_cells(h.shape, boundary)
    a_macro = ncy * ncx * dx * dx
    t, p = _angles(theta_i, phi_i)
    out = np.empty(t.shape)
    for idx in np.ndindex(t.shape):
        if t[idx] == 0.0:
            out[idx] = 1.0
            continue
        st = math.sin(t[idx])
        ox, oy, oz = st * math.cos(p[idx]), st * math.sin(p[idx]), math.cos(t[idx])
        front = 0.5 * dx * dx * np.sum(np.maximum(0.0, oz - f.s_x * ox - f.s_y * oy))
        out[idx] = oz * a_macro / front
    return out


#: Bins used for the NDF of a generic target in :func:`smith_g1` (1 degree x 5 degrees).
FINE_BINS = (90, 72)


def smith_g1(target, theta_i, phi_i, *, bins: tuple[int, int] | None = None) -> np.ndarray:
    """Smith ``G1`` for a target, dispatching on its kind.

    - :class:`~ndf2hf.targets.BeckmannTarget` / :class:`~ndf2hf.targets.GGXTarget`: closed forms
      (:func:`smith_g1_beckmann`, :func:`smith_g1_ggx`) with its ``alpha_x``, ``alpha_y``.
    - :class:`~ndf2hf.targets.HeightfieldTarget`: with ``bins`` None, exactly from its facets
      (:func:`smith_g1_heightfield`, the fine-bin limit); else its NDF in ``bins``.
    - :class:`~ndf2hf.targets.TabulatedTarget`: its table's density; an :class:`~ndf2hf.ndf.NDF`:
      its density; a callable ``D(theta_m, phi_m)``: numerical (:func:`smith_g1_numerical`).
    - any other target (``ndf(theta_edges, phi_edges)``): its NDF in ``bins`` (default
      :data:`FINE_BINS`).

    Parameters
    ----------
    target
        See above.
    theta_i, phi_i : array_like
        Directions in degrees (broadcast).
    bins : (int, int), optional
        ``(theta_bins, phi_bins)`` for binning targets that are not analytic.

    Returns
    -------
    numpy.ndarray
        ``G1``, the broadcast shape.
    """
    from .targets import BeckmannTarget, GGXTarget, HeightfieldTarget, TabulatedTarget

    if isinstance(target, BeckmannTarget):
        return smith_g1_beckmann(theta_i, phi_i, target.alpha_x, target.alpha_y)
    if isinstance(target, GGXTarget):
        return smith_g1_ggx(theta_i, phi_i, target.alpha_x, target.alpha_y)
    if isinstance(target, HeightfieldTarget) and bins is None:
        return smith_g1_heightfield(target.heightfield, theta_i, phi_i, dx=target.dx, boundary=target.boundary)
    if isinstance(target, TabulatedTarget):
        ndf = target.table if bins is None else target.ndf(*uniform_edges(*bins))
        return smith_g1_numerical(ndf, theta_i, phi_i)
    if isinstance(target, NDF):
        return smith_g1_numerical(target, theta_i, phi_i)
    if hasattr(target, "ndf"):
        return smith_g1_numerical(target.ndf(*uniform_edges(*(bins or FINE_BINS))), theta_i, phi_i)
    if callable(target):
        return smith_g1_numerical(target, theta_i, phi_i)
    raise ValueError(
        f"cannot compute Smith G1 for {type(target).__name__}: give a target, an NDF or a callable D"
    )


# --------------------------------------------------------------------------------------------
# V-groove
# --------------------------------------------------------------------------------------------
def v_groove_heightfield(n, slope: float, period: int, *, dx: float = 1.0) -> np.ndarray:
    """A periodic V-groove surface ``h[y, x] = slope * dx * |x mod period - period / 2|``.

    The profile varies along x (columns) only; ridges and valleys run along y and fall on grid
    lines, so the triangulation represents it exactly: every facet has ``s_x = +-slope``,
    ``s_y = 0``.

    Parameters
    ----------
    n : int or (int, int)
        ``n`` for an ``(n, n)`` field, or ``(ny, nx)``.
    slope : float
        ``tan`` of the facets' angle with the level plane, positive.
    period : int
        Groove period in cells: even, at least 2, dividing ``nx`` (so the field tiles).
    dx : float
        Grid spacing.

    Returns
    -------
    numpy.ndarray
        Heights, shape ``(ny, nx)``, float64, in ``[0, slope * dx * period / 2]``.
    """
    ny, nx = (int(n), int(n)) if isinstance(n, (Integral, np.integer)) else (int(n[0]), int(n[1]))
    slope = _check_alpha("slope", slope)
    dx = check_dx(dx)
    if isinstance(period, bool) or not isinstance(period, (Integral, np.integer)) or period < 2 or period % 2:
        raise ValueError(f"period must be an even integer >= 2 (cells), got {period!r}")
    if nx % period:
        raise ValueError(f"period {period} must divide the number of columns {nx} for the field to tile")
    if ny < 2:
        raise ValueError(f"need at least 2 rows, got {ny}")
    x = np.arange(nx)
    prof = slope * dx * np.abs((x % period) - period / 2.0)
    return np.ascontiguousarray(np.broadcast_to(prof[None, :], (ny, nx)), dtype=np.float64)


def v_groove_g1(theta_i, phi_i, slope: float) -> np.ndarray:
    """V-cavity masking of the extruded V-groove of :func:`v_groove_heightfield` (any azimuth).

    The two facets have normals ``m = (+-slope, 0, 1) / sqrt(1 + slope^2)`` and equal area. Per
    front-facing facet the V-cavity masking is ``G1(omega, m) = min(1, 2 <m, z> <omega, z> / <omega,
    m>)`` (the V-cavity model of Torrance & Sparrow 1967, in Heitz 2014's notation; cf. Ashikhmin et
    al. 2000); averaging with weights ``<omega, m>+`` gives
    ``1`` if ``slope tan(theta_i) |cos(phi_i)| <= 1``, else ``2 / (1 + slope tan(theta_i) |cos(phi_i)|)``.

    Parameters
    ----------
    theta_i, phi_i : array_like
        Directions in degrees (broadcast), ``0 <= theta_i < 90``.
    slope : float
        Facet slope, positive.

    Returns
    -------
    numpy.ndarray
        ``G1``, the broadcast shape.
    """
    s = _check_alpha("slope", slope)
    t, p = _angles(theta_i, phi_i)
    ox, oz = np.sin(t) * np.cos(p), np.cos(t)
    norm = math.sqrt(1.0 + s * s)
    num = np.zeros(t.shape)
    den = np.zeros(t.shape)
    for sign in (1.0, -1.0):
        mo = (sign * s * ox + oz) / norm  # <omega, m>, the facets' y-component is 0
        front = mo > 0
        g = np.where(front, np.minimum(1.0, 2.0 * oz / norm / np.where(front, mo, 1.0)), 0.0)
        num += g * np.maximum(mo, 0.0)
        den += np.maximum(mo, 0.0)
    return num / den


# --------------------------------------------------------------------------------------------
# curves
# --------------------------------------------------------------------------------------------
def masking_curves(h, target, *, theta_deg=np.arange(0, 86, 5), phi_deg=(0, 45, 90), dx: float = 1.0,
                   n_samples=None, rng=None) -> dict:
    """Measured masking of periodic ``h`` beside Smith's G1 of ``target`` on a direction grid.

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``, shape ``(ny, nx)``, tiled periodically.
    target
        Anything :func:`smith_g1` accepts (a target, an NDF, a callable ``D``).
    theta_deg, phi_deg : array_like
        Incidence angles and azimuths (degrees); directions are all pairs, theta-major.
    dx, n_samples, rng
        As :func:`masking_measured`.

    Returns
    -------
    dict
        ``theta``, ``phi`` (degrees), ``measured``, ``smith`` and ``projected`` (Smith's G1 of
        ``h``'s own NDF, :func:`smith_g1_heightfield`: the measurement's exact limit), each of shape
        ``(n_theta * n_phi,)``; ``shape`` ``(n_theta, n_phi)`` to reshape them; ``g1_rmse`` (RMS of
        ``measured - smith`` over all directions), ``g1_max_abs`` (largest ``|measured - smith|``),
        ``sampling_rmse`` (RMS of ``measured - projected``: the ray caster's sampling error); and
        ``table``, a dict of the columns :data:`MASKING_CSV_COLUMNS` (e.g. for
        ``pandas.DataFrame(d["table"]).to_csv(path, index=False)`` or
        :func:`masking_curves_to_csv`).
    """
    h = check_heightfield(h)
    t = np.atleast_1d(np.asarray(theta_deg, dtype=np.float64)).ravel()
    p = np.atleast_1d(np.asarray(phi_deg, dtype=np.float64)).ravel()
    dirs = direction_grid(t, p)
    meas = masking_measured(h, dirs, dx=dx, n_samples=n_samples, rng=rng)
    smith = np.asarray(smith_g1(target, dirs[:, 0], dirs[:, 1]), dtype=np.float64)
    proj = smith_g1_heightfield(h, dirs[:, 0], dirs[:, 1], dx=dx)
    diff = meas - smith
    return {
        "theta": dirs[:, 0].copy(),
        "phi": dirs[:, 1].copy(),
        "shape": (t.size, p.size),
        "measured": meas,
        "smith": smith,
        "projected": proj,
        "g1_rmse": float(np.sqrt(np.mean(diff * diff))),
        "g1_max_abs": float(np.max(np.abs(diff))),
        "sampling_rmse": float(np.sqrt(np.mean((meas - proj) ** 2))),
        "table": {
            "theta_i_deg": dirs[:, 0].copy(),
            "phi_i_deg": dirs[:, 1].copy(),
            "g1_measured": meas.copy(),
            "g1_smith": smith.copy(),
        },
    }


def masking_curves_to_csv(curves: dict, path_or_buf=None) -> str | None:
    """Write ``curves["table"]`` (columns :data:`MASKING_CSV_COLUMNS`); returns the text if no path."""
    table = curves["table"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(MASKING_CSV_COLUMNS)
    for row in zip(*(table[c] for c in MASKING_CSV_COLUMNS)):
        w.writerow([repr(float(v)) for v in row])
    if path_or_buf is None:
        return buf.getvalue()
    if isinstance(path_or_buf, (str, os.PathLike)):
        with open(path_or_buf, "w", encoding="utf-8") as f:
            f.write(buf.getvalue())
    else:
        path_or_buf.write(buf.getvalue())
    return None
