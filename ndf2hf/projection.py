"""Projection solver: rank-match the facets to the target, then integrate back to a heightfield.

Every triangle of the grid covers the same projected area (``dx^2 / 2``), so a surface whose NDF
is the target is one whose triangles, counted equally, follow the target's *projected-area*
distribution ``D(m) cos(theta_m)``. Each iteration

1. **rank matching** (optimal transport of slopes): the current facets are sorted and given the
   target's quantiles. Isotropic 1-D targets: by ``theta_m``, each facet keeping its azimuth.
   Otherwise a 2-D (Knothe-Rosenblatt) assignment: facets sorted by ``phi_m`` get the target's
   azimuth quantiles, then within every fine phi sector they are sorted by ``theta_m`` and get
   that sector's conditional theta quantiles;
2. **least-squares integration**: the heightfield whose edge differences are closest to the ones
   the matched facets ask for (each grid edge is a side of two triangles, so its target difference
   is their mean). Periodic: exact, by FFT. Open: the Neumann problem with every edge weighted
   equally, exact by DCT-II.

The target distribution is tabulated on a fine grid (``theta_res_deg``, ``phi_sectors_fine``) from
``target.ndf`` (true-area frequencies times ``cos(theta)`` at the fine bin centre), piecewise uniform
within fine bins; a table that cannot be refined is used at its own bins.

Anisotropic analytic lobes (``target.slope_family() == "stretched"``) are matched in stretched slope
space ``u = (s_x / alpha_x, s_y / alpha_y)``, where they are isotropic. Light-tailed ones (Beckmann:
unit-roughness probability of ``|u| > 10`` below ``SLICED_MAX_TAIL``) by sliced optimal transport
(:class:`SlicedStretchedMatcher`: ``STRETCHED_SLICES`` 1-D transports along golden-ratio directions per
iteration), which matches the joint 2-D distribution: at 1024^2 the held-out error of anisotropic
Beckmann falls about 13x below the i.i.d. level, where per-sector rank matching sat at that level
(the radii within a sector were coupled to the azimuths at random). Heavy-tailed ones (GGX) keep the
per-sector matching (:func:`rank_match_stretched`): plain slices did worse there, and slices after a
radial Gaussianisation of ``u`` (``HEAVY_TAILS = "gaussianised"``) did better at 256^2 (held-out
4.6e-3..6.9e-3 vs 7.2e-3..9.4e-3 over three seeds) but worse at 1024^2 (8.2e-4 vs 6.8e-4), all near
the i.i.d. level. ``STRETCHED_SLICES = 0`` restores the per-sector matching for every lobe.

A target that has its own facets (``target.facet_sample()``, e.g. a
:class:`~ndf2hf.targets.MeasuredTarget`) is matched to *their* distribution instead, not to a
binned table: by rank, facets get the target facets' weighted azimuth quantiles and, within each of
``empirical_sectors`` azimuth runs of equal rank, their ``tan(theta_m)`` quantiles
(:func:`rank_match_empirical`), interpolated between the target's facets. A surface that already has
the target's facets is left as it is.

A measured target whose heights are stored in coarse steps (``lattice_max_levels``) gets a periodic
output on its own height lattice (:mod:`ndf2hf.lattice`): its NDF is a sum of spikes there.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from . import kernels
from .annealing import normalize_rng, resolve_target
from .geometry import check_boundary, check_heightfield, facet_slopes, resolve_spacing
from .metrics import mse
from .ndf import NDF, measure_ndf, uniform_edges
from .options import CommonOptions, ProjectionOptions
from .threads import max_threads
from .result import CallbackState, History, SynthesisResult
from .sliced_kernels import slice_step
from .lattice import lattice_for, snap_to_lattice
from .surfaces import gaussian_heightfield

logger = logging.getLogger(__name__)

_C, _P = CommonOptions, ProjectionOptions  # the defaults' one home
#: 1-D transport steps per projection iteration of the sliced matching (light-tailed anisotropic lobes)
STRETCHED_SLICES = 32
#: the sliced matching is for light-tailed lobes: unit-roughness projected-area probability of |u| > 10 below this
SLICED_MAX_TAIL = 1e-6
#: heavy-tailed lobes (GGX): ``"sectors"`` (per-sector matching, the default) or ``"gaussianised"``
#: (sliced transport after a radial Gaussianisation: better at 256^2, worse at 1024^2, both near i.i.d.)
HEAVY_TAILS = "sectors"


@dataclass(frozen=True)
class SlopeDistribution:
    """The target's projected-area distribution on a fine grid.

    Attributes:
        theta_edges: shape ``(T + 1,)`` degrees; phi_edges: shape ``(P + 1,)`` degrees.
        weights: shape ``(T, P)``, non-negative, summing to 1 (projected area per bin).
    """

    theta_edges: np.ndarray
    phi_edges: np.ndarray
    weights: np.ndarray

    @property
    def is_1d(self) -> bool:
        return self.weights.shape[1] == 1

    def theta_quantiles(self, q: np.ndarray, p: int | None = None) -> np.ndarray:
        """Theta (degrees) at quantiles ``q`` of the marginal (``p`` None) or of sector ``p``."""
        w = self.weights.sum(axis=1) if p is None else self.weights[:, p]
        return _quantiles(w, self.theta_edges, q)

    def phi_quantiles(self, q: np.ndarray) -> np.ndarray:
        return _quantiles(self.weights.sum(axis=0), self.phi_edges, q)


def _quantiles(w: np.ndarray, edges: np.ndarray, q: np.ndarray) -> np.ndarray:
    c = np.concatenate([[0.0], np.cumsum(w)])
    c /= c[-1]
    # piecewise uniform within bins; empty bins are skipped (flat CDF)
    keep = np.concatenate([[True], np.diff(c) > 0])
    return np.interp(q, c[keep], edges[keep])


def slope_distribution(target, *, loss_ndf: NDF, isotropic: bool, theta_res_deg: float = 0.05,
                       phi_sectors_fine: int = 72) -> SlopeDistribution:
    """Tabulate ``target``'s projected-area distribution finely (see the module docstring)."""
    te, pe = uniform_edges(max(1, int(round(90.0 / theta_res_deg))), 1 if isotropic else phi_sectors_fine)
    try:
        fine = target.ndf(te, pe) if hasattr(target, "ndf") else target.rebin(te, pe)
    except ValueError:
        fine = loss_ndf if not isotropic else loss_ndf.theta_marginal()
        logger.info("target cannot be refined; matching at its own %s bins", fine.shape)
    centres = np.radians(0.5 * (fine.theta_edges[:-1] + fine.theta_edges[1:]))
    w = fine.values * np.cos(centres)[:, None]
    return SlopeDistribution(np.asarray(fine.theta_edges), np.asarray(fine.phi_edges), w / w.sum())


