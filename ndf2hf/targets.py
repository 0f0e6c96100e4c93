"""Target NDFs: measured heightfields, analytic microfacet distributions, tabulated tables.

File reading and writing live in :mod:`ndf2hf.io` (``load_heightfield``, ``save_heightfield_png``
and ``HEIGHTFIELD_SUFFIXES`` are re-exported here so existing imports keep working).

A *target* is any object with

- ``name: str`` (the kind, e.g. ``"beckmann"``),
- ``params() -> dict``, a JSON-serialisable description, and
- ``ndf(theta_edges, phi_edges) -> NDF``, the relative frequencies of true facet area in exactly
  those bins (edges in degrees, theta covering [0, 90] and phi [0, 360]).

Kinds (:data:`TARGETS`, built from config-like parameters by :func:`make_target`):

- :class:`HeightfieldTarget`: the NDF measured on a heightfield (from a ``.npy`` or ``.png`` file,
  or made by a generator of :mod:`ndf2hf.surfaces`).
- :class:`BeckmannTarget` and :class:`GGXTarget` (Trowbridge-Reitz): analytic ``D(m)`` with
  roughness ``alpha`` along x (columns) and ``alpha_y`` along y (rows), binned by Gauss-Legendre
  quadrature over every bin.
- :class:`TabulatedTarget`: a table read from the contract's CSV columns.
- :class:`MeasuredTarget`: the NDF of a measured instrument topography (``dx``, ``dy``, unit and
  missing points from the file), with its own facets for solvers (:meth:`MeasuredTarget.facet_sample`).

Sign convention: ``phi_m`` is the azimuth ``atan2(m_y, m_x)`` of the normal ``m``. A facet of slopes
``(s_x, s_y)`` has ``m`` proportional to ``(-s_x, -s_y, 1)``, so ``tan(theta_m) cos(phi_m) = -s_x``
and ``tan(theta_m) sin(phi_m) = -s_y``; ``D`` depends on ``phi_m`` only through ``cos^2`` and
``sin^2``, so a surface whose x-slopes spread by ``alpha / sqrt(2)`` and y-slopes by
``alpha_y / sqrt(2)`` (Gaussian) has the Beckmann NDF of roughness ``(alpha, alpha_y)``.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Protocol, runtime_checkable

import numpy as np

from .geometry import check_boundary, check_dx, check_dy, check_heightfield, facets
from .io import HEIGHTFIELD_SUFFIXES, load_heightfield, save_heightfield_png  # re-exported (moved to io)
from .ndf import NDF, PHI_RANGE, THETA_RANGE, check_edges, check_theta_edges, histogram, measure_ndf, uniform_edges
from .surfaces import GENERATORS, _check_positive, generate_heightfield, generator_params

logger = logging.getLogger(__name__)

__all__ = [
    "HEIGHTFIELD_SUFFIXES",
    "TARGETS",
    "BeckmannTarget",
    "FacetSample",
    "GGXTarget",
    "HeightfieldTarget",
    "MeasuredTarget",
    "MicrofacetTarget",
    "TabulatedTarget",
    "Target",
    "load_heightfield",
    "make_target",
    "save_heightfield_png",
]



def binned_once(method):
    """Decorate a target's ``ndf(theta_edges, phi_edges)``: each binning is computed once per target
    object and reused (a job bins its target for the loss, the solver, the held-out metrics and the
    artifacts; analytic targets integrate per bin). Keyed by the edges' values; at most 16 kept."""
    import functools

    @functools.wraps(method)
    def ndf(self, theta_edges, phi_edges) -> NDF:
        te = np.ascontiguousarray(theta_edges, dtype=np.float64)
        pe = np.ascontiguousarray(phi_edges, dtype=np.float64)
        key = (te.tobytes(), pe.tobytes())
        cache = self.__dict__.setdefault("_binned", {})
        if key not in cache:
            if len(cache) >= 16:
                cache.pop(next(iter(cache)))
            cache[key] = method(self, te, pe)
        return cache[key]

    return ndf


