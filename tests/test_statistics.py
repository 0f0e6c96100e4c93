"""Surface statistics (ndf2hf.statistics) against slow plain-NumPy references and SurfaceTopography."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ndf2hf import statistics as S
from ndf2hf import surfaces


def _slow_zero_padded_acf(h):
    """ACF by explicit lag loops over valid pairs only (mean-removed over the valid points)."""
    ny, nx = h.shape
    ok = np.isfinite(h)
    a = np.where(ok, h - h[ok].mean(), 0.0)
    out = {}
    for ty in range(-(ny - 1), ny):
        for tx in range(-(nx - 1), nx):
            y0, y1 = max(0, -ty), min(ny, ny - ty)
            x0, x1 = max(0, -tx), min(nx, nx - tx)
            p = a[y0:y1, x0:x1] * a[y0 + ty:y1 + ty, x0 + tx:x1 + tx]
            m = ok[y0:y1, x0:x1] & ok[y0 + ty:y1 + ty, x0 + tx:x1 + tx]
            if m.sum():
                out[(ty, tx)] = (p[m].sum() / m.sum(), m.sum())
    c0 = out[(0, 0)][0]
    return {k: (v / c0, n) for k, (v, n) in out.items()}


def test_zero_padded_acf_matches_slow_reference():
    rng = np.random.default_rng(2)
    h = rng.normal(size=(9, 11)).cumsum(axis=1)
    h[2, 3] = h[7, 8] = np.nan
    acf, ly, lx, pairs = S.acf_2d(h, dx=0.5, dy=2.0, periodic=False)
    ref = _slow_zero_padded_acf(h)
    for (ty, tx), (v, n) in ref.items():
        iy, ix = ty % acf.shape[0], tx % acf.shape[1]
        assert ly[iy] == pytest.approx(ty * 2.0) and lx[ix] == pytest.approx(tx * 0.5)
        assert pairs[iy, ix] == n
        assert acf[iy, ix] == pytest.approx(v, abs=1e-10)


def test_autocorrelation_length_periodic_and_measured():
    h = surfaces.gaussian_heightfield(128, rng=1, correlation_length=8)
    assert S.autocorrelation_length(h) == pytest.approx(8.0, rel=0.25)  # the generator's length
    assert S.autocorrelation_length(h, dx=0.5) == pytest.approx(0.5 * S.autocorrelation_length(h))
    # a measurement (zero-padded) of a long-correlated field, with missing points, stays close
    m = h.copy()
    m[np.random.default_rng(3).random(m.shape) < 0.01] = np.nan
    a = S.autocorrelation_length(m, periodic=False)
    b = S.autocorrelation_length(h, periodic=False)
    assert a == pytest.approx(b, rel=0.02) and b == pytest.approx(S.autocorrelation_length(h), rel=0.1)
    assert math.isnan(S.autocorrelation_length(np.ones((8, 8))))
    with pytest.raises(ValueError, match="periodic"):
        S.autocorrelation_length(m, periodic=True)


def test_psd_log_rmse_properties():
    h = surfaces.gaussian_heightfield(64, rng=5, correlation_length=3)
    assert S.psd_log_rmse(h, h, 1.0, target_periodic=True) == 0.0
    assert S.psd_log_rmse(10 * h, h, 1.0, target_periodic=True) == pytest.approx(2.0)
    # Parseval: the 2-D PSD sums to the variance
    c, qy, qx = S.psd_2d(h, dx=0.3, dy=0.7)
    var = np.sum(c) * (qy[1] - qy[0]) * (qx[1] - qx[0]) / (2 * np.pi) ** 2
    assert var == pytest.approx(np.var(h), rel=1e-10)
    # a rotated copy (x <-> y, spacing swapped) has the same radial PSD
    assert S.psd_log_rmse(h.T, h, 1.0, target_periodic=True) < 0.1
    with pytest.raises(ValueError, match="common band"):
        S.psd_log_rmse(h, h, 1.0, target_dx=1000.0, target_periodic=True)


def test_psd_windows_agree_on_a_stationary_surface_and_differ_on_a_patchy_one():
    h = surfaces.gaussian_heightfield(128, rng=9, correlation_length=3)
    args = dict(target_periodic=False)
    # a stationary surface: both windows estimate the same PSD (within the estimator's scatter)
    assert S.psd_log_rmse(h, h, 1.0, window="tukey", **args) < 0.15
    assert S.psd_log_rmse(h, h, 1.0, window="hann", **args) < 0.15
    # rough in the middle, smooth around it: Hann sees the middle, Tukey the whole surface
    y, x = np.mgrid[0:128, 0:128]
    patchy = h * np.where(np.hypot(x - 64, y - 64) < 32, 2.0, 0.5)
    even = h * np.sqrt(np.mean(np.where(np.hypot(x - 64, y - 64) < 32, 4.0, 0.25)))  # the same mean square
    assert S.psd_log_rmse(even, patchy, 1.0, **args) < S.psd_log_rmse(even, patchy, 1.0, window="hann", **args)
    assert S.psd_log_rmse(even, patchy, 1.0, **args) == S.psd_log_rmse(even, patchy, 1.0, window="tukey", **args)
    with pytest.raises(ValueError, match="window"):
        S.psd_2d(h, periodic=False, window="kaiser")


def test_areal_parameters_against_definitions_and_surfacetopography():
    h = surfaces.gaussian_heightfield((48, 64), rng=7, alpha=0.4, correlation_length=5)
    dx, dy = 0.5, 0.25
    p = S.areal_parameters(h, dx=dx, dy=dy)
    z = h - h.mean()
    assert p["Sq"] == pytest.approx(np.sqrt(np.mean(z**2)))
    assert p["Ssk"] == pytest.approx(np.mean(z**3) / p["Sq"] ** 3)
    assert p["Sku"] == pytest.approx(np.mean(z**4) / p["Sq"] ** 4)
    gx = (np.roll(h, -1, axis=1) - h) / dx
    gy = (np.roll(h, -1, axis=0) - h) / dy
    assert p["Sdq"] == pytest.approx(np.sqrt(np.mean(gx**2) + np.mean(gy**2)))
    assert 0 < p["Sdr"] < p["Sdq"] ** 2 / 2 + 1e-12
    assert 0 < p["Str"] <= 1 and p["Sal"] > 0
    st = pytest.importorskip("SurfaceTopography")
    t = st.Topography(h.T, physical_sizes=(64 * dx, 48 * dy), periodic=True)
    assert p["Sq"] == pytest.approx(t.rms_height_from_area(), rel=1e-10)
    assert p["Sdq"] == pytest.approx(t.rms_gradient(), rel=0.05)


def test_str_of_an_anisotropic_surface():
    h = surfaces.gaussian_heightfield(96, rng=2, alpha=0.2, alpha_y=0.8, correlation_length=6)
    iso = surfaces.gaussian_heightfield(96, rng=2, correlation_length=6)
    assert S.areal_parameters(h)["Str"] < S.areal_parameters(iso)["Str"]
