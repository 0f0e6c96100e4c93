"""G2 by ray casting (ndf2hf.g2): exact cases and Smith's two forms.

Tolerances: flat surface exactly 1 (all rays visible); wi = wo: the same rays, so equal to the
``<w, m>+^2 A``-weighted G1 of the same cast to rounding (1e-12); V-groove: as the G1 V-groove test,
the only error is the shadow edge's quadrature by the stratified points (<= 3e-3).
"""

import io
import math

import numpy as np
import pytest

from ndf2hf import g2 as G
from ndf2hf import masking as M
from ndf2hf.raycast import front_factor
from ndf2hf.directions import omega
from ndf2hf.surfaces import gaussian_heightfield
from ndf2hf.targets import BeckmannTarget, GGXTarget


def test_pairs_grid():
    p = G.g2_pairs((30.0, 60.0), phi_i_deg=(0.0, 270.0), dphi_deg=(0.0, 180.0))
    assert p.shape == (2 * 2 * 2 * 2, 4)
    assert set(np.round((p[:, 3] - p[:, 1]) % 360.0, 9)) == {0.0, 180.0}
    assert np.all((p[:, 3] >= 0) & (p[:, 3] < 360))


def test_flat_surface_gives_one():
    h = np.full((8, 10), 1.3)
    r = G.g2_table(h, GGXTarget(0.3), n_samples=2000)
    np.testing.assert_array_equal(r.table["g2_measured"], 1.0)
    np.testing.assert_allclose(r.table["g2_uncorrelated_own"], 1.0, rtol=1e-12)
    assert set(G.G2_CSV_COLUMNS + G.G2_EXTRA_COLUMNS) == set(r.table)


def test_equal_directions_give_the_same_weighted_g1():
    h = np.random.default_rng(3).random((10, 9)) * 2.0
    dirs = [(40.0, 0.0), (70.0, 45.0), (85.0, 200.0)]
    pairs = np.array([(t, p, t, p) for t, p in dirs])
    pts = M.sample_points(h.shape, n_samples=4000, rng=1)
    got = G.g2_measured(h, pairs, n_samples=4000, rng=1)
    vis = M.visibility
    from ndf2hf.geometry import facets

    f = facets(h, boundary="periodic")
    sx, sy = f.s_x[pts.facet], f.s_y[pts.facet]
    for k, (t, p) in enumerate(dirs):
        ff = front_factor(sx, sy, omega(t, p))
        w = ff * ff / np.sqrt(1 + sx * sx + sy * sy) * pts.weight  # A <w, m>+^2 up to dx^2 / 2
        v = vis(h, pts, t, p)
        assert got[k] == pytest.approx(np.sum(w[v]) / np.sum(w), abs=1e-12)
    assert got.min() < 0.7


@pytest.mark.parametrize("slope", [1.0, 2.0])
def test_v_groove_matches_v_cavity(slope):
    h = M.v_groove_heightfield(32, slope, 8)
    pairs = G.g2_pairs((20.0, 45.0, 60.0, 75.0), phi_i_deg=(0.0, 30.0, 180.0), dphi_deg=(0.0, 90.0, 180.0))
    r = G.g2_table(h, BeckmannTarget(slope), pairs=pairs, n_samples=16 * 2 * h.size)
    want = G.v_groove_g2(pairs, slope)
    ok = np.isfinite(want)
    np.testing.assert_allclose(r.table["g2_measured"][ok], want[ok], rtol=0, atol=3e-3)
    assert np.min(want[ok]) < 0.5
    # the V-cavity G2 at wi = wo is the V-cavity G1 weighted by <w, m>+^2: check the limit wo -> wi
    same = G.v_groove_g2([(60.0, 0.0, 60.0, 0.0)], slope)[0]
    assert same <= 1.0 and (slope * math.tan(math.radians(60)) <= 1 or same < 1)


def test_gaussian_surface_is_closer_to_height_correlated():
    h = gaussian_heightfield(128, rng=1, alpha=0.6, correlation_length=4.0)
    r = G.g2_table(h, BeckmannTarget(0.6), rng=0)
    assert r.g2_rmse_height_correlated_own < r.g2_rmse_uncorrelated_own
    assert r.g2_rmse_height_correlated < r.g2_rmse_uncorrelated
    m = r.metrics()
    assert m["g2_rmse_uncorrelated"] == r.g2_rmse_uncorrelated
    text = G.g2_to_csv(r, extra=False)
    import pandas as pd

    df = pd.read_csv(io.StringIO(text))
    assert tuple(df.columns) == G.G2_CSV_COLUMNS and len(df) == len(r.table["g2_measured"])


def test_analysis_g2_shares_the_cast():
    h = gaussian_heightfield(16, rng=2, alpha=0.5, correlation_length=2.0)
    pairs = G.g2_pairs((60.0, 75.0), phi_i_deg=(0.0,), dphi_deg=(0.0, 180.0))
    a = M.masking_analysis(h, GGXTarget(0.5), g2_pairs=pairs, n_samples=5000, rng=4)
    r = G.g2_table(h, GGXTarget(0.5), pairs=pairs, n_samples=5000, rng=4)
    for k in r.table:
        np.testing.assert_array_equal(a.g2.table[k], r.table[k])
    # cast: the 6 orientation directions (60 and 75 at phi 0 among them) and phi_o = 180 at 60, 75
    assert a.n_directions_cast == 6 + 2
    b = M.masking_analysis(h, GGXTarget(0.5), g2_pairs=pairs, n_samples=5000, rng=4, curves="raycast")
    for k in r.table:
        np.testing.assert_array_equal(b.g2.table[k], r.table[k])
    assert b.n_directions_cast == 18 * 3 + 2  # with the curve directions cast, phi_o = 180 only is new


def test_bad_pairs():
    with pytest.raises(ValueError):
        G.g2_measured(np.zeros((4, 4)), [(10.0, 0.0, 90.0, 0.0)])
    with pytest.raises(ValueError):
        G.g2_measured(np.zeros((4, 4)), [(10.0, 0.0, 20.0)])
