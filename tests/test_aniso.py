"""Anisotropic (stretched) matching: sliced optimal transport in stretched slope space.

Every NDF here is measured from the synthesised heightfield (periodic, so it is integrable by
construction): an improvement cannot come from the matched slopes alone.
"""

import numpy as np
import pytest
from scipy.special import erfinv

from ndf2hf import synthesize
from ndf2hf.metrics import evaluate, heldout_edges
from ndf2hf.ndf import histogram, uniform_edges
from ndf2hf.projection import facet_angles, projected_quantile_table
from ndf2hf.sliced_kernels import slice_step, slice_step_reference
from ndf2hf.targets import BeckmannTarget, GGXTarget


def iid_heldout_level(target, n, theta_bins, phi_bins, *, draws=3, seed=123, heldout_factor=4):
    """Mean held-out relative error of ``n`` i.i.d. facets drawn from a Beckmann or GGX ``target``'s slope
    distribution (projected area: every triangle has the same projected area), histogrammed with
    their true areas ``sqrt(1 + s^2)``, as :func:`ndf2hf.metrics.evaluate` measures a heightfield."""
    te, pe = uniform_edges(theta_bins, phi_bins)
    fte, fpe = heldout_edges(te, pe, heldout_factor)
    ft = target.ndf(fte, fpe).values
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(draws):
        if isinstance(target, GGXTarget):  # unit GGX, projected area: P(|u| <= r) = r^2 / (1 + r^2)
            q = rng.random(n)
            r = np.sqrt(q / (1.0 - q))
            a = rng.uniform(0.0, 2.0 * np.pi, n)
            sx, sy = target.alpha_x * r * np.cos(a), target.alpha_y * r * np.sin(a)
        else:
            sx = rng.normal(0.0, target.alpha_x / np.sqrt(2.0), n)
            sy = rng.normal(0.0, target.alpha_y / np.sqrt(2.0), n)
        th, ph = facet_angles(sx, sy)
        m = histogram(th, ph, np.sqrt(1.0 + sx * sx + sy * sy), fte, fpe)
        m /= m.sum()
        out.append(np.sum((m - ft) ** 2) / np.sum(ft ** 2))
    return float(np.mean(out))


def _heldout(r, target, theta_bins, phi_bins):
    te, pe = uniform_edges(theta_bins, phi_bins)
    return evaluate(r.heightfield, target, theta_edges=te, phi_edges=pe, boundary="periodic")["heldout_rel_error"]


@pytest.mark.parametrize("family", ["beckmann", "ggx"])
def test_projected_marginal_of_the_unit_lobes(family):
    # unit Beckmann slopes: u_x, u_y i.i.d. N(0, 1/2), so u . d has CDF (1 + erf(x)) / 2; unit GGX:
    # density 1 / (2 (1 + x^2)^(3/2)), CDF (1 + x / sqrt(1 + x^2)) / 2
    from scipy.special import erf

    from ndf2hf.projection import slope_distribution

    unit, exact = {"beckmann": (BeckmannTarget(1.0), lambda x: 0.5 * (1 + erf(x))),
                   "ggx": (GGXTarget(1.0), lambda x: 0.5 * (1 + x / np.sqrt(1 + x * x)))}[family]
    d = slope_distribution(unit, loss_ndf=unit.ndf(*uniform_edges(9, 1)), isotropic=True)
    cdf, x = projected_quantile_table(lambda q: np.tan(np.radians(d.theta_quantiles(q))))
    assert np.all(np.diff(cdf) >= 0) and np.all(np.diff(x) > 0)
    assert np.abs(cdf - exact(x)).max() < 1e-5


def test_slice_step_kernel_agrees_with_argsort_reference():
    rng = np.random.default_rng(0)
    n = 5000
    u = rng.normal(size=(n, 2))
    u[:7] = 0.0  # ties
    q = erfinv(2 * (np.arange(n) + 0.5) / n - 1)
    a, b = u.copy(), u.copy()
    slice_step(a, 0.6, -0.8, q)
    slice_step_reference(b, 0.6, -0.8, q)
    # the same set of points, each moved onto its rank's quantile (ties may swap, a negligible move)
    assert np.allclose(a, b, atol=1e-9)
    assert np.allclose(np.sort(0.6 * a[:, 0] - 0.8 * a[:, 1]), q, atol=1e-12)


