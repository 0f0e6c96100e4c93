"""Projection and hybrid solvers: rank matching, integration, consistency of what they report."""

import numpy as np
import pytest

from ndf2hf import measure_ndf, mse, synthesize
from ndf2hf.geometry import facet_slopes
from ndf2hf.metrics import evaluate
from ndf2hf.ndf import uniform_edges
from ndf2hf.projection import (edge_targets, facet_angles, integrate, rank_match, rank_match_stretched,
                               slope_distribution)
from ndf2hf.surfaces import autocorrelation_length, gaussian_heightfield
from ndf2hf.targets import BeckmannTarget, GGXTarget, HeightfieldTarget


@pytest.mark.parametrize("boundary", ["periodic", "open"])
def test_integration_recovers_a_heightfield_from_its_own_facets(boundary):
    h = np.random.default_rng(0).normal(size=(17, 12))
    sx, sy = facet_slopes(h, boundary=boundary, dx=0.5)
    u, v = edge_targets(sx, sy, h.shape, boundary, 0.5)
    back = integrate(u, v, h.shape, boundary, mean=h.mean())
    assert np.allclose(back, h, atol=1e-10)


def test_rank_matching_gives_exactly_the_target_quantiles_1d():
    tgt = GGXTarget(0.5)
    loss = tgt.ndf(*uniform_edges(9, 1))
    dist = slope_distribution(tgt, loss_ndf=loss, isotropic=True)
    sx, sy = facet_slopes(gaussian_heightfield(64, rng=1, alpha=0.3), boundary="periodic")
    mx, my = rank_match(sx, sy, dist)
    theta_new, phi_new = facet_angles(mx, my)
    n = sx.size
    want = dist.theta_quantiles((np.arange(n) + 0.5) / n)
    assert np.allclose(np.sort(theta_new), want, atol=1e-9)
    # each facet keeps its azimuth and its rank
    theta_old, phi_old = facet_angles(sx, sy)
    assert np.allclose(np.cos(np.radians(phi_new - phi_old)), 1.0)
    assert np.array_equal(np.argsort(theta_old, kind="stable"), np.argsort(theta_new, kind="stable"))
    # closed form of isotropic GGX in projected area: P(tan theta <= t) = t^2 / (alpha^2 + t^2)
    t = np.tan(np.radians(np.sort(theta_new)))
    q = (np.arange(n) + 0.5) / n
    # (away from the first fine bin, where piecewise-uniform-in-theta quantiles are coarse)
    sl = slice(n // 100, int(0.99 * n))
    assert np.allclose(t[sl], 0.5 * np.sqrt(q / (1 - q))[sl], rtol=2e-3)


def test_stretched_rank_matching_gives_target_radii_and_uniform_azimuths():
    sx, sy = facet_slopes(gaussian_heightfield(64, rng=2, alpha=0.3), boundary="periodic")
    n = sx.size

    def tan_q(q):
        return np.sqrt(-np.log1p(-q))  # unit Beckmann in projected area: |u|^2 ~ Exp(1)

    mx, my = rank_match_stretched(sx, sy, tan_q, 0.2, 0.5, n_sectors=4)
    u = np.hypot(mx / 0.2, my / 0.5)
    per = n // 4
    want = np.sort(np.concatenate([tan_q((np.arange(per) + 0.5) / per)] * 4))
    assert np.allclose(np.sort(u), want, atol=1e-12)
    ang = np.sort(np.arctan2(my / 0.5, mx / 0.2))
    assert np.allclose(ang, -np.pi + 2 * np.pi * (np.arange(n) + 0.5) / n, atol=1e-9)


def test_projection_reports_what_its_heightfield_measures():
    tgt = GGXTarget(0.5)
    r = synthesize(tgt, strategy="projection", resolution=96, projection_iters=30, rng=0, boundary="periodic")
    t = tgt.ndf(*uniform_edges(9, 1))
    m = measure_ndf(r.heightfield, boundary="periodic")
    assert np.isclose(r.loss, mse(m, t), rtol=0, atol=0)
    assert np.isclose(r.history.best_mse[-1], r.loss, rtol=1e-9)
    assert r.loss < 1e-2 * r.initial_loss
    ev = evaluate(r.heightfield, tgt, theta_edges=t.theta_edges, phi_edges=t.phi_edges, boundary="periodic")
    assert ev["heldout_rel_error"] < 1e-3
    assert r.n_iters == r.history.iteration[-1] and r.status in ("converged", "max_iterations")


def test_anisotropic_target_comes_out_anisotropic_in_the_right_axis():
    tgt = BeckmannTarget(0.2, alpha_y=0.5)
    r = synthesize(tgt, strategy="projection", resolution=96, projection_iters=30, phi_bins=8, rng=0,
                   boundary="periodic")
    sx, sy = facet_slopes(r.heightfield, boundary="periodic")
    # Beckmann slopes have per-axis spread alpha / sqrt(2): x (columns) 0.141, y (rows) 0.354
    assert np.isclose(np.std(sx), 0.2 / np.sqrt(2), rtol=0.05)
    assert np.isclose(np.std(sy), 0.5 / np.sqrt(2), rtol=0.05)
    swapped = BeckmannTarget(0.5, alpha_y=0.2).ndf(*uniform_edges(9, 8))
    m = measure_ndf(r.heightfield, theta_bins=9, phi_bins=8, boundary="periodic")
    assert mse(m, tgt.ndf(*uniform_edges(9, 8))) < 0.05 * mse(m, swapped)


def test_open_boundary_projection():
    tgt = BeckmannTarget(0.4)
    r = synthesize(tgt, strategy="projection", resolution=64, projection_iters=30, rng=1, boundary="open")
    assert r.heightfield.shape == (64, 64)
    assert r.loss < 1e-2 * r.initial_loss


def test_correlation_length_sets_surface_character_with_the_same_ndf():
    tgt = GGXTarget(0.5)
    fine = synthesize(tgt, strategy="projection", resolution=128, projection_iters=30, rng=0, correlation_length=2.0, boundary="periodic")
    smooth = synthesize(tgt, strategy="projection", resolution=128, projection_iters=30, rng=0, correlation_length=8.0, boundary="periodic")
    assert autocorrelation_length(smooth.heightfield) > 2 * autocorrelation_length(fine.heightfield)
    t = tgt.ndf(*uniform_edges(9, 1))
    for r in (fine, smooth):
        assert mse(measure_ndf(r.heightfield, boundary="periodic"), t) < 0.05


def test_projection_is_deterministic_per_seed():
    tgt = GGXTarget(0.3)
    a = synthesize(tgt, strategy="projection", resolution=48, projection_iters=10, rng=5, boundary="periodic")
    b = synthesize(tgt, strategy="projection", resolution=48, projection_iters=10, rng=5, boundary="periodic")
    assert np.array_equal(a.heightfield, b.heightfield)


def test_hybrid_guard_never_returns_worse_heldout_than_projection():
    tgt = GGXTarget(0.5)
    r = synthesize(tgt, strategy="hybrid", resolution=48, iterations=400_000, rng=0, guard_every=20_000, boundary="periodic")
    info = r.info
    assert info["heldout_rel_error_after_polish"] <= info["heldout_rel_error_after_projection"]
    t = tgt.ndf(*uniform_edges(9, 1))
    ev = evaluate(r.heightfield, tgt, theta_edges=t.theta_edges, phi_edges=t.phi_edges, boundary="periodic")
    assert np.isclose(ev["heldout_rel_error"], info["heldout_rel_error_after_polish"], rtol=1e-9)
    assert np.isclose(r.loss, ev["mse"], rtol=0, atol=0)
    assert r.n_iters == info["projection_iters"] + info["polish_moves"]


def test_projection_matches_a_heightfield_target():
    ref = gaussian_heightfield(64, rng=9, alpha=0.4)
    tgt = HeightfieldTarget(ref, boundary="periodic")
    r = synthesize(tgt, strategy="projection", resolution=64, projection_iters=30, rng=0, boundary="periodic")
    assert r.loss < 0.01 * r.initial_loss + 1e-3


@pytest.mark.parametrize("kw,match", [({"relaxation": 3.0}, "relaxation"), ({"correlation_length": 0}, "correlation_length")])
def test_projection_bad_options(kw, match):
    with pytest.raises(ValueError, match=match):
        synthesize(GGXTarget(0.5), strategy="projection", resolution=16, **kw)


def test_tabulated_2d_target_file_drives_the_projection(tmp_path):
    """A theta x phi table (CSV) of an anisotropic lobe: the projection matches it per phi sector."""
    from ndf2hf.targets import TabulatedTarget

    table = BeckmannTarget(0.2, alpha_y=0.5).ndf(*uniform_edges(18, 8))
    table.to_csv(tmp_path / "aniso.csv")
    tgt = TabulatedTarget.from_csv(tmp_path / "aniso.csv")
    r = synthesize(tgt, strategy="projection", resolution=96, projection_iters=30, theta_bins=18, phi_bins=8, rng=0,
                   boundary="periodic")
    assert r.info["matching"] == "polar"
    m = measure_ndf(r.heightfield, theta_bins=18, phi_bins=8, boundary="periodic")
    assert mse(m, table) < 0.02 * r.initial_loss
    sx, sy = facet_slopes(r.heightfield, boundary="periodic")
    # the table's anisotropy, along y (smeared by its 45-degree phi bins, within which azimuths are uniform)
    assert np.std(sy) > 1.5 * np.std(sx)