@runtime_checkable
class Target(Protocol):
    """What every target provides: its capabilities are methods, so the solvers and analyses ask
    the target instead of testing its type.

    - ``ndf(theta_edges, phi_edges)``: the binned NDF (each binning computed once, :func:`binned_once`);
    - ``slope_family()``: what projection matches facets against: ``"empirical"`` (the target's own
      facets, ``facet_sample()``), ``"stretched"`` (an analytic anisotropic lobe, ``alpha_x``,
      ``alpha_y`` and ``unit_roughness()``) or ``"binned"`` (a fine binning of ``ndf``);
    - ``smith_g1(theta_i, phi_i)``: Smith's masking ``G1`` of the target's NDF (closed form,
      exact from facets, or numerical);
    - ``bsdf()``: the Mitsuba BSDF (a plain ``load_dict`` dict) that renders this NDF, or None.
    """

    name: str

    def params(self) -> dict:  # pragma: no cover - protocol
        ...

    def ndf(self, theta_edges, phi_edges) -> NDF:  # pragma: no cover - protocol
        ...

    def slope_family(self) -> str:  # pragma: no cover - protocol
        ...

    def smith_g1(self, theta_i, phi_i) -> np.ndarray:  # pragma: no cover - protocol
        ...

    def bsdf(self) -> dict | None:  # pragma: no cover - protocol
        ...


def _check_edges_pair(theta_edges, phi_edges) -> tuple[np.ndarray, np.ndarray]:
    return (
        check_theta_edges(theta_edges),
        check_edges(phi_edges, name="phi_edges", span=PHI_RANGE),
    )


# --- heightfield target -------------------------------------------------------------------------
class HeightfieldTarget:
    """The NDF measured on a given heightfield.

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``, shape ``(ny, nx)``, validated by
        :func:`ndf2hf.geometry.check_heightfield`.
    boundary : {"open", "periodic"}
        Triangulation used when measuring.
    dx : float
        Grid spacing.
    source : str
        Where the heightfield came from (a path, ``"array"``, ``"generator:gaussian"``).
    info : dict, optional
        Extra JSON-serialisable entries for :meth:`params` (e.g. generator settings).

    Attributes
    ----------
    heightfield : numpy.ndarray
        Read-only float64 copy of ``h``, shape ``(ny, nx)``.
    """

    name = "heightfield"

    def __init__(self, h, *, boundary: str = "open", dx: float = 1.0, source: str = "array", info=None):
        a = np.array(check_heightfield(h), dtype=np.float64, copy=True)
        a.setflags(write=False)
        self.heightfield = a
        self.boundary = check_boundary(boundary)
        self.dx = check_dx(dx)
        self.source = str(source)
        self.info = dict(info or {})

    @classmethod
    def from_file(
        cls, path, *, height_scale: float = 1.0, boundary: str = "open", dx: float = 1.0
    ) -> HeightfieldTarget:
        """Load ``path`` (``.npy`` or ``.png``, see :func:`load_heightfield`) and multiply the
        heights by ``height_scale`` (positive; a PNG's heights are in [0, 1] before scaling)."""
        height_scale = _check_positive("height_scale", height_scale)
        h = load_heightfield(path) * height_scale
        info = {"height_scale": height_scale} if height_scale != 1.0 else {}
        return cls(h, boundary=boundary, dx=dx, source=os.fspath(path), info=info)

    @property
    def shape(self) -> tuple[int, int]:
        return self.heightfield.shape

    def params(self) -> dict:
        """``kind``, ``source``, ``shape``, ``boundary``, ``dx`` and any ``info`` entries."""
        return {
            "kind": self.name,
            "source": self.source,
            "shape": [int(n) for n in self.shape],
            "boundary": self.boundary,
            "dx": self.dx,
            **self.info,
        }


    def slope_family(self) -> str:
        return "binned"

    def smith_g1(self, theta_i, phi_i) -> np.ndarray:
        """Exactly from the facets (the fine-bin limit of its NDF)."""
        from .masking import smith_g1_heightfield

        return smith_g1_heightfield(self.heightfield, theta_i, phi_i, dx=self.dx, boundary=self.boundary)

    def bsdf(self) -> dict | None:
        return None

    @binned_once
    def ndf(self, theta_edges, phi_edges) -> NDF:
        """The area-weighted NDF of the heightfield in the given bins (degrees), shape ``(T, P)``."""
        te, pe = _check_edges_pair(theta_edges, phi_edges)
        return measure_ndf(self.heightfield, theta_edges=te, phi_edges=pe, boundary=self.boundary, dx=self.dx)

    def __repr__(self) -> str:
        return f"HeightfieldTarget(shape={self.shape}, boundary={self.boundary!r}, source={self.source!r})"


