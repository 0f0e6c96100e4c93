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
    "areal_parameters",
    "autocorrelation_length",
    "detrend",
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