def facet_angles(sx: np.ndarray, sy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``theta_m`` (degrees) and ``phi_m`` (degrees, [0, 360)) of facets with slopes ``sx, sy``."""
    theta = np.degrees(np.arctan(np.hypot(sx, sy)))
    phi = np.degrees(np.arctan2(-sy, -sx)) % 360.0
    return theta, phi


def rank_match(sx: np.ndarray, sy: np.ndarray, dist: SlopeDistribution) -> tuple[np.ndarray, np.ndarray]:
    """New facet slopes with exactly the target's quantiles, assigned in the current facets' order.

    Args:
        sx, sy: current slopes, shape ``(N,)``.
    Returns:
        ``(sx_new, sy_new)``, shape ``(N,)``: sorted, their ``theta_m`` are the target's theta
        quantiles at ``(i + 0.5) / N`` (1-D) or per sector (2-D).
    """
    n = sx.size
    theta, phi = facet_angles(sx, sy)
    q = (np.arange(n) + 0.5) / n
    theta_new = np.empty(n)
    if dist.is_1d:
        theta_new[np.argsort(theta, kind="stable")] = dist.theta_quantiles(q)
        phi_new = phi
    else:
        order = np.argsort(phi, kind="stable")
        phi_sorted = dist.phi_quantiles(q)  # non-decreasing, so each sector is a run of ranks
        phi_new = np.empty(n)
        phi_new[order] = phi_sorted
        bounds = np.searchsorted(phi_sorted, dist.phi_edges[1:-1], side="left")
        for p, (a, b) in enumerate(zip(np.concatenate([[0], bounds]), np.concatenate([bounds, [n]]))):
            if b > a:
                idx = order[a:b]
                theta_new[idx[np.argsort(theta[idx], kind="stable")]] = dist.theta_quantiles(
                    (np.arange(b - a) + 0.5) / (b - a), p)
    t = np.tan(np.radians(theta_new))
    ph = np.radians(phi_new)
    return -t * np.cos(ph), -t * np.sin(ph)


def rank_match_stretched(sx: np.ndarray, sy: np.ndarray, tan_quantile, alpha_x: float, alpha_y: float,
                         n_sectors: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Rank matching for stretch-invariant families (anisotropic Beckmann, GGX).

    Their slope distribution is an isotropic unit-roughness one stretched by ``(alpha_x, alpha_y)``,
    so in stretched slopes ``u = (s_x / alpha_x, s_y / alpha_y)`` it is isotropic: the azimuths of
    ``u`` are rank-matched to a uniform distribution, then within each of ``n_sectors`` azimuth
    sectors the lengths ``|u|`` are rank-matched to the unit-roughness ``tan(theta_m)`` quantiles
    (``tan_quantile(q)``). Returns the new ``(s_x, s_y)``, shape ``(N,)``.
    """
    ux = sx / alpha_x
    uy = sy / alpha_y
    n = ux.size
    r = np.hypot(ux, uy)
    ang = np.arctan2(uy, ux)
    order = np.argsort(ang, kind="stable")
    ang_new = np.empty(n)
    ang_new[order] = -np.pi + 2.0 * np.pi * (np.arange(n) + 0.5) / n
    r_new = np.empty(n)
    bounds = np.linspace(0, n, n_sectors + 1).round().astype(np.int64)  # sectors are runs of ranks
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b > a:
            idx = order[a:b]
            r_new[idx[np.argsort(r[idx], kind="stable")]] = tan_quantile((np.arange(b - a) + 0.5) / (b - a))
    return alpha_x * r_new * np.cos(ang_new), alpha_y * r_new * np.sin(ang_new)


def projected_quantile_table(radius_quantile, n_radii: int = 2048, n_grid: int = 2049) -> tuple[np.ndarray, np.ndarray]:
    """``(cdf, x)``: the CDF of the 1-D projection ``x = u . d`` (any unit ``d``) of an isotropic 2-D
    distribution whose radius has quantile function ``radius_quantile``, tabulated for interpolation.

    ``P(u . d <= x) = E_R[1 - arccos(clip(x / R, -1, 1)) / pi]`` (the azimuth is uniform and
    independent of the radius), by the midpoint rule over ``n_radii`` radial quantiles at levels
    ``(1 - cos(pi t)) / 2`` (crowded at both ends, weighted); ``x`` runs over a grid that follows the
    distribution (radial quantiles, both signs, and a uniform grid), so heavy tails are covered.
    """
    t = (np.arange(n_radii) + 0.5) / n_radii
    qr = 0.5 - 0.5 * np.cos(np.pi * t)  # levels crowded at both ends (the kink of arccos(x / R)
    wr = np.sin(np.pi * t)  # at R = |x| is resolved for small |x|; the tail), weighted by dq/dt
    wr /= wr.sum()
    r = np.asarray(radius_quantile(qr), dtype=np.float64)
    rq = np.asarray(radius_quantile(1.0 - (1.0 - np.linspace(0.0, 1.0, n_grid // 2 + 1)[1:-1]) ** 4), dtype=np.float64)
    rmax = float(r[-1])
    pos = np.unique(np.concatenate([rq, np.linspace(0.0, rmax, n_grid // 2 + 1)[1:]]))
    x = np.concatenate([-pos[::-1], [0.0], pos])
    cdf = np.empty(x.size)
    for a in range(0, x.size, 256):  # blocks of (256, n_radii)
        xb = x[a:a + 256, None]
        cdf[a:a + 256] = 1.0 - np.arccos(np.clip(xb / np.where(r > 0, r, np.inf)[None, :], -1.0, 1.0)) @ wr / np.pi
    cdf = np.maximum.accumulate(cdf)
    cdf[x.size // 2] = 0.5
    return cdf, x


class SlicedStretchedMatcher:
    """Sliced optimal transport of stretched slopes ``u = (s_x / alpha_x, s_y / alpha_y)``.

    The target is isotropic in ``u``, so its projection on every direction ``d`` has one 1-D
    distribution (:func:`projected_quantile_table`). One call makes ``slices`` 1-D optimal-transport
    steps: for direction ``d_k`` (angles following the golden-ratio sequence over [0, pi), continued
    from call to call), the facets sorted by ``u . d_k`` are moved along ``d_k`` onto that
    distribution's quantiles at ``(i + 0.5) / N``. Every step is a small displacement once the facets
    are near the target (1-D transport of an almost matched sample), so the least-squares integration
    keeps most of it; repeated steps match the joint 2-D distribution, not only the radius and the
    azimuth separately, and the iterates drive it far below the error of i.i.d. samples.
    Stateful (the direction sequence goes on from call to call): one matcher per run, which keeps
    a run deterministic per seed.

    With ``radius_cdf`` (heavy-tailed lobes, GGX) the transport runs in Gaussianised coordinates:
    each ``u`` is rescaled radially to ``w = u g(|u|) / |u|``, ``g(r) = sqrt(-log(1 - F(r)))``
    (``F = radius_cdf``), which maps the isotropic target to the standard isotropic Gaussian
    (``|w|^2 ~ Exp(1)``), so the 1-D marginals are ``N(0, 1/2)``; the transported ``w`` go back by
    ``|u| = radius_quantile(1 - exp(-|w|^2))``. The tail is compressed where the slices work.
    """

    GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0

    def __init__(self, radius_quantile, alpha_x: float, alpha_y: float, slices: int, radius_cdf=None):
        self.alpha_x, self.alpha_y = float(alpha_x), float(alpha_y)
        self.slices = int(slices)
        self.radius_quantile, self.radius_cdf = radius_quantile, radius_cdf
        if radius_cdf is None:
            self.cdf, self.x = projected_quantile_table(radius_quantile)
        self.k = 0
        self._n = -1

    def _to_gaussian(self, u: np.ndarray) -> None:
        r = np.hypot(u[:, 0], u[:, 1])
        g = np.sqrt(-np.log1p(-np.minimum(self.radius_cdf(r), 1.0 - 1e-15)))
        u *= np.where(r > 0, g / np.where(r > 0, r, 1.0), 1.0)[:, None]

    def _from_gaussian(self, u: np.ndarray) -> None:
        g = np.hypot(u[:, 0], u[:, 1])
        r = self.radius_quantile(-np.expm1(-g * g))
        u *= np.where(g > 0, r / np.where(g > 0, g, 1.0), 0.0)[:, None]

    def __call__(self, sx: np.ndarray, sy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = sx.size
        if n != self._n:
            self._n = n
            q = (np.arange(n) + 0.5) / n
            import scipy.special  # here, not at import: an annealing run never needs it

            # Gaussianised: u . d ~ N(0, 1/2), whose quantiles are erfinv(2q - 1)
            self._q = scipy.special.erfinv(2.0 * q - 1.0) if self.radius_cdf is not None else np.interp(q, self.cdf, self.x)
        u = np.empty((n, 2))
        u[:, 0] = sx / self.alpha_x
        u[:, 1] = sy / self.alpha_y
        if self.radius_cdf is not None:
            self._to_gaussian(u)
        for _ in range(self.slices):
            a = math.pi * ((self.k * self.GOLDEN) % 1.0)
            self.k += 1
            slice_step(u, math.cos(a), math.sin(a), self._q)
        if self.radius_cdf is not None:
            self._from_gaussian(u)
        return self.alpha_x * u[:, 0], self.alpha_y * u[:, 1]


def _weighted_quantile_table(values: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(cum, sorted_values)``: the mid-point cumulative weights in (0, 1) of the sorted values, for
    interpolating the weighted empirical quantile function."""
    o = np.argsort(values, kind="stable")
    v = values[o]
    w = weights[o]
    c = np.cumsum(w)
    tot = c[-1]
    if tot > 0:
        c = (c - 0.5 * w) / tot
    else:
        c = (np.arange(v.size) + 0.5) / v.size
    return c, v


@dataclass(frozen=True)
class EmpiricalSlopes:
    """A target's facets prepared for :func:`rank_match_empirical`.

    Attributes:
        phi_cum, phi_sorted: the weighted empirical quantile function of ``phi_m`` (degrees).
        sectors: per azimuth run ``s`` (facets whose weighted ``phi_m`` rank lies in
            ``[s/S, (s+1)/S)``), ``(cum, tan_theta_sorted)``, the quantile function of ``tan(theta_m)``;
            empty for 1-D (theta-only) matching.
    """

    phi_cum: np.ndarray
    phi_sorted: np.ndarray
    sectors: tuple
    #: the quantile function ``(cum, tan_theta_sorted)`` of all facets (used with no sectors)
    radius: tuple

    @property
    def n_sectors(self) -> int:
        return len(self.sectors)

    @classmethod
    def from_sample(cls, s_x, s_y, weight, n_sectors: int = 64) -> EmpiricalSlopes:
        """From facet slopes ``s_x, s_y`` and projected-area weights, shape ``(M,)`` each.
        ``n_sectors`` 0: theta-only matching (each facet keeps its azimuth)."""
        s_x = np.asarray(s_x, dtype=np.float64)
        s_y = np.asarray(s_y, dtype=np.float64)
        w = np.asarray(weight, dtype=np.float64)
        if not (s_x.shape == s_y.shape == w.shape and s_x.ndim == 1 and s_x.size > 0):
            raise ValueError("facet sample: s_x, s_y and weight must be 1-D arrays of one non-zero length")
        if not (np.all(np.isfinite(s_x)) and np.all(np.isfinite(s_y)) and np.all(w >= 0) and w.sum() > 0):
            raise ValueError("facet sample: slopes must be finite and weights non-negative, not all zero")
        _, phi = facet_angles(s_x, s_y)
        r = np.hypot(s_x, s_y)
        radius = _weighted_quantile_table(r, w)
        if int(n_sectors) <= 0:
            return cls(np.zeros(0), np.zeros(0), (), radius)
        n_sectors = int(min(n_sectors, s_x.size))
        phi_cum, _ = _weighted_quantile_table(phi, w)
        order = np.argsort(phi, kind="stable")
        run = np.minimum((phi_cum * n_sectors).astype(np.int64), n_sectors - 1)
        bounds = np.searchsorted(run, np.arange(n_sectors + 1), side="left")
        sectors = []
        for a, b in zip(bounds[:-1], bounds[1:]):
            idx = order[a:b] if b > a else order[min(a, order.size - 1):][:1]
            sectors.append(_weighted_quantile_table(r[idx], w[idx]))
        return cls(phi_cum, phi[order], tuple(sectors), radius)


def rank_match_empirical(sx: np.ndarray, sy: np.ndarray, emp: EmpiricalSlopes) -> tuple[np.ndarray, np.ndarray]:
    """New slopes with a target's own facet distribution, assigned in the current facets' order.

    Knothe-Rosenblatt by rank: the current facets (shape ``(N,)``) sorted by ``phi_m`` get the
    target's weighted ``phi_m`` quantiles at ``(i + 0.5) / N``; rank ``i`` falls into run
    ``floor((i + 0.5) / N * S)`` of ``S = emp.n_sectors``, and within run ``s`` the facets sorted by ``tan(theta_m)`` get run ``s``'s
    quantiles of ``tan(theta_m)``. If the current facets already have the target's distribution
    (same count, equal weights), every facet keeps its slopes. With no sectors (1-D matching) the
    facets sorted by ``tan(theta_m)`` get the target's quantiles of it and keep their azimuths.
    """
    n = sx.size
    r = np.hypot(sx, sy)
    if emp.n_sectors == 0:
        r_new = np.empty(n)
        r_new[np.argsort(r, kind="stable")] = np.interp((np.arange(n) + 0.5) / n, *emp.radius)
        flat = r == 0.0
        scale = r_new / np.where(flat, 1.0, r)
        return np.where(flat, -r_new, sx * scale), np.where(flat, 0.0, sy * scale)
    _, phi = facet_angles(sx, sy)
    order = np.argsort(phi, kind="stable")
    q = (np.arange(n) + 0.5) / n
    phi_new = np.empty(n)
    phi_new[order] = np.interp(q, emp.phi_cum, emp.phi_sorted)
    r_new = np.empty(n)
    # rank i is in run floor((i + 0.5) / n * S), as the target's facets were split
    run = np.minimum(((np.arange(n) + 0.5) / n * emp.n_sectors).astype(np.int64), emp.n_sectors - 1)
    bounds = np.searchsorted(run, np.arange(emp.n_sectors + 1), side="left")
    for (c, v), a, b in zip(emp.sectors, bounds[:-1], bounds[1:]):
        if b > a:
            idx = order[a:b]
            r_new[idx[np.argsort(r[idx], kind="stable")]] = np.interp((np.arange(b - a) + 0.5) / (b - a), c, v)
    ph = np.radians(phi_new)
    return -r_new * np.cos(ph), -r_new * np.sin(ph)


def edge_targets(sx: np.ndarray, sy: np.ndarray, shape, boundary: str, dx: float, dy: float | None = None):
    """Target edge differences from per-triangle slopes (triangle order of :mod:`ndf2hf.geometry`).

    Returns ``(u, v)``: ``u[y, x]`` for ``h[y, x+1] - h[y, x]`` and ``v[y, x]`` for
    ``h[y+1, x] - h[y, x]``; periodic shapes ``(ny, nx)``, open ``(ny, nx-1)`` and ``(ny-1, nx)``.
    Each is the mean of the (one or two) triangles that have that edge as a side.
    ``dy`` (default ``dx``) is the spacing along y, turning ``s_y`` into height differences.
    """
    dy = dx if dy is None else dy
    ny, nx = shape
    if boundary == "periodic":
        s = sx.reshape(ny, nx, 2) * dx
        t = sy.reshape(ny, nx, 2) * dy
        u = 0.5 * (s[:, :, 0] + np.roll(s[:, :, 1], 1, axis=0))  # T1 of (y, x), T2 of (y-1, x)
        v = 0.5 * (np.roll(t[:, :, 0], 1, axis=1) + t[:, :, 1])  # T1 of (y, x-1), T2 of (y, x)
        return u, v
    s = sx.reshape(ny - 1, nx - 1, 2) * dx
    t = sy.reshape(ny - 1, nx - 1, 2) * dy
    u = np.zeros((ny, nx - 1))
    cu = np.zeros((ny, nx - 1))
    u[:-1] += s[:, :, 0]
    cu[:-1] += 1
    u[1:] += s[:, :, 1]
    cu[1:] += 1
    v = np.zeros((ny - 1, nx))
    cv = np.zeros((ny - 1, nx))
    v[:, 1:] += t[:, :, 0]
    cv[:, 1:] += 1
    v[:, :-1] += t[:, :, 1]
    cv[:, :-1] += 1
    return u / cu, v / cv


def integrate(u: np.ndarray, v: np.ndarray, shape, boundary: str, mean: float = 0.0) -> np.ndarray:
    """Least-squares heightfield for edge differences ``u`` (along x) and ``v`` (along y)."""
    import scipy.fft  # here, not at import: an annealing run never needs it

    ny, nx = shape
    if boundary == "periodic":
        kx = np.exp(2j * np.pi * np.fft.fftfreq(nx)) - 1.0
        ky = np.exp(2j * np.pi * np.fft.fftfreq(ny)) - 1.0
        U = scipy.fft.fft2(u, workers=max_threads())
        V = scipy.fft.fft2(v, workers=max_threads())
        num = np.conj(kx)[None, :] * U + np.conj(ky)[:, None] * V
        den = (np.abs(kx) ** 2)[None, :] + (np.abs(ky) ** 2)[:, None]
        den[0, 0] = 1.0
        H = num / den
        H[0, 0] = 0.0
        return scipy.fft.ifft2(H, workers=max_threads()).real + mean
    # open: normal equations Dx^T Dx h + Dy^T Dy h = Dx^T u + Dy^T v (Neumann Laplacian), DCT-II
    rhs = np.zeros(shape)
    rhs[:, 1:] += u
    rhs[:, :-1] -= u
    rhs[1:, :] += v
    rhs[:-1, :] -= v
    R = scipy.fft.dctn(rhs, type=2, norm="ortho", workers=max_threads())
    lx = 2.0 - 2.0 * np.cos(np.pi * np.arange(nx) / nx)
    ly = 2.0 - 2.0 * np.cos(np.pi * np.arange(ny) / ny)
    den = lx[None, :] + ly[:, None]
    den[0, 0] = 1.0
    H = R / den
    H[0, 0] = 0.0
    return scipy.fft.idctn(H, type=2, norm="ortho", workers=max_threads()) + mean


def fast_ndf(h, theta_edges, phi_edges, boundary: str, dx: float, dy: float | None = None) -> NDF:
    """:func:`~ndf2hf.ndf.measure_ndf` through the numba kernel (for loops over large fields).

    The kernel has one spacing; with ``dy`` different from ``dx`` the NumPy measurement is used."""
    if dy is not None and dy != dx:
        return measure_ndf(h, theta_edges=theta_edges, phi_edges=phi_edges, boundary=boundary, dx=dx, dy=dy)
    return NDF(theta_edges, phi_edges, kernels.measure_hist(h, boundary == "periodic", dx,
                                                            np.ascontiguousarray(theta_edges),
                                                            np.ascontiguousarray(phi_edges)))


def _measure_loss(h, target_ndf: NDF, boundary: str, dx: float, dy: float | None = None) -> float:
    return mse(fast_ndf(h, target_ndf.theta_edges, target_ndf.phi_edges, boundary, dx, dy), target_ndf)


def starting_surface(shape, *, rng, correlation_length: float, dx: float, alpha_x: float = 0.5,
                     alpha_y: float = 0.5) -> np.ndarray:
    """A Gaussian random surface (Beckmann slopes ``alpha_x``, ``alpha_y``) with the given correlation
    length in cells: the projection's start. Its texture survives the projection, which keeps the
    facets' rank order."""
    return gaussian_heightfield(shape, rng=rng, alpha=alpha_x, alpha_y=alpha_y,
                                correlation_length=correlation_length, dx=dx)


def make_matcher(target, loss_ndf: NDF, *, theta_res_deg: float = 0.05, phi_sectors_fine: int = 72,
                 stretched_sectors: int = 16, empirical_sectors: int = 64):
    """The rank-matching step for ``target``: ``(mode, match)`` with ``match(sx, sy) -> (sx', sy')``.

    ``mode`` is ``"empirical"`` (the target's own facets, :func:`rank_match_empirical`),
    ``"sliced"`` (anisotropic light-tailed lobes such as Beckmann, :class:`SlicedStretchedMatcher`),
    ``"stretched"`` (anisotropic heavy-tailed lobes such as GGX, or any lobe with
    ``STRETCHED_SLICES = 0``: per-sector matching, :func:`rank_match_stretched`),
    ``"sliced_gaussianised"`` (heavy-tailed lobes with ``HEAVY_TAILS = "gaussianised"``),
    ``"theta"`` or ``"polar"`` (a tabulated fine distribution, :func:`rank_match`).
    """
    family = target.slope_family() if callable(getattr(target, "slope_family", None)) else "binned"
    if family == "empirical":
        mode = "empirical"
        sample = target.facet_sample()
        emp = EmpiricalSlopes.from_sample(sample.s_x, sample.s_y, sample.weight,
                                          empirical_sectors if loss_ndf.phi_bins > 1 else 0)

        def match(sx, sy):
            return rank_match_empirical(sx, sy, emp)
    elif family == "stretched" and not (target.alpha_x == target.alpha_y and loss_ndf.phi_bins == 1):
        mode = "stretched"
        unit = target.unit_roughness()
        unit_dist = slope_distribution(unit, loss_ndf=loss_ndf, isotropic=True, theta_res_deg=theta_res_deg)
        def tan_q(q):
            return np.tan(np.radians(unit_dist.theta_quantiles(q)))

        tail = float(unit_dist.weights[unit_dist.theta_edges[1:] > math.degrees(math.atan(10.0))].sum())
        if STRETCHED_SLICES > 0 and tail < SLICED_MAX_TAIL:
            mode = "sliced"
            match = SlicedStretchedMatcher(tan_q, target.alpha_x, target.alpha_y, STRETCHED_SLICES)
        elif STRETCHED_SLICES > 0 and HEAVY_TAILS == "gaussianised":  # heavy tails (GGX), experimental
            mode = "sliced_gaussianised"
            w = unit_dist.weights.sum(axis=1)
            cum = np.concatenate([[0.0], np.cumsum(w)]) / w.sum()

            def radius_cdf(r):  # the table's own CDF (piecewise uniform in theta), inverse of tan_q
                return np.interp(np.degrees(np.arctan(r)), unit_dist.theta_edges, cum)

            match = SlicedStretchedMatcher(tan_q, target.alpha_x, target.alpha_y, STRETCHED_SLICES,
                                           radius_cdf=radius_cdf)
        else:  # heavy tails (GGX: slopes of infinite variance) by default: per-sector matching
            def match(sx, sy):
                return rank_match_stretched(sx, sy, tan_q, target.alpha_x, target.alpha_y, stretched_sectors)
    else:
        mode = "theta" if loss_ndf.phi_bins == 1 else "polar"
        dist = slope_distribution(target, loss_ndf=loss_ndf, isotropic=mode == "theta",
                                  theta_res_deg=theta_res_deg, phi_sectors_fine=phi_sectors_fine)

        def match(sx, sy):
            return rank_match(sx, sy, dist)

    return mode, match


def project(
    target,
    *,
    strategy: str = "projection",
    resolution: int | tuple[int, int] = _C.resolution,
    x0=None,
    projection_iters: int = _P.projection_iters,
    rtol: float = _P.rtol,
    patience: int = _P.patience,
    correlation_length: float = _P.correlation_length,
    relaxation: float = _P.relaxation,
    theta_res_deg: float = _P.theta_res_deg,
    phi_sectors_fine: int = _P.phi_sectors_fine,
    stretched_sectors: int = _P.stretched_sectors,
    empirical_sectors: int = _P.empirical_sectors,
    lattice_max_levels: float = _P.lattice_max_levels,
    lattice_sweeps: int = _P.lattice_sweeps,
    lattice_anneal_sweeps: int = _P.lattice_anneal_sweeps,
    lattice_t_start: float = _P.lattice_t_start,
    lattice_t_end: float = _P.lattice_t_end,
    boundary: str = _C.boundary,
    dx: float | None = _C.dx,
    dy: float | None = _C.dy,
    theta_bins: int = _C.theta_bins,
    phi_bins: int = _C.phi_bins,
    theta_max: float = _C.theta_max,
    theta_edges=None,
    phi_edges=None,
    tolerance: float = _C.tolerance,
    rng=None,
    callback=None,
    time_budget_s: float | None = _C.time_budget_s,
    record_points: int = _C.record_points,
) -> SynthesisResult:
    """Synthesise by alternating rank matching and least-squares integration.

    Args:
        target: an NDF or a target object (see :func:`ndf2hf.annealing.anneal`).
        projection_iters: maximum projection iterations.
        rtol, patience: stop when the binned loss has improved by less than ``rtol`` (relative)
            for ``patience`` iterations in a row.
        correlation_length: of the Gaussian random starting surface, in cells (surface character:
            the projection keeps the start's rank order, hence its texture); ignored with ``x0``.
        relaxation: ``h <- h + relaxation * (P(h) - h)``; 1 is plain alternating projection.
        empirical_sectors: azimuth runs of :func:`rank_match_empirical`, used when the target has
            its own facets (``target.facet_sample()``, a measured target) and ``phi_bins > 1``;
            with one phi bin the matching is by theta only (facets keep their azimuths).
        lattice_max_levels, lattice_sweeps, lattice_anneal_sweeps, lattice_t_start, lattice_t_end: a
            periodic output at a measured target's spacing is put on the target's height lattice
            when its RMS edge difference is at most ``lattice_max_levels`` quanta
            (:func:`ndf2hf.lattice.snap_to_lattice`; 0: never), annealed, then greedy
            (:class:`~ndf2hf.options.ProjectionOptions`).
        dx, dy: output spacing along x and y. ``dx`` None: the target's own ``dx`` and (``dy`` None)
            ``dy`` for a target with its own facets (a measured one), else 1; ``dy`` None otherwise: ``dx``.
        theta_max: the uniform theta bins (``theta_bins``) cover [0, theta_max] degrees; steeper
            facets count in the last bin. Ignored with ``theta_edges``.
        Other arguments as for :func:`ndf2hf.annealing.anneal`; annealing-only options
        (``iterations``, ``step_size``, ``schedule``) are not options of this solver.

    Returns:
        :class:`~ndf2hf.result.SynthesisResult` whose ``history`` has one record per iteration
        (``temperature`` 0, ``acceptance_rate`` 1) and whose heightfield is the best iterate.
    """
    boundary = check_boundary(boundary)
    dx, dy = resolve_spacing(target, dx, dy)
    n_max = int(projection_iters)
    if n_max < 0:
        raise ValueError(f"projection iterations must be non-negative, got {n_max}")
    if not (0.0 < relaxation <= 2.0):
        raise ValueError(f"relaxation must be in (0, 2], got {relaxation!r}")
    if not (correlation_length > 0 and math.isfinite(correlation_length)):
        raise ValueError(f"correlation_length must be positive, got {correlation_length!r}")
    rng = normalize_rng(rng)
    if theta_edges is None and float(theta_max) != 90.0:
        theta_edges = uniform_edges(theta_bins, phi_bins, theta_max=theta_max)[0]
    loss_ndf = resolve_target(target, theta_bins=theta_bins, phi_bins=phi_bins,
                              theta_edges=theta_edges, phi_edges=phi_edges)
    if x0 is None:
        shape = (int(resolution), int(resolution)) if np.isscalar(resolution) else tuple(int(r) for r in resolution)
        if min(shape) < 2:
            raise ValueError(f"resolution must be at least 2 points per side, got {resolution!r}")
        ax, ay = getattr(target, "alpha_x", 0.5), getattr(target, "alpha_y", 0.5)
        h = starting_surface(shape, rng=rng, correlation_length=correlation_length, dx=dx, alpha_x=ax, alpha_y=ay)
        if dy != dx:
            h = h * (dy / dx) ** 0.5  # any start will do: the rank order is what survives
    else:
        h = check_heightfield(x0, name="starting heightfield").copy()
    shape = h.shape
    mode, match = make_matcher(target, loss_ndf, theta_res_deg=theta_res_deg, phi_sectors_fine=phi_sectors_fine,
                               stretched_sectors=stretched_sectors, empirical_sectors=empirical_sectors)

    lattice_info = {}
    t_start = time.perf_counter()
    loss = _measure_loss(h, loss_ndf, boundary, dx, dy)
    initial = loss
    best, best_h = loss, h.copy()
    its, losses, bests = [0], [loss], [loss]
    status, message = "max_iterations", f"reached {n_max} projection iterations"
    stall = 0
    k = 0
    try:
        while k < n_max:
            if best <= tolerance:
                status, message = "converged", f"loss {best:.6g} <= tolerance {tolerance:g}"
                break
            sx, sy = facet_slopes(h, boundary=boundary, dx=dx, dy=dy)
            mx, my = match(sx, sy)
            u, v = edge_targets(mx, my, shape, boundary, dx, dy)
            hp = integrate(u, v, shape, boundary, mean=float(h.mean()))
            h = hp if relaxation == 1.0 else h + relaxation * (hp - h)
            k += 1
            loss = _measure_loss(h, loss_ndf, boundary, dx, dy)
            stall = stall + 1 if loss > best * (1.0 - rtol) else 0
            if loss < best:
                best, best_h = loss, h.copy()
            its.append(k)
            losses.append(loss)
            bests.append(best)
            elapsed = time.perf_counter() - t_start
            logger.debug("projection %d: mse %.6g", k, loss)
            snap = (lambda b=best_h: {"best_h": b.copy()})
            if callback is not None and callback(CallbackState(k, n_max, loss, best, 0.0, k, elapsed, "projection",
                                                               snapshot=snap)):
                status, message = "callback", f"stopped by callback after {k} projection iterations"
                break
            if stall >= patience:
                status, message = "converged", f"loss stalled (rtol {rtol:g}) after {k} projection iterations"
                break
            if time_budget_s is not None and elapsed >= time_budget_s:
                status, message = "time_budget", f"time budget {time_budget_s:g} s used after {k} iterations"
                break
        lat = (lattice_for(target, max_levels=lattice_max_levels, boundary=boundary, dx=dx, dy=dy)
               if status not in ("callback", "time_budget") else None)
        if lat is not None:
            best_h, lattice_info = snap_to_lattice(
                best_h, lat, sweeps=lattice_sweeps, rng=rng, dx=dx, dy=dy, anneal_sweeps=lattice_anneal_sweeps,
                t_start=lattice_t_start, t_end=lattice_t_end,
                sectors=1 if loss_ndf.phi_bins == 1 else phi_sectors_fine)
            best = _measure_loss(best_h, loss_ndf, boundary, dx, dy)
            its.append(its[-1] + 1)
            losses.append(best)
            bests.append(best)
            message += f"; on the target's height lattice (quantum {lat.q:.6g}, {lattice_info['lattice_moves']} moves)"
    except KeyboardInterrupt:
        status, message = "interrupted", f"interrupted after {k} projection iterations"
    wall = time.perf_counter() - t_start
    n = len(its)
    step = max(1, math.ceil(n / record_points))
    sel = np.unique(np.concatenate([np.arange(0, n, step), [n - 1]]))
    hist = History(np.asarray(its)[sel], np.asarray(losses)[sel], np.asarray(bests)[sel],
                   np.zeros(sel.size), np.ones(sel.size))
    return SynthesisResult(
        heightfield=best_h, initial_loss=float(initial),
        loss=mse(measure_ndf(best_h, theta_edges=loss_ndf.theta_edges, phi_edges=loss_ndf.phi_edges,
                             boundary=boundary, dx=dx, dy=dy), loss_ndf),
        n_iters=k, n_accepted=k, history=hist, message=message, success=status != "interrupted",
        status=status, wall_time_s=wall, strategy=strategy,
        info={"matching": mode, "dx": dx, "dy": dy, **lattice_info},
    )


__all__ = ["project", "make_matcher", "rank_match", "rank_match_stretched", "SlicedStretchedMatcher",
           "projected_quantile_table", "rank_match_empirical", "EmpiricalSlopes",
           "edge_targets", "integrate", "fast_ndf", "slope_distribution", "SlopeDistribution"]
