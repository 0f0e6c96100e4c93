"""Binned normal distribution functions: the :class:`NDF` container and :func:`measure_ndf`.

An NDF here is a histogram over ``theta_m`` (degrees, bins covering [0, theta_max], theta_max <= 90,
default 90) times ``phi_m`` (degrees, bins covering [0, 360)) of the *true* facet area, stored as
relative frequencies that sum to 1 (shape ``(theta_bins, phi_bins)``). A value on a bin edge falls
into the bin above it, and the last edge belongs to the last bin, exactly as :func:`numpy.histogram`.
Facets steeper than the last theta edge (``theta_max``) count in the last bin, so the last bin
physically holds ``[theta_edges[-2], 90]`` and values still sum to 1.

:meth:`NDF.density` converts to the density ``D(m)`` (per steradian), normalised so that the integral
of ``D(m) cos(theta_m)`` over the hemisphere is 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import facets

CSV_COLUMNS = ("theta_lo_deg", "theta_hi_deg", "phi_lo_deg", "phi_hi_deg", "value")
THETA_RANGE = (0.0, 90.0)
PHI_RANGE = (0.0, 360.0)


def check_theta_max(theta_max) -> float:
    """``theta_max`` (degrees) as a float in (0, 90], else ``ValueError`` naming ``ndf.theta_max``."""
    try:
        t = float(theta_max)
    except (TypeError, ValueError):
        raise ValueError(f"ndf.theta_max must be a number of degrees in (0, 90], got {theta_max!r}") from None
    if isinstance(theta_max, bool) or not (0.0 < t <= THETA_RANGE[1]):
        raise ValueError(f"ndf.theta_max must be a number of degrees in (0, 90], got {theta_max!r}")
    return t


def uniform_edges(theta_bins: int = 9, phi_bins: int = 1, *, theta_max: float = 90.0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Uniform edges: ``theta_bins`` over [0, theta_max] and ``phi_bins`` over [0, 360] degrees."""
    for name, n in (("theta_bins", theta_bins), ("phi_bins", phi_bins)):
        if isinstance(n, bool) or int(n) != n or n < 1:
            raise ValueError(f"{name} must be a positive integer, got {n!r}")
    theta_max = check_theta_max(theta_max)
    return (np.linspace(THETA_RANGE[0], theta_max, int(theta_bins) + 1),
            np.linspace(*PHI_RANGE, int(phi_bins) + 1))


def extended_theta_edges(theta_edges: np.ndarray) -> np.ndarray:
    """``theta_edges`` with the last edge moved to 90: the bins facets are counted in (facets
    steeper than ``theta_max`` count in the last bin)."""
    e = np.array(theta_edges, dtype=np.float64)
    e[-1] = THETA_RANGE[1]
    return e


def check_edges(edges, *, name: str, span: tuple[float, float], open_end: bool = False) -> np.ndarray:
    """Validate bin edges: 1-D, finite, strictly increasing, from ``span[0]`` to ``span[1]``.

    With ``open_end`` the last edge may be anywhere in ``(span[0], span[1]]`` (theta edges ending at
    ``theta_max``); it is snapped to ``span[1]`` when within 1e-9 of it."""
    e = np.asarray(edges, dtype=np.float64)
    if e.ndim != 1 or e.size < 2:
        raise ValueError(f"{name} must be a 1-D array of at least 2 edges, got shape {e.shape}")
    if not np.all(np.isfinite(e)):
        raise ValueError(f"{name} contains NaN or infinite values")
    if np.any(np.diff(e) <= 0):
        raise ValueError(f"{name} must be strictly increasing, got {e.tolist()}")
    end_ok = (e[-1] <= span[1] + 1e-9) if open_end else np.isclose(e[-1], span[1], atol=1e-9)
    if not (np.isclose(e[0], span[0], atol=1e-9) and end_ok):
        what = f"{span[0]:g} to at most {span[1]:g}" if open_end else f"{span[0]:g} to {span[1]:g}"
        raise ValueError(f"{name} must cover {what} degrees, got {e[0]:g} to {e[-1]:g}")
    e = e.copy()
    e[0] = span[0]
    if not open_end or np.isclose(e[-1], span[1], atol=1e-9):
        e[-1] = span[1]
    return e


