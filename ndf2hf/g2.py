"""Joint masking-shadowing ``G2(wi, wo)`` of periodic heightfields by ray casting, beside Smith's forms.

Directions ``wi`` (light) and ``wo`` (view) are ``(theta, phi)`` in degrees as in
:mod:`ndf2hf.directions`, both above the surface (``0 <= theta < 90``). With the facets of the periodic
triangulation (true area ``A_f``, upward normal ``m_f``),

    G2_meas(wi, wo) = sum_f V_f(wi, wo) <wi, m_f>+ <wo, m_f>+ A_f  /  sum_f <wi, m_f>+ <wo, m_f>+ A_f

where ``V_f(wi, wo)`` is the fraction of facet ``f``'s sample points visible from *both* directions
(the per-point visibility of one shared cast, :func:`ndf2hf.raycast.cast`; every distinct direction is
cast once). The weights are those of the microfacet BRDF's integrand, so ``G2_meas`` is the average
joint visibility the BRDF needs. Beside it (Heitz 2014, "Understanding the masking-shadowing function",
section 6):

- ``uncorrelated``: ``G1(wi) G1(wo)`` (masking and shadowing independent);
- ``height_correlated``: ``1 / (1 + Lambda(wi) + Lambda(wo))`` (high points are both less masked and less
  shadowed);

each for the target's NDF (:func:`ndf2hf.smith.smith_g1`, :func:`ndf2hf.smith.smith_lambda`) and for the
surface's own NDF (``Lambda_h = 1 / G1_h - 1`` with the exact :func:`ndf2hf.smith.smith_g1_facets`).

Exact cases (tested): a flat surface gives 1; at ``wi = wo`` the two visibilities are the same rays, so
``G2_meas`` is the ``<w, m>+^2 A``-weighted visible fraction (a G1 with other weights); an extruded
periodic V-groove gives the V-cavity ``G2 = sum_f min(g_i, g_o) <wi, m>+ <wo, m>+ / sum_f <wi, m>+ <wo, m>+``
with ``g = min(1, 2 <m, z> <w, z> / <w, m>)`` per wall (both hidden parts start at the valley).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .directions import check_directions
from .directions import omega as _omega
from .geometry import check_dx, check_heightfield
from .raycast import front_factor, sample_points
from .smith import _check_alpha, smith_g1, smith_lambda

__all__ = [
    "G2_CSV_COLUMNS",
    "G2_EXTRA_COLUMNS",
    "G2Result",
    "g2_measured",
    "g2_pairs",
    "g2_table",
    "g2_to_csv",
    "v_groove_g2",
]

#: Columns of ``g2.csv`` (shared/CONTRACT.md, "Joint masking-shadowing").
G2_CSV_COLUMNS = ("theta_i_deg", "phi_i_deg", "theta_o_deg", "phi_o_deg", "g2_measured", "g2_uncorrelated",
                  "g2_height_correlated")
#: Extra columns: the same Smith forms for the surface's own NDF.
G2_EXTRA_COLUMNS = ("g2_uncorrelated_own", "g2_height_correlated_own")


def g2_pairs(theta_deg=(30.0, 60.0, 75.0, 85.0), *, phi_i_deg=(0.0, 90.0), dphi_deg=(0.0, 90.0, 180.0)) -> np.ndarray:
    """A grid of ``(theta_i, phi_i, theta_o, phi_o)`` pairs, degrees, shape ``(n, 4)``.

    All ``theta_i`` x ``theta_o`` in ``theta_deg``, ``phi_i`` in ``phi_i_deg`` and ``phi_o = phi_i + dphi``
    for ``dphi`` in ``dphi_deg`` (0: backscatter side, 180: the specular plane), ordered
    ``(phi_i, dphi, theta_i, theta_o)``-major; ``phi_o`` is reduced to ``[0, 360)``.
    """
    t = np.atleast_1d(np.asarray(theta_deg, dtype=np.float64)).ravel()
    pi = np.atleast_1d(np.asarray(phi_i_deg, dtype=np.float64)).ravel()
    dp = np.atleast_1d(np.asarray(dphi_deg, dtype=np.float64)).ravel()
    P, D, TI, TO = np.meshgrid(pi, dp, t, t, indexing="ij")
    out = np.stack([TI.ravel(), P.ravel(), TO.ravel(), np.mod(P + D, 360.0).ravel()], axis=-1)
    check_directions(out[:, :2])
    check_directions(out[:, 2:])
    return out


def _check_pairs(pairs) -> np.ndarray:
    p = np.asarray(pairs, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 4 or p.shape[0] < 1:
        raise ValueError(f"pairs must have shape (n, 4) holding (theta_i, phi_i, theta_o, phi_o) degrees, got {p.shape}")
    check_directions(p[:, :2])
    check_directions(p[:, 2:])
    return p


def _from_cast(c, rows_i: np.ndarray, rows_o: np.ndarray) -> np.ndarray:
    """``G2_meas`` for direction rows ``rows_i``, ``rows_o`` of a shared cast (``ndf2hf.masking._Cast``)."""
    inv_norm = 1.0 / np.sqrt(1.0 + c.s_x * c.s_x + c.s_y * c.s_y)  # <w, m> = front factor / sqrt(1 + s^2)
    out = np.empty(rows_i.size)
    cache: dict[int, np.ndarray] = {}

    def ff(q):
        if q not in cache:
            cache[q] = c.weights(q)  # dx^2 / 2 * front factor * point weight
        return cache[q]

    for k, (qi, qo) in enumerate(zip(rows_i, rows_o)):
        wi = ff(int(qi))
        # A_f <wi, m>+ <wo, m>+ per point share: (dx^2/2 ff_i w_pt) * ff_o / sqrt(1 + s^2)
        w = wi * front_factor(c.s_x, c.s_y, _omega(c.theta[qo], c.phi[qo])) * inv_norm
        both = (c.vis[qi] != 0) & (c.vis[qo] != 0)
        den = float(np.sum(w))
        out[k] = float(np.sum(w[both])) / den if den > 0 else math.nan
    return out


def _distinct(dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct rows of ``dirs`` ``(n, 2)`` in order of appearance, and each row's index among them."""
    keys: dict[tuple[float, float], int] = {}
    idx = np.array([keys.setdefault((float(t), float(p)), len(keys)) for t, p in dirs], dtype=np.int64)
    return np.array(list(keys), dtype=np.float64).reshape(-1, 2), idx


