"""Smith masking ``G1 = 1 / (1 + Lambda)``: closed forms, quadrature, a heightfield's exact value, V-groove.

Directions are ``(theta_i, phi_i)`` in degrees as in :mod:`ndf2hf.directions`.

- :func:`smith_lambda_beckmann` / :func:`smith_g1_beckmann`:
  ``Lambda = (erf(a) - 1) / 2 + exp(-a^2) / (2 a sqrt(pi))``, ``a = 1 / (alpha_o tan theta_i)``,
  ``alpha_o^2 = cos^2(phi_i) alpha_x^2 + sin^2(phi_i) alpha_y^2`` (Walter et al. 2007; Heitz 2014).
- :func:`smith_lambda_ggx` / :func:`smith_g1_ggx`: ``Lambda = (-1 + sqrt(1 + alpha_o^2 tan^2 theta_i)) / 2``.
- :func:`smith_g1_numerical`: ``cos(theta_i) / integral <omega, m>+ D(m) dm`` by quadrature, for a
  callable ``D(theta_m, phi_m)`` (radians) or a binned :class:`ndf2hf.ndf.NDF`.
- :func:`smith_g1_heightfield`: the same formula on a heightfield's own facets, exactly
  (``cos(theta_i) A_macro / sum_f A_f <omega, m_f>+``); for a periodic field it is the exact limit of the
  ray-cast masking of :mod:`ndf2hf.masking` (Heitz 2014's projected-area identity).
- :func:`smith_g1` / :func:`smith_lambda`: dispatch on a target's capabilities (duck typing).
- :func:`v_groove_heightfield`, :func:`v_groove_g1`: the V-cavity masking of an extruded periodic
  V-groove, ``G1(omega, m) = min(1, 2 <m, z> <omega, z> / <omega, m>)`` per front-facing facet, averaged
  over the two facets with weights ``A <omega, m>+`` (Torrance & Sparrow 1967, as in Heitz 2014).
"""

from __future__ import annotations

import math
from numbers import Integral, Real

import numpy as np
from numba import njit
from scipy.special import erfc

from .directions import check_theta
from .geometry import check_dx, check_heightfield, facet_slopes, n_cells
from .ndf import NDF, uniform_edges

__all__ = [
    "FINE_BINS",
    "smith_g1",
    "smith_g1_beckmann",
    "smith_g1_ggx",
    "smith_g1_facets",
    "smith_g1_facets_reference",
    "smith_g1_heightfield",
    "smith_g1_numerical",
    "smith_lambda",
    "smith_lambda_beckmann",
    "smith_lambda_ggx",
    "v_groove_g1",
    "v_groove_heightfield",
]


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
    check_theta(t.ravel())
    return np.radians(t), np.radians(p)


def _lambda_beckmann(t, p, ax, ay):
    tan_t = np.tan(t)
    with np.errstate(divide="ignore", over="ignore", under="ignore"):
        a = 1.0 / (_alpha_o(p, ax, ay) * tan_t)
        lam = -0.5 * erfc(a) + np.exp(-a * a) / (2.0 * a * math.sqrt(math.pi))
    return np.where(np.isfinite(a), lam, 0.0)


def _lambda_ggx(t, p, ax, ay):
    x2 = (_alpha_o(p, ax, ay) * np.tan(t)) ** 2
    return 0.5 * x2 / (1.0 + np.sqrt(1.0 + x2))  # = (-1 + sqrt(1 + x2)) / 2 without cancellation


def smith_lambda_beckmann(theta_i, phi_i, alpha_x, alpha_y=None) -> np.ndarray:
    """Smith ``Lambda`` of the Beckmann NDF: ``(erf(a) - 1) / 2 + exp(-a^2) / (2 a sqrt(pi))``.

    ``a = 1 / (alpha_o tan theta_i)``, ``alpha_o^2 = cos^2(phi_i) alpha_x^2 + sin^2(phi_i) alpha_y^2``.
    Arguments as :func:`smith_g1_beckmann`; exactly 0 at ``theta_i = 0``; the broadcast shape.
    """
    ax = _check_alpha("alpha_x", alpha_x)
    ay = ax if alpha_y is None else _check_alpha("alpha_y", alpha_y)
    t, p = _angles(theta_i, phi_i)
    return _lambda_beckmann(t, p, ax, ay)


