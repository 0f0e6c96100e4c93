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
  per-orientation masking ``G1(omega, m)``, which :func:`masking_by_orientation` tabulates.

Rooms
-----
- :mod:`ndf2hf.directions`: direction checks and grids;
- :mod:`ndf2hf.raycast`: sample points, the visibility kernels (max-pyramid bounded and the previous
  global-max one), their brute-force reference, :func:`~ndf2hf.raycast.cast` (each direction once);
- :mod:`ndf2hf.smith`: Smith ``G1`` / ``Lambda`` (closed forms, quadrature, exact from facets),
  the V-groove model;
- this module: masking measurements built on the cast: curves against Smith, masking resolved by
  facet orientation, the CSV table, and :func:`masking_analysis`, the one entry point for a run's
  analysis (every direction cast once, points and facets shared).

What a run casts (:func:`masking_analysis`)
-------------------------------------------
Since the identity above is exact, a run's masking *curves* need no rays: :func:`masking_analysis`
takes them from :func:`smith_g1_facets` (one pass over the facets for every direction) and casts
rays only where only rays can answer: the orientation-resolved masking (``G1(omega, m)``) and G2.
The ray-cast G1 of those directions against the exact one is ``g1_sampling_rmse``, so every run
checks the caster (``masking.csv`` has both, ``g1_surface`` and ``g1_raycast``, the latter NaN on
the curve directions not cast). ``curves="raycast"`` casts the curve directions as well (the
previous analysis); :func:`masking_curves` and :func:`masking_measurement` always cast.

Every name these rooms had here before the split is re-exported (``from ndf2hf.masking import X``).

Default sampling (:func:`default_n_samples`)
--------------------------------------------
With ``n_samples=None``, :func:`masking_analysis` casts ``k = m^2`` stratified rays per triangle,
``m = floor(sqrt(DEFAULT_RAYS / n_triangles))`` (at least 1), and beyond ``DEFAULT_RAYS`` triangles a
random subset of ``DEFAULT_RAYS`` of them: about ``DEFAULT_RAYS`` rays at every size, so small fields
get many rays per triangle (cheap, short rays) and ``g1_sampling_rmse`` (RMS over the directions
cast of ``G1_meas - smith_g1_heightfield``, the exact limit) stays below 2e-3 from 8x8 to 1024^2.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .directions import DEG as _DEG
from .directions import check_directions as _check_directions
from .directions import direction_grid
from .directions import omega as _omega
from .geometry import check_dx, check_heightfield, facet_slopes
from .raycast import (
    METHODS,
    SamplePoints,
    _check_points,
    _weighted_sums,
    cast,
    front_factor,
    sample_points,
    visibility,
    visibility_reference,
)
from .smith import (
    FINE_BINS,
    smith_g1,
    smith_g1_beckmann,
    smith_g1_facets,
    smith_g1_ggx,
    smith_g1_heightfield,
    smith_g1_numerical,
    v_groove_g1,
    v_groove_heightfield,
)

logger = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_RAYS",
    "FINE_BINS",
    "CURVE_SOURCES",
    "MASKING_CSV_COLUMNS",
    "MaskingAnalysis",
    "MaskingMeasurement",
    "SamplePoints",
    "default_n_samples",
    "direction_grid",
    "masking_analysis",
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

#: Columns of the table :func:`masking_curves` and :func:`masking_analysis` return under ``"table"``
#: (``masking.csv``): the direction; ``g1_surface``, the surface's exact G1 (Smith's formula on its
#: own facets, :func:`smith_g1_heightfield`, which the ray cast converges to); ``g1_raycast``, the
#: ray-cast G1 where that direction was cast (NaN elsewhere); ``g1_smith``, the target's Smith G1.
MASKING_CSV_COLUMNS = ("theta_i_deg", "phi_i_deg", "g1_surface", "g1_raycast", "g1_smith")

#: What :func:`masking_analysis` takes the curves' G1 from (``curves=``).
CURVE_SOURCES = ("exact", "raycast")

#: About this many rays per direction by default (:func:`default_n_samples`).
DEFAULT_RAYS = 1 << 18

