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
                {"lattice_max_levels": float("nan")}, {"lattice_sweeps": 1.5}, {"ring_match": "yes"},
                {"ring_passes": -1}, {"ring_gain": 0.0}, {"ring_gain": 1.5}, {"lattice_anneal_sweeps": -1},
                {"lattice_t_start": 0.0}, {"lattice_t_end": 100.0}):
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


def _ring_means_reference(psd, dx, dy, edges):
    """Plain loops: the mean of ``psd`` over the modes of each ring ``edges[i] <= |q| < edges[i+1]``."""
    ny, nx = psd.shape
    sums, counts = np.zeros(edges.size - 1), np.zeros(edges.size - 1)
    for iy in range(ny):
        qy = 2 * np.pi * (iy if iy < (ny + 1) // 2 else iy - ny) / (ny * dy)
        for ix in range(nx):
            qx = 2 * np.pi * (ix if ix < (nx + 1) // 2 else ix - nx) / (nx * dx)
            q = (qx * qx + qy * qy) ** 0.5
            for i in range(edges.size - 1):
                if q > 0 and edges[i] <= q < edges[i + 1]:
                    sums[i] += psd[iy, ix]
                    counts[i] += 1
    return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def _striped_target(shape=(144, 192), rng=0):
    """A measurement whose power is mostly on the k_y = 0 line (heights varying along x), as plu-1's."""
    g = np.random.default_rng(rng)
    ny, nx = shape
    line = np.cumsum(g.normal(size=nx))
    noise = np.cumsum(np.cumsum(g.normal(size=shape), axis=0), axis=1) * 0.002
    return MeasuredTarget(np.broadcast_to(line, shape) + noise, dx=1.0)


def test_match_rings_gives_the_measured_ring_means_on_another_grid():
    """An anisotropic measurement (power on the k_y = 0 line) 3 x 2.25 times the tile: the tile's own
    periodogram has its axis modes in other rings than the measurement's, so its ring means are off
    ring by ring; after match_rings a tile with that spectrum has the measurement's radially averaged
    PSD up to one factor (every ring), checked with plain loops and with psd_log_rmse itself."""
    from ndf2hf.spectral import match_rings

    t = _striped_target()
    shape = (64, 64)
    c, src = target_psd(t, shape, dx=1.0, dy=1.0)
    assert src == "measured"
    out, info = match_rings(c, t, dx=1.0, dy=1.0, periodic=True)
    edges = S.metric_ring_edges(shape, 1.0, 1.0, t.heightfield.shape, 1.0, 1.0, periodic=True,
                                target_periodic=False)
    _, want = S.radial_psd(t.heightfield, dx=1.0, periodic=False, q_edges=edges, window=S.METRIC_WINDOW)
    ok = np.isfinite(want) & np.isfinite(_ring_means_reference(c, 1.0, 1.0, edges))
    before = np.log10(_ring_means_reference(c, 1.0, 1.0, edges)[ok] / want[ok])
    after = np.log10(_ring_means_reference(out, 1.0, 1.0, edges)[ok] / want[ok])
    assert np.std(before) > 0.2 and np.std(after) < 1e-9
    assert info["ring_factor_max"] > 3.0
    assert np.all(out <= c * (1 + 1e-12))  # only lowered: the largest ring factor is 1
    np.testing.assert_array_equal(out, out[(-np.arange(64)) % 64][:, (-np.arange(64)) % 64])  # still symmetric
    # a zero-phase tile with that spectrum (|FFT|^2 = out, PSD out / (64 * 64)): the metric sees
    # only the overall factor, in every ring
    tile = np.fft.ifft2(np.sqrt(out)).real
    rmse = S.psd_log_rmse(tile, t.heightfield, 1.0, periodic=True, target_periodic=False)
    assert rmse == pytest.approx(abs(np.mean(after) - np.log10(64 * 64)), abs=1e-9)
    # a target without a heightfield, or without a common band, is left alone
    assert match_rings(c, BeckmannTarget(0.3), dx=1.0, dy=1.0)[0] is c


@pytest.mark.skipif(not os.path.exists(os.path.join(DATA, "plu-1.plu")), reason="shared data missing")
def test_plu1_spectral_meets_the_three_goals():
    """Issue 12, item 3 on plu-1 (768 x 576, power on the k_x axis) at 256^2 periodic: held-out
    <= 1e-4, psd_log_rmse <= 0.1 (0.41 before the spectrum was matched ring by ring), ACF length
    within 10 %."""
    t = MeasuredTarget.from_file(os.path.join(DATA, "plu-1.plu"))
    te, pe = uniform_edges(9, 1, theta_max=t.theta_quantile(0.99))
    r = spectral(t, resolution=256, boundary="periodic", theta_edges=te, phi_edges=pe, alternations=60, rng=0)
    h = r.heightfield
    ev = evaluate(h, t, theta_edges=te, phi_edges=pe, boundary="periodic", dx=t.dx, dy=t.dy)
    assert ev["heldout_rel_error"] <= 1e-4
    assert r.info["psd_log_rmse"] == S.psd_log_rmse(h, t.heightfield, t.dx, t.dy, periodic=True,
                                                    target_periodic=False) <= 0.1
    assert r.info["ring_passes"] == SpectralOptions().ring_passes and r.info["ring_factor_max"] > 10
    la = S.autocorrelation_length(h, dx=t.dx, dy=t.dy, periodic=True)
    lt = S.autocorrelation_length(t.heightfield, dx=t.dx, dy=t.dy, periodic=False)
    assert abs(la / lt - 1) <= 0.10