def test_anisotropic_projection_is_deterministic_per_seed():
    tgt = BeckmannTarget(0.2, alpha_y=0.5)
    kw = dict(strategy="projection", resolution=48, projection_iters=6, theta_bins=9, phi_bins=8,
              boundary="periodic")
    a = synthesize(tgt, rng=3, **kw)
    b = synthesize(tgt, rng=3, **kw)
    c = synthesize(tgt, rng=4, **kw)
    assert a.info["matching"] == "sliced"
    assert np.array_equal(a.heightfield, b.heightfield)
    assert not np.array_equal(a.heightfield, c.heightfield)


def test_anisotropic_beckmann_at_256_beats_iid_samples_by_5x():
    """Held-out error (36 x 32 bins) of the periodic heightfield vs. the same number of i.i.d.
    facets: today's sliced matching is about 11x below (0.19e-3 vs 2.2e-3); the old per-sector
    rank matching was at 0.75x (1.6e-3)."""
    tgt = BeckmannTarget(0.2, alpha_y=0.5)
    r = synthesize(tgt, strategy="projection", resolution=256, boundary="periodic", theta_bins=9, phi_bins=8, rng=0)
    err = _heldout(r, tgt, 9, 8)
    iid = iid_heldout_level(tgt, 2 * 256 * 256, 9, 8)
    assert err < iid / 5, (err, iid)
    # still the right lobe along the right axes (Beckmann per-axis slope spread alpha / sqrt(2))
    from ndf2hf.geometry import facet_slopes

    sx, sy = facet_slopes(r.heightfield, boundary="periodic")
    assert np.isclose(np.std(sx), 0.2 / np.sqrt(2), rtol=0.01)
    assert np.isclose(np.std(sy), 0.5 / np.sqrt(2), rtol=0.01)


def test_anisotropic_ggx_keeps_the_sector_matching_by_default():
    tgt = GGXTarget(0.3, alpha_y=0.6)
    r = synthesize(tgt, strategy="projection", resolution=96, boundary="periodic", theta_bins=9, phi_bins=8, rng=1)
    assert r.info["matching"] == "stretched"
    assert r.loss < 1e-2 * r.initial_loss


def test_anisotropic_ggx_gaussianised_slices_beat_iid_samples(monkeypatch):
    """The experimental heavy-tail path: 4.9e-3 at 256^2 (seed 1) against an i.i.d. level of 1.18e-2
    (per-sector matching: 7.2e-3; plain slices: 1.09e-2)."""
    import ndf2hf.projection as projection

    monkeypatch.setattr(projection, "HEAVY_TAILS", "gaussianised")
    tgt = GGXTarget(0.3, alpha_y=0.6)
    r = synthesize(tgt, strategy="projection", resolution=256, boundary="periodic", theta_bins=9, phi_bins=8, rng=1)
    assert r.info["matching"] == "sliced_gaussianised"
    assert _heldout(r, tgt, 9, 8) < iid_heldout_level(tgt, 2 * 256 * 256, 9, 8) / 1.8


@pytest.mark.parametrize("seed", [0])
def test_isotropic_ggx_at_256_no_regression(seed):
    """The isotropic GGX path (theta-only rank matching) is not the sliced matcher: its held-out error
    stays where it was before the sliced matcher (1.525e-5 at seed 0)."""
    tgt = GGXTarget(0.5)
    r = synthesize(tgt, strategy="projection", resolution=256, boundary="periodic", rng=seed)
    assert r.info["matching"] == "theta"
    assert _heldout(r, tgt, 9, 1) < 1.53e-5


def test_anisotropic_beckmann_open_boundary_beats_iid_samples_by_2x():
    """Open boundary (Neumann integration): 2.0e-3 at 128^2 (the per-sector matching: 7.6e-3)."""
    tgt = BeckmannTarget(0.2, alpha_y=0.5)
    r = synthesize(tgt, strategy="projection", resolution=128, boundary="open", theta_bins=9, phi_bins=8, rng=0)
    te, pe = uniform_edges(9, 8)
    err = evaluate(r.heightfield, tgt, theta_edges=te, phi_edges=pe, boundary="open")["heldout_rel_error"]
    assert err < iid_heldout_level(tgt, 2 * 127 * 127, 9, 8) / 2