def check_theta_edges(edges, *, name: str = "theta_edges") -> np.ndarray:
    """Theta edges from 0 to ``theta_max`` (at most 90) degrees; see :func:`check_edges`."""
    return check_edges(edges, name=name, span=THETA_RANGE, open_end=True)


def bin_index(x: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Bin of each value as :func:`numpy.histogram` assigns it (edge values go to the bin above;
    the last edge to the last bin). Values outside the edges raise ``ValueError``."""
    x = np.asarray(x, dtype=np.float64)
    idx = np.searchsorted(edges, x, side="right") - 1
    idx = np.where(x == edges[-1], edges.size - 2, idx)
    if np.any((idx < 0) | (idx > edges.size - 2)):
        raise ValueError("values outside the bin edges")
    return idx


def solid_angles(theta_edges: np.ndarray, phi_edges: np.ndarray) -> np.ndarray:
    """Solid angle of each bin in steradians, shape ``(T, P)``."""
    ct = np.cos(np.radians(theta_edges))
    return np.outer(ct[:-1] - ct[1:], np.radians(np.diff(phi_edges)))


def cos_weighted_solid_angles(theta_edges: np.ndarray, phi_edges: np.ndarray) -> np.ndarray:
    """Integral of ``cos(theta)`` over each bin, shape ``(T, P)``."""
    s2 = np.sin(np.radians(theta_edges)) ** 2
    return np.outer(0.5 * (s2[1:] - s2[:-1]), np.radians(np.diff(phi_edges)))


@dataclass(frozen=True, eq=False)
class NDF:
    """A binned NDF in relative frequencies of true facet area.

    Attributes:
        theta_edges: shape ``(T + 1,)``, degrees, from 0 to ``theta_max`` (at most 90; the last bin
            also holds the facets steeper than ``theta_max``).
        phi_edges: shape ``(P + 1,)``, degrees, from 0 to 360.
        values: shape ``(T, P)``, non-negative, summing to 1.
    """

    theta_edges: np.ndarray
    phi_edges: np.ndarray
    values: np.ndarray

    def __post_init__(self):
        te = check_theta_edges(self.theta_edges)
        pe = check_edges(self.phi_edges, name="phi_edges", span=PHI_RANGE)
        v = np.array(self.values, dtype=np.float64)
        if v.ndim == 1 and pe.size == 2:
            v = v[:, None]
        if v.shape != (te.size - 1, pe.size - 1):
            raise ValueError(
                f"NDF values must have shape (theta_bins, phi_bins) = ({te.size - 1}, {pe.size - 1}), "
                f"got {v.shape}"
            )
        if not np.all(np.isfinite(v)):
            raise ValueError("NDF values contain NaN or infinite values")
        if np.any(v < 0):
            raise ValueError(f"NDF values must be non-negative, smallest is {v.min():g}")
        total = v.sum()
        if total <= 0:
            raise ValueError("NDF values are all zero")
        v = v / total
        for name, a in (("theta_edges", te), ("phi_edges", pe), ("values", v)):
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def theta_bins(self) -> int:
        return self.theta_edges.size - 1

    @property
    def phi_bins(self) -> int:
        return self.phi_edges.size - 1

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape

    @property
    def theta_centers(self) -> np.ndarray:
        return 0.5 * (self.theta_edges[:-1] + self.theta_edges[1:])

    @property
    def phi_centers(self) -> np.ndarray:
        return 0.5 * (self.phi_edges[:-1] + self.phi_edges[1:])

    def same_bins(self, other: NDF) -> bool:
        return (
            self.shape == other.shape
            and np.array_equal(self.theta_edges, other.theta_edges)
            and np.array_equal(self.phi_edges, other.phi_edges)
        )

    def percent(self) -> np.ndarray:
        """Relative frequencies in percent, shape ``(T, P)``."""
        return 100.0 * self.values

    def density(self) -> np.ndarray:
        """``D(m)`` per steradian in each bin, shape ``(T, P)``, with the integral of
        ``D(m) cos(theta_m)`` over the hemisphere equal to 1 (the last bin spans up to 90)."""
        te = extended_theta_edges(self.theta_edges)
        omega = solid_angles(te, self.phi_edges)
        d = self.values / omega
        return d / np.sum(d * cos_weighted_solid_angles(te, self.phi_edges))

    def theta_marginal(self) -> NDF:
        """The 1-D NDF over theta (summed over phi)."""
        return NDF(self.theta_edges, np.array(PHI_RANGE), self.values.sum(axis=1, keepdims=True))

    def rebin(self, theta_edges, phi_edges) -> NDF:
        """Sum into coarser bins whose edges are a subset of this NDF's edges."""
        te = check_theta_edges(theta_edges)
        pe = check_edges(phi_edges, name="phi_edges", span=PHI_RANGE)
        ti = _subset_positions(te, self.theta_edges, "theta")
        pi = _subset_positions(pe, self.phi_edges, "phi")
        v = np.add.reduceat(np.add.reduceat(self.values, ti[:-1], axis=0), pi[:-1], axis=1)
        return NDF(te, pe, v)

    # --- CSV -----------------------------------------------------------------------------------
    def to_csv(self, path_or_buf=None) -> str | None:
        """Write the contract's columns, one row per bin (theta-major). Returns text if no path."""
        from .csvfile import write_csv

        te, pe, v = self.theta_edges, self.phi_edges, self.values
        rows = ((te[i], te[i + 1], pe[j], pe[j + 1], v[i, j])
                for i in range(self.theta_bins) for j in range(self.phi_bins))
        return write_csv(CSV_COLUMNS, rows, path_or_buf)

    @classmethod
    def from_csv(cls, path) -> NDF:
        """Read a tabulated NDF (the contract's columns); see :func:`ndf2hf.io.read_ndf_csv`."""
        from .io import read_ndf_csv

        return read_ndf_csv(path)

    @classmethod
    def from_table(cls, theta_lo, theta_hi, phi_lo, phi_hi, value) -> NDF:
        """Build from per-bin rows in any order; the bins must form a full theta x phi grid."""
        theta_lo, theta_hi, phi_lo, phi_hi, value = (
            np.asarray(a, dtype=np.float64) for a in (theta_lo, theta_hi, phi_lo, phi_hi, value)
        )
        te = np.unique(np.concatenate([theta_lo, theta_hi]))
        pe = np.unique(np.concatenate([phi_lo, phi_hi]))
        te = check_theta_edges(te, name="theta edges")
        pe = check_edges(pe, name="phi edges", span=PHI_RANGE)
        ti = np.searchsorted(te, theta_lo)
        pi = np.searchsorted(pe, phi_lo)
        ok = (
            (ti < te.size - 1)
            & (pi < pe.size - 1)
            & np.isclose(te[np.minimum(ti + 1, te.size - 1)], theta_hi)
            & np.isclose(pe[np.minimum(pi + 1, pe.size - 1)], phi_hi)
        )
        if not np.all(ok):
            raise ValueError("bins overlap or skip a range: each row must span adjacent edges")
        grid = np.full((te.size - 1, pe.size - 1), np.nan)
        count = np.zeros(grid.shape, dtype=int)
        np.add.at(count, (ti, pi), 1)
        if np.any(count > 1):
            raise ValueError("some bins appear more than once")
        if np.any(count == 0):
            raise ValueError(
                f"bins do not cover the range: {int(np.sum(count == 0))} of {count.size} "
                "theta x phi bins are missing"
            )
        grid[ti, pi] = value
        return cls(te, pe, grid)


def _subset_positions(coarse: np.ndarray, fine: np.ndarray, what: str) -> np.ndarray:
    pos = np.searchsorted(fine, coarse)
    pos = np.minimum(pos, fine.size - 1)
    if not np.allclose(fine[pos], coarse, atol=1e-9):
        raise ValueError(f"cannot rebin: the {what} edges {coarse.tolist()} are not a subset of {fine.tolist()}")
    return pos


def histogram(
    theta_m: np.ndarray, phi_m: np.ndarray, weights: np.ndarray, theta_edges: np.ndarray, phi_edges: np.ndarray
) -> np.ndarray:
    """Weighted theta x phi histogram, shape ``(T, P)``, with :func:`numpy.histogram` edge rules;
    theta values above the last edge (``theta_max``) count in the last bin. Values outside the
    edges raise ``ValueError``. The numba kernel :func:`ndf2hf.histogram_kernels.weighted_histogram`;
    bit for bit :func:`histogram_reference`."""
    from .histogram_kernels import weighted_histogram

    theta_edges = np.asarray(theta_edges, dtype=np.float64)
    phi_edges = np.asarray(phi_edges, dtype=np.float64)
    out = np.zeros((theta_edges.size - 1, phi_edges.size - 1))
    bad = weighted_histogram(np.ascontiguousarray(theta_m, dtype=np.float64).ravel(),
                             np.ascontiguousarray(phi_m, dtype=np.float64).ravel(),
                             np.ascontiguousarray(weights, dtype=np.float64).ravel(),
                             extended_theta_edges(theta_edges), phi_edges, out)
    if bad >= 0:
        raise ValueError("values outside the bin edges")
    return out


def histogram_reference(
    theta_m: np.ndarray, phi_m: np.ndarray, weights: np.ndarray, theta_edges: np.ndarray, phi_edges: np.ndarray
) -> np.ndarray:
    """:func:`histogram` in plain NumPy (``searchsorted`` bins, ``np.add.at``): the tests' reference."""
    ti = bin_index(theta_m, extended_theta_edges(theta_edges))
    pi = bin_index(phi_m, phi_edges)
    out = np.zeros((theta_edges.size - 1, phi_edges.size - 1))
    np.add.at(out, (ti, pi), weights)
    return out


def measure_ndf(
    h,
    *,
    theta_bins: int = 9,
    phi_bins: int = 1,
    boundary: str = "open",
    dx: float = 1.0,
    theta_edges=None,
    phi_edges=None,
    dy: float | None = None,
    theta_max: float = 90.0,
    facets_of_h=None,
) -> NDF:
    """Measure the area-weighted NDF of heightfield ``h`` (shape ``(ny, nx)``, ``h[y, x]``).

    Args:
        theta_bins, phi_bins: numbers of uniform bins over [0, 90] and [0, 360) degrees.
        boundary: ``"open"`` ((ny-1)(nx-1) cells) or ``"periodic"`` (ny*nx cells, wrapping).
        dx: grid spacing along x (columns); dy: along y (rows), default ``dx``.
        theta_edges, phi_edges: explicit edges in degrees, overriding the bin counts.
        theta_max: the uniform theta bins cover [0, theta_max]; steeper facets count in the last bin.
        facets_of_h: ``ndf2hf.geometry.facets(h, boundary=boundary, dx=dx, dy=dy)`` if the caller
            already has them (one pass over the facets for several binnings).

    Returns:
        :class:`NDF` with ``theta_edges``, ``phi_edges`` and ``values`` (shape
        ``(theta_bins, phi_bins)``, relative frequencies of true facet area, summing to 1).
    """
    te0, pe0 = uniform_edges(theta_bins, phi_bins, theta_max=theta_max)
    te = te0 if theta_edges is None else check_theta_edges(theta_edges)
    pe = pe0 if phi_edges is None else check_edges(phi_edges, name="phi_edges", span=PHI_RANGE)
    f = facets(h, boundary=boundary, dx=dx, dy=dy) if facets_of_h is None else facets_of_h
    return NDF(te, pe, histogram(f.theta_m, f.phi_m, f.area, te, pe))
