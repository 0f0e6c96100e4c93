"""Surface statistics of heightfields, measured ones with missing points (NaN) included.

- :func:`detrend`: remove the least-squares plane (``plane``) or quadric (``curvature``) over the
  valid points, or nothing (``none``).
- :func:`radial_psd` and :func:`psd_log_rmse`: the radially averaged power spectral density and the
  RMS difference of its log10 between two surfaces over the band of wavenumbers both resolve.
- :func:`autocorrelation_length`: the contract's metric (the lag at which the radially averaged,
  mean-removed, normalised autocorrelation first falls below 1/e), periodic or zero-padded and
  aware of missing points.
- :func:`areal_parameters`: ISO 25178 ``Sq``, ``Ssk``, ``Sku``, ``Sdq``, ``Sdr``, ``Sal``, ``Str``.

Heights are ``h[y, x]`` with spacing ``dx`` along x (columns) and ``dy`` along y (rows, default
``dx``); lengths come out in the unit of ``dx``.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import check_dx, check_dy, check_heightfield

__all__ = [
    "DETRENDS",
    "METRIC_RINGS",
    "METRIC_WINDOW",
    "PSD_WINDOWS",
    "acf_2d",
    "areal_parameters",
    "autocorrelation_length",
    "detrend",
    "metric_ring_edges",
    "psd_2d",
    "psd_log_rmse",
    "radial_acf",
    "radial_psd",
]

#: Detrending modes of :func:`detrend` (``target.detrend``).
DETRENDS = ("plane", "none", "curvature")


def detrend(h, mode: str = "plane") -> np.ndarray:
    """``h`` minus its least-squares ``plane`` (``a + b x + c y``) or ``curvature`` quadric (plus
    ``x^2``, ``x y``, ``y^2``) fitted over the valid (non-NaN) points; ``none`` returns a copy.

    Missing points stay NaN. The fit does not depend on the grid spacing. Returns a new float64
    array, shape ``(ny, nx)``.
    """
    if mode not in DETRENDS:
        raise ValueError(f"target.detrend must be one of {list(DETRENDS)}, got {mode!r}")
    a = check_heightfield(h, allow_missing=True).copy()
    if mode == "none":
        return a
    ny, nx = a.shape
    y, x = np.mgrid[0:ny, 0:nx]
    # centred, scaled coordinates keep the normal equations well conditioned
    xs = (x - 0.5 * (nx - 1)) / max(nx - 1, 1)
    ys = (y - 0.5 * (ny - 1)) / max(ny - 1, 1)
    cols = [np.ones_like(xs), xs, ys]
    if mode == "curvature":
        cols += [xs * xs, xs * ys, ys * ys]
    basis = np.stack([c.ravel() for c in cols], axis=1)
    ok = np.isfinite(a).ravel()
    if ok.sum() < basis.shape[1]:
        raise ValueError(f"detrend {mode!r} needs at least {basis.shape[1]} valid points, got {int(ok.sum())}")
    coef, *_ = np.linalg.lstsq(basis[ok], a.ravel()[ok], rcond=None)
    return a - (basis @ coef).reshape(a.shape)


# --- power spectral density ---------------------------------------------------------------------
#: Windows of a non-periodic surface's PSD (:func:`psd_2d`): ``hann`` (2-D Hann) and ``tukey`` (2-D
#: Tukey, cosine tapers over ``TUKEY_ALPHA / 2`` of each side, flat between).
PSD_WINDOWS = ("hann", "tukey")
TUKEY_ALPHA = 0.25
#: The window :func:`psd_log_rmse` compares a measurement's PSD with (see there why), and so
#: whatever shows the PSDs that metric compares.
METRIC_WINDOW = "tukey"
#: The number of log-spaced rings :func:`psd_log_rmse` compares over (:func:`metric_ring_edges`).
METRIC_RINGS = 30


def _window_1d(n: int, window: str) -> np.ndarray:
    if window == "hann":
        return np.hanning(n + 2)[1:-1]
    if window == "tukey":
        from scipy.signal.windows import tukey

        return tukey(n, TUKEY_ALPHA)
    raise ValueError(f"window must be one of {list(PSD_WINDOWS)}, got {window!r}")


def _prepare(h, dx, dy, periodic: bool):
    """Mean-removed heights with missing points set to 0, the valid mask, spacings."""
    a = check_heightfield(h, allow_missing=True)
    dx = check_dx(dx)
    dy = check_dy(dy, dx)
    valid = np.isfinite(a)
    if periodic and not valid.all():
        raise ValueError("a periodic surface cannot have missing points")
    a = np.where(valid, a - np.mean(a[valid]), 0.0)
    return a, valid, dx, dy


def psd_2d(h, *, dx: float = 1.0, dy: float | None = None, periodic: bool = True, window: str = "hann"):
    """2-D power spectral density ``C(q_y, q_x)`` (units: length^4), shape ``(ny, nx)``, in
    :func:`numpy.fft.fftfreq` order, with wavevectors ``q = 2 pi fftfreq(n, d)`` (radians per unit).

    ``C = dx dy / (nx ny) |FFT(h)|^2`` for a periodic surface (so its sum times
    ``(2 pi)^2 / (Lx Ly)`` is the height variance). A non-periodic one (a measurement) is multiplied by a
    2-D ``window`` (:data:`PSD_WINDOWS`) first, and the result divided by the window's mean square over
    the valid points; missing points count as the mean height. The Hann window weighs the centre of
    the surface: on a measurement whose roughness varies across it, its PSD level is the centre's,
    not the whole surface's (which the NDF and Sdq average); the Tukey window weighs nearly evenly.

    Returns ``(C, qy, qx)`` with ``qy`` shape ``(ny,)`` and ``qx`` shape ``(nx,)``.
    """
    a, valid, dx, dy = _prepare(h, dx, dy, periodic)
    ny, nx = a.shape
    if periodic:
        w2 = 1.0
    else:
        w = np.outer(_window_1d(ny, window), _window_1d(nx, window))
        a = a * w
        w2 = float(np.mean((w * valid) ** 2))
    c = dx * dy / (nx * ny) * np.abs(np.fft.fft2(a)) ** 2 / w2
    return c, 2.0 * np.pi * np.fft.fftfreq(ny, dy), 2.0 * np.pi * np.fft.fftfreq(nx, dx)


def radial_psd(h, *, dx: float = 1.0, dy: float | None = None, periodic: bool = True, q_edges=None,
               window: str = "hann"):
    """Radially averaged PSD: the mean of :func:`psd_2d` over rings of ``|q|``.

    ``q_edges`` (radians per unit, increasing) default to 40 log-spaced rings from the lowest
    non-zero ``|q|`` on the axes to the smaller Nyquist ``pi / max(dx, dy)``. Returns
    ``(q_centres, C)``, each shape ``(len(q_edges) - 1,)``; rings without a wavevector are NaN.
    """
    c, qy, qx = psd_2d(h, dx=dx, dy=dy, periodic=periodic, window=window)
    q = np.hypot(qy[:, None], qx[None, :]).ravel()
    if q_edges is None:
        q_edges = default_q_edges(c.shape, check_dx(dx), check_dy(dy, dx))
    q_edges = np.asarray(q_edges, dtype=np.float64)
    k = np.searchsorted(q_edges, q, side="right") - 1
    keep = (k >= 0) & (k < q_edges.size - 1) & (q > 0)
    sums = np.bincount(k[keep], weights=c.ravel()[keep], minlength=q_edges.size - 1)
    counts = np.bincount(k[keep], minlength=q_edges.size - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return np.sqrt(q_edges[:-1] * q_edges[1:]), out


def default_q_edges(shape, dx: float, dy: float, n: int = 40) -> np.ndarray:
    """``n`` log-spaced ring edges from the lowest axis wavenumber to the smaller Nyquist."""
    ny, nx = shape
    q_lo = 2.0 * np.pi / max(nx * dx, ny * dy)
    q_hi = np.pi / max(dx, dy)
    return np.geomspace(q_lo * 0.999, q_hi * 1.001, n + 1)


def metric_ring_edges(shape, dx: float, dy: float, target_shape, target_dx: float, target_dy: float, *,
                      periodic: bool, target_periodic: bool, n_rings: int = METRIC_RINGS) -> np.ndarray:
    """The ``n_rings + 1`` ring edges (radians per unit) over which :func:`psd_log_rmse` compares a
    surface of ``shape`` (spacing ``dx``, ``dy``) with a target of ``target_shape``: log-spaced
    from the larger of the two lowest wavenumbers (times 3 when either is non-periodic, above the
    window's main lobe) to the smaller of the two Nyquists. ValueError when there is no such band."""
    ny, nx = shape
    tny, tnx = target_shape
    q_lo = max(2.0 * np.pi / max(nx * dx, ny * dy), 2.0 * np.pi / max(tnx * target_dx, tny * target_dy))
    if not (periodic and target_periodic):
        q_lo *= 3.0  # the window's main lobe blurs the two lowest wavenumbers
    q_hi = min(np.pi / max(dx, dy), np.pi / max(target_dx, target_dy))
    if not q_hi > q_lo:
        raise ValueError("psd_log_rmse: the two surfaces resolve no common band of wavenumbers")
    return np.geomspace(q_lo, q_hi, int(n_rings) + 1)


def psd_log_rmse(h, target_h, dx: float = 1.0, dy: float | None = None, *, periodic: bool = True,
                 target_dx: float | None = None, target_dy: float | None = None,
                 target_periodic: bool = False, n_rings: int = METRIC_RINGS, window: str = METRIC_WINDOW) -> float:
    """RMS over rings of ``log10(C_h / C_target)``, the radially averaged PSDs
    (:func:`radial_psd`), over the band both resolve: from the larger of the two lowest wavenumbers
    to the smaller of the two Nyquists, in ``n_rings`` log-spaced rings (those empty in either are
    skipped); when either surface is non-periodic (windowed) the band starts at 3 times the lowest
    wavenumber, above the window's main lobe. ``target_dx``/``target_dy`` default to ``dx``/``dy``. 0.1 means the PSDs differ by a
    factor of about 1.26 (RMS). ``window``: of a non-periodic surface (:func:`psd_2d`); ``tukey``
    by default, which weighs a measurement evenly except near its edges, as its NDF does (every
    facet counts once); a Hann window weighs its middle, which on a patchy measurement (top-1's
    middle has 1.8x the mean-square slope of the whole file) offsets every ring by the same
    factor that no tile carrying the whole file's slopes can match.
    """
    dx = check_dx(dx)
    dy = check_dy(dy, dx)
    tdx = dx if target_dx is None else check_dx(target_dx, name="target_dx")
    tdy = (tdx if target_dx is not None else dy) if target_dy is None else check_dy(target_dy, tdx)
    edges = metric_ring_edges(np.shape(h), dx, dy, np.shape(target_h), tdx, tdy, periodic=periodic,
                              target_periodic=target_periodic, n_rings=n_rings)
    _, a = radial_psd(h, dx=dx, dy=dy, periodic=periodic, q_edges=edges, window=window)
    _, b = radial_psd(target_h, dx=tdx, dy=tdy, periodic=target_periodic, q_edges=edges, window=window)
    ok = np.isfinite(a) & np.isfinite(b) & (a > 0) & (b > 0)
    if not ok.any():
        return math.nan
    d = np.log10(a[ok] / b[ok])
    return float(np.sqrt(np.mean(d * d)))


# --- autocorrelation ----------------------------------------------------------------------------
def acf_2d(h, *, dx: float = 1.0, dy: float | None = None, periodic: bool = True):
    """Mean-removed autocorrelation normalised to 1 at lag 0, shape ``(ny, nx)`` periodic
    (FFT order) or ``(2ny - 1, 2nx - 1)``-lag map (zero-padded, FFT order of the padded grid) for
    a non-periodic surface, where every lag is the mean over the pairs of *valid* points it joins.

    Returns ``(acf, lag_y, lag_x, pairs)``: lags in length units (``lag_y`` shape ``(My,)``,
    ``lag_x`` ``(Mx,)``) and the number of point pairs behind each lag.
    """
    a, valid, dx, dy = _prepare(h, dx, dy, periodic)
    ny, nx = a.shape
    if periodic:
        f = np.fft.fft2(a)
        num = np.fft.ifft2(f * np.conj(f)).real
        pairs = np.full(a.shape, float(a.size))
        my, mx = ny, nx
    else:
        my, mx = 2 * ny, 2 * nx
        f = np.fft.fft2(a, s=(my, mx))
        m = np.fft.fft2(valid.astype(np.float64), s=(my, mx))
        num = np.fft.ifft2(f * np.conj(f)).real
        pairs = np.rint(np.fft.ifft2(m * np.conj(m)).real)
    with np.errstate(invalid="ignore", divide="ignore"):
        acf = np.where(pairs > 0.5, num / np.maximum(pairs, 1.0), np.nan)
    acf = acf / acf[0, 0]
    return acf, np.fft.fftfreq(my) * my * dy, np.fft.fftfreq(mx) * mx * dx, pairs


def radial_acf(h, *, dx: float = 1.0, dy: float | None = None, periodic: bool = True):
    """Radially averaged :func:`acf_2d` over rings ``k - 1/2 <= r / d < k + 1/2`` with
    ``d = min(dx, dy)``, ``k = 0 .. `` up to half the shorter side. Returns ``(r, acf)``, ``r = k d``.
    Non-periodic: each lag weighs its number of valid pairs."""
    acf, ly, lx, pairs = acf_2d(h, dx=dx, dy=dy, periodic=periodic)
    dxc = check_dx(dx)
    d = min(dxc, check_dy(dy, dxc))
    ny, nx = np.shape(h)
    r_max = 0.5 * min(ny * check_dy(dy, dxc), nx * dxc)
    r = np.hypot(ly[:, None], lx[None, :])
    ring = np.rint(r / d).astype(np.int64).ravel()
    k_max = int(r_max / d)
    ok = (ring <= k_max) & np.isfinite(acf).ravel()
    w = pairs.ravel()[ok]
    sums = np.bincount(ring[ok], weights=acf.ravel()[ok] * w, minlength=k_max + 1)
    counts = np.bincount(ring[ok], weights=w, minlength=k_max + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        radial = np.where(counts > 0, sums / counts, np.nan)
    return np.arange(k_max + 1) * d, radial


def autocorrelation_length(h, *, dx: float = 1.0, dy: float | None = None, periodic: bool = True,
                           level: float = math.exp(-1.0)) -> float:
    """The contract's ``autocorrelation_length``: the lag (in the unit of ``dx``) at which the
    radially averaged, mean-removed, normalised autocorrelation (:func:`radial_acf`) first falls
    below ``level`` (1/e), linearly interpolated between the rings around it.

    ``periodic`` True for a periodic surface (circular ACF); False for a measurement: zero-padded,
    each lag averaged over the pairs of valid points only, so missing (NaN) points are skipped.
    NaN for a constant surface or when the ACF stays above ``level`` up to half the shorter side.
    """
    a = check_heightfield(h, allow_missing=True)
    vals = a[np.isfinite(a)]
    if not np.var(vals) > 0:
        return math.nan
    r, c = radial_acf(a, dx=dx, dy=dy, periodic=periodic)
    below = np.nonzero(c < level)[0]
    if below.size == 0:
        return math.nan
    k = int(below[0])
    if k == 0:
        return 0.0
    c0, c1 = c[k - 1], c[k]
    if not np.isfinite(c0):
        return float(r[k])
    return float(r[k - 1] + (c0 - level) / (c0 - c1) * (r[k] - r[k - 1]))


# --- ISO 25178 areal parameters -----------------------------------------------------------------
def _decay_lengths(acf, ly, lx, s: float, n_dir: int = 180):
    """Per direction (``n_dir`` over [0, 180) degrees), the first distance at which the 2-D ACF,
    sampled by nearest lag along the ray, falls below ``s``; NaN where it never does."""
    ny, nx = acf.shape
    dy = abs(ly[1]) if ny > 1 else 1.0
    dx = abs(lx[1]) if nx > 1 else 1.0
    step = min(dx, dy) * 0.5
    r_max = 0.5 * min(ny * dy, nx * dx)
    rs = np.arange(1, int(r_max / step) + 1) * step
    out = np.full(n_dir, np.nan)
    for i, ang in enumerate(np.radians(np.arange(n_dir) * 180.0 / n_dir)):
        iy = np.rint(rs * np.sin(ang) / dy).astype(np.int64) % ny
        ix = np.rint(rs * np.cos(ang) / dx).astype(np.int64) % nx
        vals = acf[iy, ix]
        hit = np.nonzero(vals < s)[0]
        if hit.size:
            out[i] = rs[hit[0]]
    return out


def areal_parameters(h, *, dx: float = 1.0, dy: float | None = None, periodic: bool = True,
                     s: float = 0.2) -> dict[str, float]:
    """ISO 25178 areal parameters of ``h`` (missing points skipped):

    - ``Sq`` root-mean-square height, ``Ssk`` skewness, ``Sku`` kurtosis (of the mean-removed heights);
    - ``Sdq`` root-mean-square gradient and ``Sdr`` developed interfacial area ratio
      (true area / projected area - 1), both from the contract's facets (periodic or open);
    - ``Sal`` autocorrelation length: the shortest distance, over directions, at which the ACF
      (:func:`acf_2d`) decays below ``s`` (0.2); ``Str`` texture aspect ratio: ``Sal`` over the
      longest such distance (NaN when the ACF stays above ``s`` along some direction).
    """
    from .geometry import facets

    a = check_heightfield(h, allow_missing=True)
    dx = check_dx(dx)
    dy = check_dy(dy, dx)
    z = a[np.isfinite(a)]
    z = z - z.mean()
    sq = float(np.sqrt(np.mean(z * z)))
    out = {"Sq": sq}
    out["Ssk"] = float(np.mean(z**3) / sq**3) if sq > 0 else math.nan
    out["Sku"] = float(np.mean(z**4) / sq**4) if sq > 0 else math.nan
    f = facets(a, boundary="periodic" if periodic else "open", dx=dx, dy=dy, allow_missing=not periodic)
    out["Sdq"] = float(np.sqrt(np.mean(f.s_x**2 + f.s_y**2)))
    out["Sdr"] = float(f.area.sum() / (f.area.size * 0.5 * dx * dy) - 1.0)
    acf, ly, lx, _ = acf_2d(a, dx=dx, dy=dy, periodic=periodic)
    acf = np.where(np.isfinite(acf), acf, 0.0)
    lengths = _decay_lengths(acf, ly, lx, s)
    out["Sal"] = float(np.nanmin(lengths)) if np.isfinite(lengths).any() else math.nan
    out["Str"] = float(out["Sal"] / np.max(lengths)) if np.all(np.isfinite(lengths)) else math.nan
    return out