#: Default tilt bin edges (degrees) of :func:`masking_by_orientation`.
THETA_M_EDGES = (0, 10, 20, 30, 40, 50, 90)


def default_n_samples(shape) -> int:
    """Rays per direction when ``n_samples`` is None in :func:`masking_analysis` (see the module docstring).

    ``m^2`` per triangle with ``m = max(1, floor(sqrt(DEFAULT_RAYS / n_triangles)))``, capped at
    ``DEFAULT_RAYS`` (a random subset of triangles beyond that); ``n_triangles = 2 ny nx``.
    """
    n_tri = 2 * int(shape[0]) * int(shape[1])
    m = max(1, math.isqrt(DEFAULT_RAYS // n_tri))
    return min(m * m * n_tri, DEFAULT_RAYS) if n_tri <= DEFAULT_RAYS else DEFAULT_RAYS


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


@dataclass(frozen=True)
class _Cast:
    """One cast of ``n_dirs`` directions from shared points over shared facets (internal).

    ``theta``, ``phi`` (degrees, ``(n_dirs,)``); ``vis`` (uint8, ``(n_dirs, N)``): visible and
    front-facing; ``s_x``, ``s_y``: slopes of the points' facets, ``(N,)``; ``facet_s_x``,
    ``facet_s_y``: slopes of all facets, ``(2 ny nx,)``.
    """

    theta: np.ndarray
    phi: np.ndarray
    points: SamplePoints
    vis: np.ndarray
    s_x: np.ndarray
    s_y: np.ndarray
    dx: float
    a_macro: float
    facet_s_x: np.ndarray
    facet_s_y: np.ndarray
    cache: dict = field(default_factory=dict, compare=False, repr=False)

    def weights(self, q: int) -> np.ndarray:
        """Each point's share of ``A_f <omega_q, m_f>+``, shape ``(N,)`` (0 on back-facing facets)."""
        ff = front_factor(self.s_x, self.s_y, _omega(self.theta[q], self.phi[q]))
        return 0.5 * self.dx * self.dx * ff * self.points.weight

    def sums(self, q: int) -> tuple[float, float]:
        return _weighted_sums(self.vis[q], self.weights(q))

    def g1(self, q: int) -> float:
        num, den = self.sums(q)
        return 1.0 if self.theta[q] == 0.0 else (num / den if den > 0 else math.nan)

    def own_g1(self) -> np.ndarray:
        """Smith's exact ``G1`` of the surface's own facets (:func:`smith_g1_facets`) for every
        direction of the cast, ``(n_dirs,)``: computed once (one pass over the facets) and shared."""
        if "own_g1" not in self.cache:
            self.cache["own_g1"] = smith_g1_facets(self.facet_s_x, self.facet_s_y, self.theta, self.phi,
                                                   dx=self.dx, a_macro=self.a_macro)
        return self.cache["own_g1"]


def _cast(h, dx, theta, phi, points, *, reference=False, workers=None, method="tiled", slopes=None,
          own_g1=None) -> _Cast:
    """Cast every direction once with the same points; the facets' slopes computed once (or
    ``slopes``, ``(s_x, s_y)`` of the periodic facets of ``h``); ``own_g1``: :meth:`_Cast.own_g1`
    if the caller has it already."""
    f_sx, f_sy = facet_slopes(h, boundary="periodic", dx=dx) if slopes is None else slopes
    s_x, s_y = f_sx[points.facet], f_sy[points.facet]
    t_start = time.perf_counter()
    if theta.size == 0:  # nothing to cast (the exact curves alone)
        vis = np.zeros((0, points.size), np.uint8)
    elif reference:
        vis = np.stack([visibility_reference(h, points, theta[q], phi[q], dx=dx).astype(np.uint8)
                        for q in range(theta.size)])
    else:
        vis = cast(h, points, np.stack([theta, phi], axis=-1).reshape(-1, 2), dx=dx, workers=workers,
                   method=method, facet_slopes=(f_sx, f_sy))
    logger.debug(
        "masking: %d directions x %d sample points on %s in %.3f s (%s)",
        theta.size, points.size, h.shape, time.perf_counter() - t_start, "reference" if reference else method,
    )
    c = _Cast(theta=theta, phi=phi, points=points, vis=vis, s_x=s_x, s_y=s_y, dx=dx,
              a_macro=h.size * dx * dx, facet_s_x=f_sx, facet_s_y=f_sy)
    if own_g1 is not None:
        c.cache["own_g1"] = own_g1
    return c


def _measurement(c: _Cast, shape) -> MaskingMeasurement:
    n = c.theta.size
    g1, vis_p, front_p = np.empty(n), np.empty(n), np.empty(n)
    n_rays = np.empty(n, dtype=np.int64)
    for q in range(n):
        num, den = c.sums(q)
        g1[q] = c.g1(q)
        vis_p[q] = num / c.a_macro
        front_p[q] = den / c.a_macro
        n_rays[q] = int(np.count_nonzero(c.weights(q) > 0.0))  # origins on front-facing facets
    return MaskingMeasurement(
        theta_deg=c.theta.reshape(shape), phi_deg=c.phi.reshape(shape), g1=g1.reshape(shape),
        visible_projected=vis_p.reshape(shape), front_projected=front_p.reshape(shape),
        n_rays=n_rays.reshape(shape),
    )


def _points(h, n_samples, rng, points) -> SamplePoints:
    if points is None:
        return sample_points(h.shape, n_samples=n_samples, rng=rng)
    _check_points(points, h)
    return points


def _check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
    return method


def masking_measurement(h, directions, *, dx: float = 1.0, n_samples=None, rng=None,
                        points: SamplePoints | None = None, workers: int | None = None,
                        method: str = "tiled") -> MaskingMeasurement:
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
        serve every direction. ``n_samples`` None: one per triangle.
    points : SamplePoints, optional
        Explicit ray origins.
    workers : int or None
        Threads for the kernel (default all cores); results do not depend on it.
    method : {"tiled", "global"}
        Ray-marching kernel (:mod:`ndf2hf.raycast`); the same decisions either way.

    Returns
    -------
    MaskingMeasurement
        Arrays of shape ``directions.shape[:-1]``.
    """
    h = check_heightfield(h)
    dx = check_dx(dx)
    theta, phi, shape = _check_directions(directions)
    pts = _points(h, n_samples, rng, points)
    return _measurement(_cast(h, dx, theta, phi, pts, workers=workers, method=_check_method(method)), shape)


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
    h = check_heightfield(h)
    dx = check_dx(dx)
    theta, phi, shape = _check_directions(directions)
    pts = _points(h, n_samples, rng, points)
    return _measurement(_cast(h, dx, theta, phi, pts, reference=True), shape).g1


# --------------------------------------------------------------------------------------------
# masking by facet orientation
# --------------------------------------------------------------------------------------------
def _check_edges(theta_m_edges) -> np.ndarray:
    edges = np.asarray(theta_m_edges, dtype=np.float64).ravel()
    if edges.size < 2 or not np.all(np.isfinite(edges)) or np.any(np.diff(edges) <= 0) \
            or edges[0] < 0.0 or edges[-1] > 90.0:
        raise ValueError(f"theta_m_edges must be at least two increasing values in [0, 90], got {edges}")
    return edges


def _orientation(c: _Cast, rows: np.ndarray, edges: np.ndarray) -> dict:
    """Masking per tilt bin and side for the cast directions ``rows`` (indices into ``c``)."""
    n_bins = edges.size - 1
    theta_m = np.degrees(np.arctan(np.hypot(c.s_x, c.s_y)))
    tilt_bin = np.searchsorted(edges, theta_m, side="right") - 1
    tilt_bin[theta_m == edges[-1]] = n_bins - 1
    inside = (tilt_bin >= 0) & (tilt_bin < n_bins)
    sx, sy = c.s_x, c.s_y
    n_dirs = rows.size
    split = np.full((n_dirs, n_bins, 2), math.nan)
    tilt = np.full((n_dirs, n_bins), math.nan)
    proj = np.zeros((n_dirs, n_bins, 2))
    overall = np.empty(n_dirs)
    spread = np.zeros(n_dirs)
    spread_tilt = np.zeros(n_dirs)
    for k, q in enumerate(rows):
        w, vis = c.weights(q), c.vis[q]
        overall[k] = c.g1(q)
        p = c.phi[q] * _DEG
        away = (-(sx * math.cos(p) + sy * math.sin(p)) < 0.0).astype(np.int64)
        idx = (tilt_bin * 2 + away)[inside]
        wi = w[inside]
        num_b = np.bincount(idx, weights=wi * vis[inside], minlength=2 * n_bins).reshape(n_bins, 2)
        den_b = np.bincount(idx, weights=wi, minlength=2 * n_bins).reshape(n_bins, 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            split[k] = np.where(den_b > 0, num_b / den_b, math.nan)
            tilt[k] = np.where(den_b.sum(1) > 0, num_b.sum(1) / den_b.sum(1), math.nan)
        proj[k] = den_b / c.a_macro
        for g, d, out in ((split[k], den_b, spread), (tilt[k], den_b.sum(1), spread_tilt)):
            pop = d > 0
            out[k] = math.sqrt(np.sum(d[pop] * (g[pop] - overall[k]) ** 2) / np.sum(d[pop])) if pop.any() \
                else math.nan
    fin = np.isfinite(spread)
    return {
        "theta": c.theta[rows].copy(),
        "phi": c.phi[rows].copy(),
        "theta_m_edges": edges,
        "g1_by_bin": tilt,
        "g1_by_bin_split": split,
        "front_projected_by_bin": proj,
        "overall": overall,
        "orientation_spread": spread,
        "orientation_spread_tilt": spread_tilt,
        "orientation_spread_rms": float(np.sqrt(np.mean(spread[fin] ** 2))) if fin.any() else math.nan,
    }


def masking_by_orientation(h, directions, *, theta_m_edges=THETA_M_EDGES, dx: float = 1.0,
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

    :func:`masking_analysis` gives the same result from the cast it shares with the masking curves.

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
    edges = _check_edges(theta_m_edges)
    c = _cast(h, dx, theta, phi, sample_points(h.shape, n_samples=n_samples, rng=rng))
    return _orientation(c, np.arange(theta.size), edges)


# --------------------------------------------------------------------------------------------
# curves
# --------------------------------------------------------------------------------------------
def _curves(theta, phi, shape, target, surface, raycast, source: str) -> dict:
    """The curves dict from the directions' exact G1 (``surface``) and ray-cast G1 (``raycast``, NaN
    where not cast); ``source`` names which of the two is compared with Smith (``measured``)."""
    raycast = np.asarray(raycast, dtype=np.float64)
    surface = np.asarray(surface, dtype=np.float64)
    meas = surface if source == "exact" else raycast
    smith = np.asarray(smith_g1(target, theta, phi), dtype=np.float64)
    diff = meas - smith
    return {
        "theta": theta.copy(),
        "phi": phi.copy(),
        "shape": shape,
        "source": source,
        "measured": meas.copy(),
        "smith": smith,
        "surface": surface.copy(),
        "raycast": raycast.copy(),
        "g1_rmse": float(np.sqrt(np.mean(diff * diff))),
        "g1_max_abs": float(np.max(np.abs(diff))),
        "sampling_rmse": _sampling_rmse(raycast, surface),
        "table": {
            "theta_i_deg": theta.copy(),
            "phi_i_deg": phi.copy(),
            "g1_surface": surface.copy(),
            "g1_raycast": raycast.copy(),
            "g1_smith": smith.copy(),
        },
    }


def _sampling_rmse(raycast: np.ndarray, surface: np.ndarray) -> float:
    """RMS of ``raycast - surface`` over the directions that were cast (finite ``raycast``); NaN if none."""
    cast_ = np.isfinite(raycast)
    d = raycast[cast_] - surface[cast_]
    return float(np.sqrt(np.mean(d * d))) if d.size else math.nan


def masking_curves(h, target, *, theta_deg=np.arange(0, 86, 5), phi_deg=(0, 45, 90), dx: float = 1.0,
                   n_samples=None, rng=None) -> dict:
    """Ray-cast masking of periodic ``h`` beside Smith's G1 of ``target`` on a direction grid.

    Every direction is cast (this is the measurement, tested against the brute-force reference);
    the per-run analysis, :func:`masking_analysis`, takes its curves from the exact identity instead.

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
        Arrays of shape ``(n_theta * n_phi,)``: ``theta``, ``phi`` (degrees); ``raycast``, the
        ray-cast G1; ``surface``, Smith's G1 of ``h``'s own NDF (:func:`smith_g1_heightfield`: the
        ray cast's exact limit); ``smith``, the target's; ``measured``, the G1 compared with Smith
        (here ``raycast``; ``source`` says which, ``"raycast"``). ``shape`` ``(n_theta, n_phi)`` to
        reshape them; ``g1_rmse`` (RMS of ``measured - smith`` over all directions),
        ``g1_max_abs`` (largest ``|measured - smith|``), ``sampling_rmse`` (RMS of
        ``raycast - surface``: the ray caster's sampling error); and ``table``, a dict of the
        columns :data:`MASKING_CSV_COLUMNS` (e.g. for
        ``pandas.DataFrame(d["table"]).to_csv(path, index=False)`` or
        :func:`masking_curves_to_csv`).
    """
    h = check_heightfield(h)
    dx = check_dx(dx)
    t = np.atleast_1d(np.asarray(theta_deg, dtype=np.float64)).ravel()
    p = np.atleast_1d(np.asarray(phi_deg, dtype=np.float64)).ravel()
    theta, phi, _ = _check_directions(direction_grid(t, p))
    c = _cast(h, dx, theta, phi, sample_points(h.shape, n_samples=n_samples, rng=rng))
    raycast = np.array([c.g1(q) for q in range(theta.size)], dtype=np.float64)
    return _curves(theta, phi, (t.size, p.size), target, c.own_g1(), raycast, "raycast")


def masking_curves_to_csv(curves: dict, path_or_buf=None) -> str | None:
    """Write ``curves["table"]`` (columns :data:`MASKING_CSV_COLUMNS`); returns the text if no path."""
    from .csvfile import write_csv

    table = curves["table"]
    return write_csv(MASKING_CSV_COLUMNS, zip(*(table[c] for c in MASKING_CSV_COLUMNS)), path_or_buf)


# --------------------------------------------------------------------------------------------
# the analysis of one run
# --------------------------------------------------------------------------------------------
#: Incidences (theta_i, phi_i) for masking resolved by facet orientation in :func:`masking_analysis`.
ORIENTATION_DIRECTIONS = tuple((t, p) for t in (60.0, 75.0, 85.0) for p in (0.0, 90.0))


@dataclass(frozen=True)
class MaskingAnalysis:
    """Everything a run reports about masking (see :func:`masking_analysis`).

    Attributes
    ----------
    curves : dict
        As :func:`masking_curves` returns (``table`` for ``masking.csv``, ``measured``, ``smith``,
        ``surface``, ``raycast``, ``source``, ``shape`` ``(n_theta, n_phi)``, ...); with
        ``curves="exact"`` (the default) ``measured`` is ``surface``, the exact G1, and ``raycast``
        is NaN on the curve directions that were not cast.
    orientation : dict
        As :func:`masking_by_orientation` returns, for the orientation directions.
    g1_rmse, g1_max_abs : float
        RMS and largest ``|curves["measured"] - smith_g1(target)|`` over the curve directions.
    g1_sampling_rmse : float
        RMS over the directions cast (``sampling``) of the ray-cast G1 minus the exact
        ``smith_g1_heightfield(h)`` (its limit): the ray caster's sampling error, checked on every
        run. NaN if nothing was cast.
    n_rays : int
        Sample points (ray origins) per direction cast (0 if nothing was cast).
    orientation_spread_rms : float
        ``orientation["orientation_spread_rms"]`` (0 under Smith's assumption).
    n_directions_cast : int
        Distinct directions cast (each once).
    sampling : dict
        The directions cast, each once: ``theta``, ``phi`` (degrees), ``raycast`` (ray-cast G1),
        ``surface`` (exact G1), each of shape ``(n_directions_cast,)``.
    g2 : ndf2hf.g2.G2Result or None
        Joint masking-shadowing on ``g2_pairs`` (from the same cast), if asked for.
    """

    curves: dict
    orientation: dict
    g1_rmse: float
    g1_max_abs: float
    g1_sampling_rmse: float
    n_rays: int
    orientation_spread_rms: float
    n_directions_cast: int
    sampling: dict = field(default_factory=dict)
    g2: object = None

    def metrics(self) -> dict[str, float]:
        """``g1_rmse``, ``g1_max_abs``, ``g1_sampling_rmse``, ``n_rays``, ``g1_orientation_spread``
        (and the ``g2_rmse_*`` of :meth:`ndf2hf.g2.G2Result.metrics` if ``g2`` was measured)."""
        out = {
            "g1_rmse": self.g1_rmse,
            "g1_max_abs": self.g1_max_abs,
            "g1_sampling_rmse": self.g1_sampling_rmse,
            "n_rays": float(self.n_rays),
            "g1_orientation_spread": self.orientation_spread_rms,
        }
        if self.g2 is not None:
            out.update(self.g2.metrics())
        return out


def _distinct(theta: np.ndarray, phi: np.ndarray, keys: dict | None = None) -> np.ndarray:
    """Each direction's index among the distinct ones (exactly equal pairs) in ``keys``, which
    grows in order of first appearance."""
    keys = {} if keys is None else keys
    return np.array([keys.setdefault((float(th), float(ph)), len(keys)) for th, ph in zip(theta, phi)],
                    dtype=np.int64)


def masking_analysis(h, target, *, theta_deg=np.arange(0.0, 85.0 + 1e-9, 5.0), phi_deg=(0.0, 45.0, 90.0),
                     orientation_directions=ORIENTATION_DIRECTIONS, theta_m_edges=THETA_M_EDGES,
                     g2_pairs=None, curves: str = "exact", dx: float = 1.0, n_samples=None, rng=None,
                     workers: int | None = None, method: str = "tiled") -> MaskingAnalysis:
    """Masking curves against Smith, masking by facet orientation (and G2) of periodic ``h``.

    The curves' G1 comes from the exact visible-area identity (``curves="exact"``, the default):
    Smith's formula on the surface's own facets, :func:`smith_g1_heightfield`, which is what the
    ray cast converges to (see the module docstring), in one pass over the facets for every
    direction. Rays are cast only where only rays can answer: the orientation directions and the
    directions of ``g2_pairs``, every distinct one once with the same sample points, over facets
    computed once; the ray-cast G1 of those directions against the exact one is
    ``g1_sampling_rmse``, a check of the caster on every run. ``curves="raycast"`` casts the curve
    directions too and compares the ray-cast G1 with Smith (the curves then equal
    :func:`masking_curves`). Either way the orientation-resolved masking and G2 equal
    :func:`masking_by_orientation` and :func:`ndf2hf.g2.g2_table` called with the same
    ``n_samples`` and ``rng``.

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``, shape ``(ny, nx)``, tiled periodically.
    target
        Anything :func:`smith_g1` accepts.
    theta_deg, phi_deg : array_like
        Curve incidences and azimuths (degrees).
    orientation_directions : array_like, shape ``(n, 2)``
        ``(theta_i, phi_i)`` for the orientation-resolved masking (may be empty: ``orientation`` then
        has no rows and a NaN spread).
    theta_m_edges : array_like
        Tilt bin edges (degrees) for the orientation-resolved masking.
    g2_pairs : array_like, shape ``(n, 4)``, optional
        ``(theta_i, phi_i, theta_o, phi_o)`` (degrees, e.g. :func:`ndf2hf.g2.g2_pairs`): also measure
        ``G2`` beside Smith's forms (``result.g2``, periodic surfaces as everything here).
    curves : {"exact", "raycast"}
        Where the curves' G1 comes from (see above).
    dx : float
        Grid spacing.
    n_samples : int or None
        Rays per direction; None: :func:`default_n_samples` (``g1_sampling_rmse <= 2e-3`` at every size).
    rng : numpy.random.Generator, int or None
        As :func:`sample_points`.
    workers : int or None
        Threads for the kernel; results do not depend on it.
    method : {"tiled", "global"}
        Ray-marching kernel; the same decisions either way ("global" is the previous, slower one).

    Returns
    -------
    MaskingAnalysis
    """
    h = check_heightfield(h)
    dx = check_dx(dx)
    method = _check_method(method)
    if curves not in CURVE_SOURCES:
        raise ValueError(f"curves must be one of {list(CURVE_SOURCES)}, got {curves!r}")
    t = np.atleast_1d(np.asarray(theta_deg, dtype=np.float64)).ravel()
    p = np.atleast_1d(np.asarray(phi_deg, dtype=np.float64)).ravel()
    c_theta, c_phi, _ = _check_directions(direction_grid(t, p))
    od = np.asarray(orientation_directions, dtype=np.float64).reshape(-1, 2)
    o_theta, o_phi, _ = _check_directions(od) if od.size else (np.zeros(0), np.zeros(0), (0,))
    edges = _check_edges(theta_m_edges)
    if g2_pairs is not None:
        from .g2 import _check_pairs

        gp = _check_pairs(g2_pairs)
        g_dirs = np.concatenate([gp[:, :2], gp[:, 2:]])
    else:
        g_dirs = np.zeros((0, 2))
    if n_samples is None:
        n_samples = default_n_samples(h.shape)
    # the directions cast, distinct (exactly equal pairs), in order of first appearance: the curve
    # directions first if they are cast, then the orientation and G2 directions
    keys: dict[tuple[float, float], int] = {}
    curve_rows = _distinct(c_theta, c_phi, keys) if curves == "raycast" else None
    ray_rows = _distinct(np.concatenate([o_theta, g_dirs[:, 0]]), np.concatenate([o_phi, g_dirs[:, 1]]), keys)
    if curve_rows is None:  # a curve direction's row in the cast, -1 if it is not cast
        curve_rows = np.array([keys.get((float(th), float(ph)), -1) for th, ph in zip(c_theta, c_phi)],
                              dtype=np.int64)
    cast_theta = np.array([k[0] for k in keys], dtype=np.float64)
    cast_phi = np.array([k[1] for k in keys], dtype=np.float64)
    # the exact G1 of every direction (curves and cast), one pass over the facets
    slopes = facet_slopes(h, boundary="periodic", dx=dx)  # all the cast and the exact G1 need of the facets
    own = smith_g1_facets(*slopes, np.concatenate([c_theta, cast_theta]), np.concatenate([c_phi, cast_phi]),
                          dx=dx, a_macro=h.size * dx * dx)
    own_curves, own_cast = own[:c_theta.size], own[c_theta.size:]
    pts = sample_points(h.shape, n_samples=n_samples, rng=rng)
    c = _cast(h, dx, cast_theta, cast_phi, pts, workers=workers, method=method, slopes=slopes, own_g1=own_cast)
    g1_cast = np.array([c.g1(q) for q in range(cast_theta.size)], dtype=np.float64)
    raycast = np.full(c_theta.size, math.nan)
    hit = curve_rows >= 0
    raycast[hit] = g1_cast[curve_rows[hit]]
    curves_d = _curves(c_theta, c_phi, (t.size, p.size), target, own_curves, raycast, curves)
    n_o = o_theta.size
    orient = _orientation(c, ray_rows[:n_o], edges)
    g2 = None
    if g2_pairs is not None:
        from .g2 import _result

        n_g = gp.shape[0]
        g2 = _result(c, gp, ray_rows[n_o:n_o + n_g], ray_rows[n_o + n_g:], target)
    return MaskingAnalysis(
        curves=curves_d,
        orientation=orient,
        g1_rmse=curves_d["g1_rmse"],
        g1_max_abs=curves_d["g1_max_abs"],
        g1_sampling_rmse=_sampling_rmse(g1_cast, own_cast),
        n_rays=int(pts.size) if keys else 0,
        orientation_spread_rms=orient["orientation_spread_rms"],
        n_directions_cast=len(keys),
        sampling={"theta": cast_theta, "phi": cast_phi, "raycast": g1_cast, "surface": own_cast.copy()},
        g2=g2,
    )