@dataclass(frozen=True)
class G2Result:
    """Measured ``G2`` beside Smith's forms on a grid of pairs (see :func:`g2_table`).

    Attributes
    ----------
    table : dict
        Columns :data:`G2_CSV_COLUMNS` and :data:`G2_EXTRA_COLUMNS`, each of shape ``(n_pairs,)``.
    g2_rmse_uncorrelated, g2_rmse_height_correlated : float
        RMS over the rows of ``g2_measured`` minus the target's form.
    g2_rmse_uncorrelated_own, g2_rmse_height_correlated_own : float
        The same against the forms of the surface's own NDF.
    n_rays : int
        Sample points per direction.
    """

    table: dict
    g2_rmse_uncorrelated: float
    g2_rmse_height_correlated: float
    g2_rmse_uncorrelated_own: float
    g2_rmse_height_correlated_own: float
    n_rays: int

    def metrics(self) -> dict[str, float]:
        """The four RMS values by name (the first two are the contract's metrics)."""
        return {
            "g2_rmse_uncorrelated": self.g2_rmse_uncorrelated,
            "g2_rmse_height_correlated": self.g2_rmse_height_correlated,
            "g2_rmse_uncorrelated_own": self.g2_rmse_uncorrelated_own,
            "g2_rmse_height_correlated_own": self.g2_rmse_height_correlated_own,
        }


def _result(c, pairs: np.ndarray, rows_i: np.ndarray, rows_o: np.ndarray, target) -> G2Result:
    """:class:`G2Result` for ``pairs`` whose directions are rows ``rows_i``/``rows_o`` of cast ``c``."""
    meas = _from_cast(c, rows_i, rows_o)
    ti, pi, to, po = pairs.T
    g1_i = np.asarray(smith_g1(target, ti, pi), dtype=np.float64)
    g1_o = np.asarray(smith_g1(target, to, po), dtype=np.float64)
    lam_i = np.asarray(smith_lambda(target, ti, pi), dtype=np.float64)
    lam_o = np.asarray(smith_lambda(target, to, po), dtype=np.float64)
    own = c.own_g1()  # every direction of the cast, one pass over the facets
    own_i, own_o = own[rows_i], own[rows_o]
    unc, hc = g1_i * g1_o, 1.0 / (1.0 + lam_i + lam_o)
    unc_own = own_i * own_o
    hc_own = 1.0 / (1.0 / own_i + 1.0 / own_o - 1.0)  # 1 / (1 + Lambda_i + Lambda_o), Lambda = 1/G1 - 1

    def rms(x):
        return float(np.sqrt(np.mean((meas - x) ** 2)))

    table = {
        "theta_i_deg": ti.copy(), "phi_i_deg": pi.copy(), "theta_o_deg": to.copy(), "phi_o_deg": po.copy(),
        "g2_measured": meas, "g2_uncorrelated": unc, "g2_height_correlated": hc,
        "g2_uncorrelated_own": unc_own, "g2_height_correlated_own": hc_own,
    }
    return G2Result(table=table, g2_rmse_uncorrelated=rms(unc), g2_rmse_height_correlated=rms(hc),
                    g2_rmse_uncorrelated_own=rms(unc_own), g2_rmse_height_correlated_own=rms(hc_own),
                    n_rays=int(c.points.size))


