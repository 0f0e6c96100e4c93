"""strategy spectral: the NDF and the power spectrum together."""

from __future__ import annotations

import os

import numpy as np
import pytest

from ndf2hf import statistics as S
from ndf2hf.metrics import evaluate
from ndf2hf.ndf import uniform_edges
from ndf2hf.spectral import SpectralOptions, spectral, target_psd
from ndf2hf.targets import BeckmannTarget, GGXTarget, HeightfieldTarget, MeasuredTarget
from ndf2hf.surfaces import gaussian_heightfield

from pipeline_support import TOPOGRAPHY_DIR

DATA = str(TOPOGRAPHY_DIR)


def test_options_have_one_default_each_and_are_checked():
    o = SpectralOptions()
    assert o.alternations > 0 and o.hurst is None
    with pytest.raises(AttributeError):
        o.alternations = 3  # frozen
    for bad in ({"alternations": -1}, {"hurst": 1.5}, {"correlation_length": 0}, {"ndf_steps": 0},
                {"rtol": 2}, {"patience": True}, {"acl_rings": -1}, {"acl_max_scale": 0.5},
                {"lattice_max_levels": float("nan")}, {"lattice_sweeps": 1.5}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            SpectralOptions(**bad)
    with pytest.raises(ValueError, match="hurst"):
        spectral(GGXTarget(0.3), resolution=8, hurst=-0.1)


def test_same_seed_same_heightfield_and_callback_stops():
    a = spectral(BeckmannTarget(0.3), resolution=32, alternations=5, rng=3, boundary="periodic")
    b = spectral(BeckmannTarget(0.3), resolution=32, alternations=5, rng=3, boundary="periodic")
    np.testing.assert_array_equal(a.heightfield, b.heightfield)
    assert a.strategy == "spectral" and a.info["psd_source"] == "model" and a.heightfield.shape == (32, 32)
    seen = []
    c = spectral(BeckmannTarget(0.3), resolution=32, alternations=50, rtol=0, rng=3, boundary="periodic",
                 callback=lambda s: seen.append(s.iteration) or s.iteration >= 2)
    assert c.status == "callback" and seen == [1, 2]


@pytest.mark.parametrize("hurst", [None, 0.8])
def test_analytic_target_keeps_model_correlation(hurst):
    ell = 6.0
    r = spectral(GGXTarget(0.4), resolution=128, alternations=20, correlation_length=ell, hurst=hurst, rng=1, boundary="periodic")
    ev = evaluate(r.heightfield, GGXTarget(0.4), theta_edges=uniform_edges(9, 1)[0],
                  phi_edges=uniform_edges(9, 1)[1], boundary="periodic")
    assert ev["heldout_rel_error"] < 5e-3
    if hurst is None:  # Gaussian ACF exp(-r^2/l^2) falls to 1/e at r = l
        assert S.autocorrelation_length(r.heightfield) == pytest.approx(ell, rel=0.25)


def test_heightfield_target_psd_is_its_own():
    h = gaussian_heightfield(64, rng=4, correlation_length=5)
    t = HeightfieldTarget(h, boundary="periodic")
    c, src = target_psd(t, (64, 64), dx=1.0, dy=1.0)
    assert src == "measured"
    np.testing.assert_allclose(c[1:4, 1:4] / c[1, 1], (np.abs(np.fft.fft2(h - h.mean())) ** 2)[1:4, 1:4]
                               / np.abs(np.fft.fft2(h - h.mean()))[1, 1] ** 2, rtol=1e-10)


@pytest.mark.skipif(not os.path.exists(os.path.join(DATA, "di-3.di")), reason="shared data missing")
def test_measured_target_ndf_psd_and_acf_together():
    t = MeasuredTarget.from_file(os.path.join(DATA, "di-3.di"))
    theta_max = float(np.ceil(np.quantile(t.facets.theta_m, 0.99) * 10) / 10)
    te, pe = uniform_edges(9, 1, theta_max=theta_max)
    r = spectral(t, resolution=256, theta_edges=te, phi_edges=pe, alternations=40, rng=1, boundary="periodic")
    assert (r.info["dx"], r.info["dy"]) == (t.dx, t.dy)  # the measurement's spacing by default
    ev = evaluate(r.heightfield, t, theta_edges=te, phi_edges=pe, boundary="periodic", dx=t.dx, dy=t.dy)
    assert ev["heldout_rel_error"] <= 1e-4
    assert r.info["psd_log_rmse"] <= 0.1  # the goal (Hann-windowed measurement, the logged metric)
    # the same tile against the evenly weighted (Tukey-windowed) measurement PSD: within the goal
    assert S.psd_log_rmse(r.heightfield, t.heightfield, t.dx, t.dy, target_periodic=False, window="tukey") <= 0.1
    la = S.autocorrelation_length(r.heightfield, dx=t.dx, dy=t.dy, periodic=True)
    lt = S.autocorrelation_length(t.heightfield, dx=t.dx, dy=t.dy, periodic=False)
    assert abs(la / lt - 1) <= 0.05
    assert r.info["acl_target"] == pytest.approx(lt)


@pytest.mark.skipif(not os.path.exists(os.path.join(DATA, "top-1.top")), reason="shared data missing")
def test_low_wavenumber_power_gives_the_measured_autocorrelation_length():
    """top-1: a periodic tile with the measurement's own periodogram has a 27 % shorter (circular)
    autocorrelation length than the measurement's zero-padded one; scaling the power below |k| = 3
    fixes it, and the whole solve keeps it along with the NDF."""
    from ndf2hf.spectral import fit_low_power, spectrum_acl

    t = MeasuredTarget.from_file(os.path.join(DATA, "top-1.top"))
    lt = S.autocorrelation_length(t.heightfield, dx=t.dx, dy=t.dy, periodic=False)
    c, _ = target_psd(t, (256, 256), dx=t.dx, dy=t.dy)
    assert spectrum_acl(c, t.dx, t.dy) < 0.8 * lt
    fitted, info = fit_low_power(c, t, dx=t.dx, dy=t.dy, acl_rings=3.0, max_scale=10.0)
    assert 1.0 < info["acl_scale"] < 10.0 and spectrum_acl(fitted, t.dx, t.dy) == pytest.approx(lt, rel=1e-3)
    k = np.hypot(*np.meshgrid(np.fft.fftfreq(256) * 256, np.fft.fftfreq(256) * 256, indexing="ij"))
    np.testing.assert_array_equal(fitted[k >= 3], c[k >= 3])  # the band psd_log_rmse compares is kept
    te, pe = uniform_edges(9, 1, theta_max=t.theta_quantile(0.99))
    r = spectral(t, resolution=256, theta_edges=te, phi_edges=pe, alternations=40, rng=1, boundary="periodic")
    la = S.autocorrelation_length(r.heightfield, dx=t.dx, dy=t.dy, periodic=True)
    assert abs(la / lt - 1) <= 0.10
    ev = evaluate(r.heightfield, t, theta_edges=te, phi_edges=pe, boundary="periodic", dx=t.dx, dy=t.dy)
    assert ev["heldout_rel_error"] <= 1e-4  # on the file's height lattice (smooth output: 9e-4)
    assert "lattice_quantum" in r.info