def smith_lambda_ggx(theta_i, phi_i, alpha_x, alpha_y=None) -> np.ndarray:
    """Smith ``Lambda`` of GGX: ``(-1 + sqrt(1 + alpha_o^2 tan^2 theta_i)) / 2`` (broadcast shape)."""
    ax = _check_alpha("alpha_x", alpha_x)
    ay = ax if alpha_y is None else _check_alpha("alpha_y", alpha_y)
    t, p = _angles(theta_i, phi_i)
    return _lambda_ggx(t, p, ax, ay)


def smith_g1_beckmann(theta_i, phi_i, alpha_x, alpha_y=None) -> np.ndarray:
    """Smith ``G1 = 1 / (1 + Lambda)`` for the Beckmann NDF (Walter et al. 2007, Heitz 2014).

    ``Lambda`` as :func:`smith_lambda_beckmann`.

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
    return 1.0 / (1.0 + smith_lambda_beckmann(theta_i, phi_i, alpha_x, alpha_y))


def smith_g1_ggx(theta_i, phi_i, alpha_x, alpha_y=None) -> np.ndarray:
    """Smith ``G1 = 1 / (1 + Lambda)`` for GGX, ``Lambda`` as :func:`smith_lambda_ggx`.

    Arguments and result as :func:`smith_g1_beckmann`.
    """
    return 1.0 / (1.0 + smith_lambda_ggx(theta_i, phi_i, alpha_x, alpha_y))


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
    s_x, s_y = facet_slopes(h, boundary=boundary, dx=dx)  # the slopes are all it needs of the facets
    ncy, ncx = n_cells(h.shape, boundary)
    return smith_g1_facets(s_x, s_y, theta_i, phi_i, dx=dx, a_macro=ncy * ncx * dx * dx)


def smith_g1_facets(s_x, s_y, theta_i, phi_i, *, dx: float, a_macro: float) -> np.ndarray:
    """:func:`smith_g1_heightfield` from given facet slopes (so callers compute the facets once).

    Parameters
    ----------
    s_x, s_y : numpy.ndarray, shape ``(n_facets,)``
        Slopes of the triangles (:func:`ndf2hf.geometry.facets`).
    theta_i, phi_i : array_like
        Directions in degrees (broadcast).
    dx : float
        Grid spacing (each triangle's level area is ``dx^2 / 2``).
    a_macro : float
        Level area of the surface.

    Returns
    -------
    numpy.ndarray
        ``G1 = cos(theta_i) A_macro / sum_f A_f <omega, m_f>+``, the broadcast shape; 1 at ``theta_i = 0``.
    """
    t, p = _angles(theta_i, phi_i)
    flat_t, flat_p = t.ravel(), p.ravel()
    st = np.sin(flat_t)
    om = np.ascontiguousarray(np.stack([st * np.cos(flat_p), st * np.sin(flat_p), np.cos(flat_t)], axis=1))
    front = 0.5 * dx * dx * _front_sums(np.ascontiguousarray(s_x, dtype=np.float64),
                                        np.ascontiguousarray(s_y, dtype=np.float64), om)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(flat_t == 0.0, 1.0, om[:, 2] * a_macro / front)
    return out.reshape(t.shape)


def smith_g1_facets_reference(s_x, s_y, theta_i, phi_i, *, dx: float, a_macro: float) -> np.ndarray:
    """:func:`smith_g1_facets` in plain NumPy, one direction at a time (the tests' reference)."""
    t, p = _angles(theta_i, phi_i)
    out = np.empty(t.shape)
    for idx in np.ndindex(t.shape):
        if t[idx] == 0.0:
            out[idx] = 1.0
            continue
        st = math.sin(t[idx])
        ox, oy, oz = st * math.cos(p[idx]), st * math.sin(p[idx]), math.cos(t[idx])
        front = 0.5 * dx * dx * np.sum(np.maximum(0.0, oz - s_x * ox - s_y * oy))
        out[idx] = oz * a_macro / front
    return out


#: Facets per block of :func:`_front_sums` (block sums are added up in order: the rounding error
#: grows with the number of blocks, not of facets).
_FRONT_BLOCK = 4096


@njit(cache=True, nogil=True)
def _front_sums(s_x, s_y, om):
    """``sum_f max(0, oz - s_x[f] ox - s_y[f] oy)`` for every row ``(ox, oy, oz)`` of ``om``, one pass
    over the facets (every direction per facet), summed per block of :data:`_FRONT_BLOCK` facets."""
    n_dir = om.shape[0]
    out = np.zeros(n_dir)
    part = np.zeros(n_dir)
    n = s_x.size
    for start in range(0, n, _FRONT_BLOCK):
        part[:] = 0.0
        for f in range(start, min(start + _FRONT_BLOCK, n)):
            a = s_x[f]
            b = s_y[f]
            for q in range(n_dir):
                v = om[q, 2] - a * om[q, 0] - b * om[q, 1]
                if v > 0.0:
                    part[q] += v
        for q in range(n_dir):
            out[q] += part[q]
    return out


#: Bins used for the NDF of a generic target in :func:`smith_g1` (1 degree x 5 degrees).
FINE_BINS = (90, 72)


_CLOSED_LAMBDA = {"beckmann": _lambda_beckmann, "ggx": _lambda_ggx}


def smith_g1(target, theta_i, phi_i, *, bins: tuple[int, int] | None = None) -> np.ndarray:
    """Smith ``G1`` for a target: the target's own capability, or numerically.

    In this order:

    - ``bins`` given and a binned target (``ndf(...)``, not an analytic lobe): numerically from its
      NDF in ``bins`` (``(theta_bins, phi_bins)``);
    - a target with its own ``smith_g1(theta_i, phi_i)`` (every :class:`ndf2hf.targets.Target`:
      closed forms for Beckmann and GGX, exact from the facets of a heightfield target, the table's
      density for a tabulated one, ...): that;
    - an :class:`~ndf2hf.ndf.NDF`: its density;
    - any other object with ``ndf(theta_edges, phi_edges)``: its NDF in :data:`FINE_BINS`;
    - a callable ``D(theta_m, phi_m)`` (radians): numerical (:func:`smith_g1_numerical`).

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
    family = getattr(target, "slope_family", None)
    analytic = callable(family) and family() == "stretched"
    if bins is not None and hasattr(target, "ndf") and not analytic and not isinstance(target, NDF):
        return smith_g1_numerical(target.ndf(*uniform_edges(*bins)), theta_i, phi_i)
    own = getattr(target, "smith_g1", None)
    if callable(own):
        return np.asarray(own(theta_i, phi_i), dtype=np.float64)
    if isinstance(target, NDF):
        return smith_g1_numerical(target, theta_i, phi_i)
    if hasattr(target, "ndf"):
        return smith_g1_numerical(target.ndf(*uniform_edges(*(bins or FINE_BINS))), theta_i, phi_i)
    if callable(target):
        return smith_g1_numerical(target, theta_i, phi_i)
    raise ValueError(
        f"cannot compute Smith G1 for {type(target).__name__}: give a target, an NDF or a callable D"
    )


def smith_lambda(target, theta_i, phi_i, *, bins: tuple[int, int] | None = None) -> np.ndarray:
    """Smith ``Lambda = 1 / G1 - 1`` for anything :func:`smith_g1` accepts (closed forms when known).

    A target with its own ``smith_lambda(theta_i, phi_i)`` method uses it. Same arguments and
    result shape as :func:`smith_g1`; 0 at ``theta_i = 0``.
    """
    own = getattr(target, "smith_lambda", None)
    if callable(own):
        return np.asarray(own(theta_i, phi_i), dtype=np.float64)
    name = getattr(target, "name", None)
    if isinstance(name, str) and name in _CLOSED_LAMBDA and not callable(getattr(target, "smith_g1", None)):
        ax = _check_alpha("alpha_x", getattr(target, "alpha_x", None) or target.alpha)
        ay = _check_alpha("alpha_y", getattr(target, "alpha_y", None) or ax)
        t, p = _angles(theta_i, phi_i)
        return _CLOSED_LAMBDA[name](t, p, ax, ay)
    return 1.0 / smith_g1(target, theta_i, phi_i, bins=bins) - 1.0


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