def _cast_pairs(h, pairs, dx, n_samples, rng, workers, method):
    from .masking import _cast, default_n_samples

    dirs, idx = _distinct(np.concatenate([pairs[:, :2], pairs[:, 2:]]))
    if n_samples is None:
        n_samples = default_n_samples(h.shape)
    pts = sample_points(h.shape, n_samples=n_samples, rng=rng)
    c = _cast(h, dx, dirs[:, 0].copy(), dirs[:, 1].copy(), pts, workers=workers, method=method)
    n = pairs.shape[0]
    return c, idx[:n], idx[n:]


def g2_measured(h, pairs, *, dx: float = 1.0, n_samples=None, rng=None, workers: int | None = None,
                method: str = "tiled") -> np.ndarray:
    """Ray-cast ``G2(wi, wo)`` of periodic ``h`` (see the module docstring).

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``, shape ``(ny, nx)``, tiled periodically.
    pairs : array_like, shape ``(n, 4)``
        ``(theta_i, phi_i, theta_o, phi_o)`` in degrees (e.g. :func:`g2_pairs`).
    dx : float
        Grid spacing.
    n_samples : int or None
        Rays per direction; None: :func:`ndf2hf.masking.default_n_samples`.
    rng, workers, method
        As :func:`ndf2hf.masking.masking_analysis`.

    Returns
    -------
    numpy.ndarray
        ``G2`` in ``[0, 1]``, shape ``(n,)``.
    """
    h = check_heightfield(h)
    dx = check_dx(dx)
    p = _check_pairs(pairs)
    c, ri, ro = _cast_pairs(h, p, dx, n_samples, rng, workers, method)
    return _from_cast(c, ri, ro)


def g2_table(h, target, *, pairs=None, dx: float = 1.0, n_samples=None, rng=None, workers: int | None = None,
             method: str = "tiled") -> G2Result:
    """Measured ``G2`` of periodic ``h`` beside Smith's uncorrelated and height-correlated forms.

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``, shape ``(ny, nx)``, tiled periodically.
    target
        Anything :func:`ndf2hf.smith.smith_g1` accepts (its ``Lambda`` from
        :func:`ndf2hf.smith.smith_lambda`).
    pairs : array_like, shape ``(n, 4)``, optional
        ``(theta_i, phi_i, theta_o, phi_o)`` in degrees; default :func:`g2_pairs` ``()``.
    dx, n_samples, rng, workers, method
        As :func:`g2_measured`.

    Returns
    -------
    G2Result
    """
    h = check_heightfield(h)
    dx = check_dx(dx)
    p = _check_pairs(g2_pairs() if pairs is None else pairs)
    c, ri, ro = _cast_pairs(h, p, dx, n_samples, rng, workers, method)
    return _result(c, p, ri, ro, target)


def g2_to_csv(result: G2Result, path_or_buf=None, *, extra: bool = True) -> str | None:
    """Write the table (:data:`G2_CSV_COLUMNS`, then :data:`G2_EXTRA_COLUMNS` if ``extra``); text if no path."""
    from .csvfile import write_csv

    cols = G2_CSV_COLUMNS + (G2_EXTRA_COLUMNS if extra else ())
    return write_csv(cols, zip(*(result.table[c] for c in cols)), path_or_buf)


def v_groove_g2(pairs, slope: float) -> np.ndarray:
    """V-cavity ``G2`` of the extruded V-groove of :func:`ndf2hf.smith.v_groove_heightfield`.

    Per wall ``m = (+-slope, 0, 1) / sqrt(1 + slope^2)`` the hidden parts seen from ``wi`` and from
    ``wo`` both start at the valley, so the part visible from both is ``min(g_i, g_o)`` with
    ``g = min(1, 2 <m, z> <w, z> / <w, m>)``; the walls are averaged with weights ``<wi, m>+ <wo, m>+``.

    Parameters
    ----------
    pairs : array_like, shape ``(n, 4)``
        ``(theta_i, phi_i, theta_o, phi_o)`` in degrees.
    slope : float
        Wall slope, positive.

    Returns
    -------
    numpy.ndarray, shape ``(n,)``
    """
    s = _check_alpha("slope", slope)
    p = _check_pairs(pairs)
    norm = math.sqrt(1.0 + s * s)

    def vec(t, ph):
        t, ph = np.radians(t), np.radians(ph)
        return np.sin(t) * np.cos(ph), np.cos(t)

    (xi, zi), (xo, zo) = vec(p[:, 0], p[:, 1]), vec(p[:, 2], p[:, 3])
    num = np.zeros(p.shape[0])
    den = np.zeros(p.shape[0])
    for sign in (1.0, -1.0):
        mi = (sign * s * xi + zi) / norm
        mo = (sign * s * xo + zo) / norm
        front = (mi > 0) & (mo > 0)
        gi = np.minimum(1.0, 2.0 * zi / norm / np.where(mi > 0, mi, 1.0))
        go = np.minimum(1.0, 2.0 * zo / norm / np.where(mo > 0, mo, 1.0))
        wgt = np.where(front, mi * mo, 0.0)
        num += wgt * np.minimum(gi, go)
        den += wgt
    with np.errstate(invalid="ignore"):
        return num / den