# --- measured topography target ----------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FacetSample:
    """A target's own facets, for solvers that match its facet distribution (not only its bins).

    Attributes:
        s_x, s_y: slopes ``dh/dx``, ``dh/dy`` of every facet, shape ``(N,)``.
        weight: projected area of every facet, shape ``(N,)`` (a grid facet covers ``dx dy / 2``).
            Weighted by projected area, the facets' slope distribution is the target's
            ``D(m) cos(theta_m)``: a synthesized grid, whose facets all cover the same projected
            area, matches the target's true-area NDF when its slopes follow this distribution.
    """

    s_x: np.ndarray
    s_y: np.ndarray
    weight: np.ndarray


class MeasuredTarget:
    """The NDF of a measured topography: the area-weighted histogram of its valid facets.

    Facets follow the contract's geometry with spacings ``dx`` (along x) and ``dy`` (along y), open
    boundary; a facet with a missing (NaN) vertex is dropped. Build one from a file with
    :meth:`from_file` (any 2-D topography SurfaceTopography reads) or from an array.

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``, shape ``(ny, nx)``; NaN marks missing points.
    dx, dy : float
        Spacing along x (columns) and y (rows, default ``dx``), in ``unit``.
    unit : str
        Length unit of the spacings and the heights (``""`` when unknown).
    detrend : {"plane", "none", "curvature"}
        Removed from the heights before anything is measured (see :func:`ndf2hf.statistics.detrend`).
    source : str
        Where the heights came from.

    Attributes
    ----------
    heightfield : numpy.ndarray
        The detrended heights, read-only, NaN where missing.
    dx, dy, unit, detrend, source, boundary (always ``"open"``), n_missing
    """

    name = "measured"
    boundary = "open"

    def __init__(self, h, *, dx: float, dy: float | None = None, unit: str = "", detrend: str = "plane",
                 source: str = "array"):
        from .statistics import detrend as _detrend

        a = _detrend(check_heightfield(h, name=f"measured heights ({source})", allow_missing=True), detrend)
        a.setflags(write=False)
        self.heightfield = a
        self.dx = check_dx(dx)
        self.dy = check_dy(dy, self.dx)
        self.unit = str(unit)
        self.detrend = detrend
        self.source = str(source)
        try:
            self._facets = facets(a, boundary="open", dx=self.dx, dy=self.dy, allow_missing=True)
        except ValueError as e:
            raise ValueError(f"measured target {self.source}: {e}") from None

    @classmethod
    def from_file(cls, path, *, detrend: str = "plane") -> MeasuredTarget:
        """Read ``path`` with :func:`ndf2hf.io.read_topography` (spacings and unit from the file)."""
        from .io import read_topography

        t = read_topography(path)
        return cls(t.heights, dx=t.dx, dy=t.dy, unit=t.unit, detrend=detrend, source=t.source)

    @property
    def shape(self) -> tuple[int, int]:
        return self.heightfield.shape

    @property
    def n_missing(self) -> int:
        return int(np.isnan(self.heightfield).sum())

    @property
    def valid(self) -> np.ndarray:
        """Boolean mask of the valid points, shape ``(ny, nx)``."""
        return np.isfinite(self.heightfield)

    @property
    def facets(self):
        """The valid facets (:class:`ndf2hf.geometry.Facets`, open boundary)."""
        return self._facets

    def theta_quantile(self, q: float = 0.99, *, round_to: float = 0.1) -> float:
        """The ``q`` quantile of the valid facets' ``theta_m`` (degrees; by projected area, i.e. by
        count), rounded up to a multiple of ``round_to``: a ``theta_max`` that spends the theta bins
        on the slopes the measurement has (very smooth files have all their facets below 1 degree)."""
        if not (0.0 < float(q) <= 1.0):
            raise ValueError(f"theta quantile must be in (0, 1], got {q!r}")
        t = float(np.quantile(self._facets.theta_m, float(q)))
        return float(min(90.0, max(round_to, np.ceil(t / round_to) * round_to)))

    def facet_sample(self) -> FacetSample:
        """The valid facets' slopes and projected areas (see :class:`FacetSample`)."""
        f = self._facets
        return FacetSample(f.s_x, f.s_y, np.full(f.s_x.size, 0.5 * self.dx * self.dy))

    def params(self) -> dict:
        """``kind``, ``source``, ``shape``, ``dx``, ``dy``, ``unit``, ``detrend``, ``n_missing``."""
        return {
            "kind": self.name,
            "source": self.source,
            "shape": [int(n) for n in self.shape],
            "dx": self.dx,
            "dy": self.dy,
            "unit": self.unit,
            "detrend": self.detrend,
            "n_missing": self.n_missing,
        }


    def slope_family(self) -> str:
        return "empirical"  # projection matches the measured facets themselves (facet_sample)

    def smith_g1(self, theta_i, phi_i) -> np.ndarray:
        """Numerically, from a fine binning of the measured NDF (the surface is open and may
        have missing points, so its facets do not tile)."""
        from .masking import FINE_BINS, smith_g1_numerical

        return smith_g1_numerical(self.ndf(*uniform_edges(*FINE_BINS)), theta_i, phi_i)

    def bsdf(self) -> dict | None:
        return None

    @binned_once
    def ndf(self, theta_edges, phi_edges) -> NDF:
        """The true-area histogram of the valid facets in the given bins (degrees), shape ``(T, P)``;
        facets steeper than the last theta edge count in the last bin."""
        te, pe = _check_edges_pair(theta_edges, phi_edges)
        f = self._facets
        return NDF(te, pe, histogram(f.theta_m, f.phi_m, f.area, te, pe))

    def __repr__(self) -> str:
        return (f"MeasuredTarget(shape={self.shape}, dx={self.dx!r}, dy={self.dy!r}, unit={self.unit!r}, "
                f"source={self.source!r})")


# --- analytic microfacet distributions ----------------------------------------------------------
_GL_ORDER = 20
_GL_X, _GL_W = np.polynomial.legendre.leggauss(_GL_ORDER)
_THETA_CHUNK = 2048  # theta nodes per block in the anisotropic double sum


def _composite_rule(edges: np.ndarray, breaks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Composite Gauss-Legendre nodes over ``[edges[0], edges[-1]]``, split at every edge and break.

    Returns ``(nodes, weights, starts)``: nodes and weights of shape ``(N,)``, sorted, and
    ``starts`` of shape ``(len(edges) - 1,)``, the index of each bin's first node (for
    :func:`numpy.add.reduceat`).
    """
    inner = breaks[(breaks > edges[0]) & (breaks < edges[-1])]
    b = np.union1d(edges, inner)
    a, c = b[:-1], b[1:]
    half = 0.5 * (c - a)
    mid = 0.5 * (c + a)
    nodes = (mid[:, None] + half[:, None] * _GL_X[None, :]).ravel()
    weights = (half[:, None] * _GL_W[None, :]).ravel()
    interval_bin = np.searchsorted(edges, a, side="right") - 1
    starts = np.searchsorted(interval_bin, np.arange(edges.size - 1), side="left") * _GL_ORDER
    return nodes, weights, starts


class MicrofacetTarget:
    """Base of the analytic targets: roughness ``alpha`` along x (columns), ``alpha_y`` along y (rows).

    Subclasses define :meth:`_d_of` (``D`` as a function of ``theta_m`` and
    ``A = cos^2(phi_m) / alpha_x^2 + sin^2(phi_m) / alpha_y^2``). ``D(m)`` is normalised so that the
    integral of ``D(m) cos(theta_m)`` over the hemisphere is 1 (projected area), so the integral of
    ``D(m)`` alone is the ratio of true to projected surface area (:meth:`area_ratio`).

    Parameters
    ----------
    alpha : float
        Roughness along x, positive and finite.
    alpha_y : float or None
        Roughness along y, positive and finite; defaults to ``alpha``.
    """

    name = "microfacet"
    label = "microfacet"

    def __init__(self, alpha: float, alpha_y: float | None = None):
        self.alpha_x = _check_positive("alpha", alpha)
        self.alpha_y = self.alpha_x if alpha_y is None else _check_positive("alpha_y", alpha_y)

    @property
    def alpha(self) -> float:
        """Roughness along x (same as ``alpha_x``)."""
        return self.alpha_x

    @property
    def isotropic(self) -> bool:
        return self.alpha_x == self.alpha_y

    def params(self) -> dict:
        """``{"kind": name, "alpha": alpha_x, "alpha_y": alpha_y}``."""
        return {"kind": self.name, "alpha": self.alpha_x, "alpha_y": self.alpha_y}


    def slope_family(self) -> str:
        return "stretched"  # an analytic lobe: matched in slope space stretched by (alpha_x, alpha_y)

    def unit_roughness(self) -> "MicrofacetTarget":
        """The same lobe with ``alpha = 1`` (the stretched matching's reference)."""
        return type(self)(1.0)

    def smith_g1(self, theta_i, phi_i) -> np.ndarray:
        """Numerically from ``D`` (subclasses with a closed form override this)."""
        from .masking import smith_g1_numerical

        return smith_g1_numerical(self.D, theta_i, phi_i)

    def bsdf(self) -> dict | None:
        """Mitsuba's ``roughconductor`` with this distribution, ``alpha_u`` along x, ``alpha_v`` along y
        (None when Mitsuba has no such distribution)."""
        if self.name not in ("beckmann", "ggx"):
            return None
        return {"type": "roughconductor", "material": "none", "distribution": self.name,
                "alpha_u": float(self.alpha_x), "alpha_v": float(self.alpha_y), "sample_visible": True}

    def __repr__(self) -> str:
        return f"{type(self).__name__}(alpha={self.alpha_x!r}, alpha_y={self.alpha_y!r})"

    # -- the density --
    def _d_of(self, theta: np.ndarray, a: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def D(self, theta_m, phi_m=0.0) -> np.ndarray:
        """The density ``D(m)`` per steradian at ``theta_m``, ``phi_m`` (radians, broadcasting).

        Zero for ``theta_m`` outside ``[0, pi/2]`` (below the horizon).

        Parameters
        ----------
        theta_m : array_like
            Polar angle of the normal, radians.
        phi_m : array_like
            Azimuth ``atan2(m_y, m_x)`` of the normal, radians (ignored when isotropic).

        Returns
        -------
        numpy.ndarray
            ``D``, the broadcast shape of the inputs.
        """
        theta = np.asarray(theta_m, dtype=np.float64)
        phi = np.asarray(phi_m, dtype=np.float64)
        a = np.cos(phi) ** 2 / self.alpha_x**2 + np.sin(phi) ** 2 / self.alpha_y**2
        theta, a = np.broadcast_arrays(theta, a)
        inside = (theta >= 0.0) & (theta <= 0.5 * np.pi)
        t = np.where(inside, theta, 0.0)
        with np.errstate(over="ignore", under="ignore", invalid="ignore"):
            d = self._d_of(t, a)
        return np.where(inside, d, 0.0)

    # -- binning --
    def _theta_breaks(self) -> np.ndarray:
        """Quadrature breakpoints in theta (radians): tan(theta) = alpha 2^k for both alphas, and 5 deg."""
        k = 2.0 ** np.arange(-6, 24)
        tb = np.concatenate([np.arctan(self.alpha_x * k), np.arctan(self.alpha_y * k)])
        return np.concatenate([tb, np.radians(np.arange(5.0, 90.0, 5.0))])

    def _bin_integrals(self, theta_edges, phi_edges) -> np.ndarray:
        """Integral of ``D(m)`` over every bin (steradian-weighted), shape ``(T, P)``, not normalised."""
        te, pe = _check_edges_pair(theta_edges, phi_edges)
        tr = np.radians(te)
        tr[-1] = 0.5 * np.pi
        th, wth, th_starts = _composite_rule(tr, self._theta_breaks())
        wth = wth * np.sin(th)
        if self.isotropic:
            f = self._d_of(th, np.full_like(th, 1.0 / self.alpha_x**2))
            per_theta = np.add.reduceat(wth * f, th_starts)
            return np.outer(per_theta, np.radians(np.diff(pe)))
        # Anisotropic: integrate phi in the stretched azimuth psi, tan(phi) = (alpha_y/alpha_x) tan(psi),
        # where A(phi) = 1 / R(psi), R = alpha_x^2 cos^2 psi + alpha_y^2 sin^2 psi and
        # dphi = alpha_x alpha_y / R dpsi; the integrand is smooth in psi.
        ax, ay = self.alpha_x, self.alpha_y
        pr = np.radians(pe)
        psi_edges = np.mod(np.arctan2(ax * np.sin(pr), ay * np.cos(pr)), 2.0 * np.pi)
        psi_edges[0], psi_edges[-1] = 0.0, 2.0 * np.pi
        psi_edges = np.maximum.accumulate(psi_edges)
        if np.any(np.diff(psi_edges) <= 0):  # edges closer than rounding after the stretch
            psi_edges = _spread_duplicates(psi_edges)
        psi, wpsi, psi_starts = _composite_rule(psi_edges, np.radians(np.arange(15.0, 360.0, 15.0)))
        r = ax**2 * np.cos(psi) ** 2 + ay**2 * np.sin(psi) ** 2
        a = 1.0 / r
        wpsi = wpsi * ax * ay / r
        out_theta = np.empty((th.size, pe.size - 1))
        with np.errstate(over="ignore", under="ignore"):
            for s in range(0, th.size, _THETA_CHUNK):
                block = th[s : s + _THETA_CHUNK]
                f = self._d_of(block[:, None], a[None, :])
                out_theta[s : s + _THETA_CHUNK] = np.add.reduceat(f * wpsi[None, :], psi_starts, axis=1)
        return np.add.reduceat(out_theta * wth[:, None], th_starts, axis=0)

    @binned_once
    def ndf(self, theta_edges, phi_edges) -> NDF:
        """Relative frequency of true facet area in every bin (edges in degrees), shape ``(T, P)``.

        Each bin holds the integral of ``D(m) d omega`` (``d omega = sin(theta) d theta d phi``)
        over it, by composite Gauss-Legendre quadrature (20 nodes per piece; pieces split at the
        bin edges, at ``tan(theta) = alpha 2^k`` and every 5 degrees in theta, and every 15 degrees
        of the stretched azimuth in phi; the phi integral is exact when isotropic), divided by the
        hemisphere total. Accurate to about 1e-12 for any edges.
        """
        te, pe = _check_edges_pair(theta_edges, phi_edges)
        return NDF(te, pe, self._bin_integrals(te, pe))

    def area_ratio(self) -> float:
        """The integral of ``D(m)`` over the hemisphere: true surface area per unit projected area."""
        return float(self._bin_integrals(np.array(THETA_RANGE), np.array(PHI_RANGE))[0, 0])

    def theta_cdf(self, theta_deg) -> np.ndarray:
        """Marginal CDF of ``theta_m`` (degrees) in true-area weighting, same shape as ``theta_deg``."""
        x = np.asarray(theta_deg, dtype=np.float64)
        if np.any(np.isnan(x)):
            raise ValueError("theta_cdf: theta_deg contains NaN")
        inner = np.unique(x[(x > 0.0) & (x < 90.0)])
        edges = np.concatenate([[0.0], inner, [90.0]])
        per_bin = self._bin_integrals(edges, np.array(PHI_RANGE))[:, 0]
        cdf = np.concatenate([[0.0], np.cumsum(per_bin)])
        cdf /= cdf[-1]
        out = np.interp(x, edges, cdf)  # exact at the edges, which are the requested values
        return np.where(x <= 0.0, 0.0, np.where(x >= 90.0, 1.0, out))


def _spread_duplicates(e: np.ndarray) -> np.ndarray:
    """Make a non-decreasing edge array strictly increasing by nudging repeats by one ulp."""
    e = e.copy()
    for i in range(1, e.size):
        if e[i] <= e[i - 1]:
            e[i] = np.nextafter(e[i - 1], np.inf)
    return e


class BeckmannTarget(MicrofacetTarget):
    """Beckmann NDF with roughness ``alpha`` along x (columns) and ``alpha_y`` along y (rows).

    ``D(m) = exp(-tan^2(theta_m) A) / (pi alpha_x alpha_y cos^4(theta_m))`` with
    ``A = cos^2(phi_m) / alpha_x^2 + sin^2(phi_m) / alpha_y^2``: the NDF of a surface whose slopes
    are Gaussian with per-axis standard deviations ``alpha_x / sqrt(2)`` and ``alpha_y / sqrt(2)``.
    """

    name = "beckmann"
    label = "Beckmann"

    def smith_g1(self, theta_i, phi_i) -> np.ndarray:
        """The closed form (Walter et al. 2007; Heitz 2014)."""
        from .masking import smith_g1_beckmann

        return smith_g1_beckmann(theta_i, phi_i, self.alpha_x, self.alpha_y)

    def _d_of(self, theta, a):
        c = np.cos(theta)
        c2 = c * c
        tan2 = np.sin(theta) ** 2 / np.where(c2 > 0, c2, np.inf)
        d = np.exp(-tan2 * a) / (np.pi * self.alpha_x * self.alpha_y * np.where(c2 > 0, c2 * c2, np.inf))
        return np.where(c2 > 0, d, 0.0)


class GGXTarget(MicrofacetTarget):
    """GGX (Trowbridge-Reitz) NDF with roughness ``alpha`` along x and ``alpha_y`` along y.

    ``D(m) = 1 / (pi alpha_x alpha_y cos^4(theta_m) (1 + tan^2(theta_m) A)^2)``, evaluated as
    ``1 / (pi alpha_x alpha_y (cos^2 theta_m + sin^2 theta_m A)^2)``, with ``A`` as for Beckmann.
    """

    name = "ggx"
    label = "GGX"

    def smith_g1(self, theta_i, phi_i) -> np.ndarray:
        """The closed form (Walter et al. 2007; Heitz 2014)."""
        from .masking import smith_g1_ggx

        return smith_g1_ggx(theta_i, phi_i, self.alpha_x, self.alpha_y)

    def _d_of(self, theta, a):
        q = np.cos(theta) ** 2 + np.sin(theta) ** 2 * a
        return 1.0 / (np.pi * self.alpha_x * self.alpha_y * q * q)


# --- tabulated ----------------------------------------------------------------------------------
class TabulatedTarget:
    """A fixed, tabulated NDF.

    Parameters
    ----------
    ndf : NDF
        The table.
    source : str
        Where it came from (a path or ``"table"``).
    """

    name = "tabulated"

    def __init__(self, ndf: NDF, *, source: str = "table"):
        if not isinstance(ndf, NDF):
            raise ValueError(f"TabulatedTarget needs an NDF, got {type(ndf).__name__}")
        self.table = ndf
        self.source = str(source)

    @classmethod
    def from_csv(cls, path) -> TabulatedTarget:
        """Read the contract's CSV columns (see :meth:`ndf2hf.ndf.NDF.from_csv`)."""
        return cls(NDF.from_csv(path), source=os.fspath(path))

    def params(self) -> dict:
        return {
            "kind": self.name,
            "source": self.source,
            "theta_bins": self.table.theta_bins,
            "phi_bins": self.table.phi_bins,
            "theta_edges": [float(v) for v in self.table.theta_edges],
            "phi_edges": [float(v) for v in self.table.phi_edges],
        }


    def slope_family(self) -> str:
        return "binned"

    def smith_g1(self, theta_i, phi_i) -> np.ndarray:
        """Numerically, from the table's density."""
        from .masking import smith_g1_numerical

        return smith_g1_numerical(self.table, theta_i, phi_i)

    def bsdf(self) -> dict | None:
        return None

    @binned_once
    def ndf(self, theta_edges, phi_edges) -> NDF:
        """The table itself if the edges match, a rebinned table if they are a subset of its edges."""
        te, pe = _check_edges_pair(theta_edges, phi_edges)
        t = self.table
        if (
            te.size == t.theta_edges.size
            and pe.size == t.phi_edges.size
            and np.allclose(te, t.theta_edges, rtol=0.0, atol=1e-9)
            and np.allclose(pe, t.phi_edges, rtol=0.0, atol=1e-9)
        ):
            if np.array_equal(te, t.theta_edges) and np.array_equal(pe, t.phi_edges):
                return t
            # equal within 1e-9: carry the requested edges, so NDF.same_bins holds exactly
            return NDF(te, pe, t.values)
        try:
            return t.rebin(te, pe)
        except ValueError:
            raise ValueError(
                f"tabulated target {self.source} has theta edges {_fmt_edges(t.theta_edges)} and phi "
                f"edges {_fmt_edges(t.phi_edges)}; it supports only those bins or coarser ones whose "
                f"edges are a subset of them, not theta edges {_fmt_edges(te)} with phi edges "
                f"{_fmt_edges(pe)}"
            ) from None

    def __repr__(self) -> str:
        return f"TabulatedTarget(shape={self.table.shape}, source={self.source!r})"


def _fmt_edges(e: np.ndarray) -> str:
    vals = [f"{v:g}" for v in e]
    if len(vals) > 12:
        vals = vals[:5] + ["..."] + vals[-5:]
    return "[" + ", ".join(vals) + "]"


# --- registry -----------------------------------------------------------------------------------
#: Target kind -> class.
TARGETS = {
    "heightfield": HeightfieldTarget,
    "measured": MeasuredTarget,
    "beckmann": BeckmannTarget,
    "ggx": GGXTarget,
    "tabulated": TabulatedTarget,
}


def _reject_unknown(kind: str, params: dict, allowed) -> None:
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValueError(
            f"unknown parameter(s) {unknown} for target {kind!r}; allowed: {sorted(allowed)}"
        )


def _require(kind: str, params: dict, key: str, what: str) -> None:
    if key not in params:
        raise ValueError(f"target {kind!r} needs parameter {key!r} ({what})")


def _json_resolution(resolution):
    if isinstance(resolution, (Integral, np.integer)) and not isinstance(resolution, bool):
        return int(resolution)
    try:
        return [int(n) for n in resolution]
    except (TypeError, ValueError):
        return resolution  # rejected by the generator with a message naming resolution


def _make_heightfield(params: dict) -> HeightfieldTarget:
    kind = "heightfield"
    common = {"boundary", "dx"}
    if "path" in params and "generator" in params:
        raise ValueError(f"target {kind!r}: give either 'path' or 'generator', not both")
    boundary = params.get("boundary", "open")
    dx = params.get("dx", 1.0)
    if "path" in params:
        _reject_unknown(kind, params, common | {"path", "height_scale"})
        return HeightfieldTarget.from_file(
            params["path"], height_scale=params.get("height_scale", 1.0), boundary=boundary, dx=dx
        )
    if "generator" not in params:
        raise ValueError(
            f"target {kind!r} needs parameter 'path' (a {' or '.join(HEIGHTFIELD_SUFFIXES)} file) or "
            f"'generator' (one of {sorted(GENERATORS)})"
        )
    gen = params["generator"]
    if gen not in GENERATORS:
        raise ValueError(f"target {kind!r}: unknown generator {gen!r}; choose one of {sorted(GENERATORS)}")
    gen_allowed = generator_params(gen)
    _reject_unknown(kind, params, common | {"generator", "resolution", "seed"} | set(gen_allowed))
    _require(kind, params, "resolution", "points per side, or (ny, nx)")
    seed = params.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, (Integral, np.integer)) or seed < 0:
        raise ValueError(f"target {kind!r}: seed must be a non-negative integer, got {seed!r}")
    gen_params = {k: params[k] for k in gen_allowed if k in params}
    h = generate_heightfield(gen, params["resolution"], rng=int(seed), **gen_params)
    info = {
        "generator": gen,
        "resolution": _json_resolution(params["resolution"]),
        "seed": int(seed),
        **{k: (float(v) if isinstance(v, (Real, np.number)) else v) for k, v in gen_params.items() if k != "dx"},
    }
    return HeightfieldTarget(h, boundary=boundary, dx=dx, source=f"generator:{gen}", info=info)


def _make_microfacet(cls):
    def build(params: dict) -> MicrofacetTarget:
        _reject_unknown(cls.name, params, {"alpha", "alpha_y"})
        _require(cls.name, params, "alpha", "roughness along x")
        return cls(params["alpha"], params.get("alpha_y"))

    return build


def _make_tabulated(params: dict) -> TabulatedTarget:
    _reject_unknown("tabulated", params, {"path"})
    _require("tabulated", params, "path", "a CSV file with the contract's NDF columns")
    return TabulatedTarget.from_csv(params["path"])


def _make_measured(params: dict) -> MeasuredTarget:
    _reject_unknown("measured", params, {"path", "detrend"})
    _require("measured", params, "path", "a topography file SurfaceTopography reads")
    return MeasuredTarget.from_file(params["path"], detrend=params.get("detrend", "plane"))


_BUILDERS = {
    "heightfield": _make_heightfield,
    "measured": _make_measured,
    "beckmann": _make_microfacet(BeckmannTarget),
    "ggx": _make_microfacet(GGXTarget),
    "tabulated": _make_tabulated,
}


def make_target(kind: str, **params):
    """Build a target from config-style parameters.

    Parameters whose value is None count as not given (so a config may list optional keys).

    Parameters
    ----------
    kind : str
        One of :data:`TARGETS`.
    **params
        ``heightfield``: ``path`` (a ``.npy`` or ``.png`` file) and optional ``height_scale``, *or*
        ``generator`` (a :data:`ndf2hf.surfaces.GENERATORS` name), ``resolution``, ``seed``
        (default 0) and that generator's parameters; plus ``boundary`` (default ``"open"``) and
        ``dx`` (default 1; also passed to a generator that takes ``dx``).
        ``measured``: ``path`` (any 2-D topography SurfaceTopography reads) and ``detrend``
        (``plane``, default, ``none`` or ``curvature``).
        ``beckmann`` / ``ggx``: ``alpha`` and optional ``alpha_y``.
        ``tabulated``: ``path`` (a CSV file).

    Returns
    -------
    Target

    Raises
    ------
    ValueError
        Unknown kind (listing the choices), unknown or missing parameters (naming them), invalid
        values or unreadable files (naming the key or file).
    """
    if kind not in _BUILDERS:
        raise ValueError(f"unknown target {kind!r}; choose one of {sorted(TARGETS)}")
    params = {k: v for k, v in params.items() if v is not None}
    return _BUILDERS[kind](params)
