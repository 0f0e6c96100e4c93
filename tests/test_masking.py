"""Masking (ndf2hf.masking): the ray-casting kernel against its reference, exact cases, Smith G1.

Tolerances, and why:

- kernel vs reference: both are exact for the triangulated surface (the kernel checks the
  piecewise-linear height difference at every cell-edge and diagonal crossing, the reference
  intersects every reachable triangle); they can only disagree on rays that graze an edge to
  within ~1e-10, which random real heights do not produce. So decisions must be identical.
- flat surface and ``theta_i = 0``: exactly 1 (all rays visible, sums taken in one pass).
- V-groove: the triangulation is exact, so the only error is the quadrature of each partially
  shadowed facet's visible fraction by 4 stratified points per triangle; the shadow edge is a line
  along the grooves, and the points' x-positions are spread by the R2 sequence, giving errors of
  at most ~1.6e-3 over the cases below. Tolerance 3e-3.
- closed forms vs quadrature: the quadrature (16-node Gauss-Legendre on 5-degree pieces, split at
  the clipping angle and at tan(theta_m) = 2^k; 192 azimuth nodes on the front-facing arc) agrees
  to ~1e-9 (2e-6 for a 10:1 anisotropy); tolerance 1e-6, below the brief's 1e-4.
- Gaussian surface vs Smith-Beckmann: the measured G1 converges to Smith's G1 of the surface's own
  NDF (Heitz's projected-area identity), so the difference is the finite sample's departure from
  Beckmann (and a -0.03 correlation of s_x, s_y within a triangle) plus sampling error; observed
  <= 0.5% up to 70 degrees over three surfaces (<= 1.5% at 85). Tolerance 2% relative; against
  the exact identity value (sampling error only, observed ~2e-4) 2e-3.
"""

import io
import math

import numpy as np
import pytest

from ndf2hf import masking as M
from ndf2hf.ndf import uniform_edges
from ndf2hf.surfaces import gaussian_heightfield
from ndf2hf.targets import BeckmannTarget, GGXTarget, HeightfieldTarget, TabulatedTarget

THETAS = np.arange(0.0, 86.0, 5.0)


@pytest.fixture(scope="module")
def rough():
    """A small, very rough random field (lots of masking), not square, to catch x/y mix-ups."""
    return np.random.default_rng(11).random((9, 12)) * 3.0


# --- kernel vs reference ------------------------------------------------------------------------
@pytest.mark.parametrize("rng", [None, 3])
def test_kernel_matches_reference_decisions(rough, rng):
    dx = 0.7
    pts = M.sample_points(rough.shape, n_samples=2 * rough.size, rng=rng)  # 1 point per triangle
    dirs = [(0, 0), (35, 10), (60, 77), (75, 200), (85, 300), (45, 45), (50, 90), (70, 180), (80, 270),
            (65, -30)]
    n_occ = 0
    for th, ph in dirs:
        got = M.visibility(rough, pts, th, ph, dx=dx)
        ref = M.visibility_reference(rough, pts, th, ph, dx=dx)
        np.testing.assert_array_equal(got, ref, err_msg=f"direction ({th}, {ph})")
        n_occ += int(np.sum(~got))
    assert n_occ > 500  # the comparison exercised many occluded and back-facing points


def test_kernel_matches_reference_long_rays_wrapping():
    """Tall field, grazing directions: rays wrap around the 6x5 field several times."""
    h = np.random.default_rng(4).random((5, 6)) * 4.0
    pts = M.sample_points(h.shape, n_samples=4 * 2 * h.size, rng=1)
    dirs = np.array([(80, 20), (85, 133), (84, 250), (70, 0), (82, 90)])
    got = M.masking_measurement(h, dirs, points=pts).g1
    ref = M.masking_measured_reference(h, dirs, points=pts)
    np.testing.assert_array_equal(got, ref)
    for th, ph in dirs:
        np.testing.assert_array_equal(M.visibility(h, pts, th, ph), M.visibility_reference(h, pts, th, ph))


def test_threads_do_not_change_the_result():
    h = gaussian_heightfield(64, rng=2, alpha=0.6, correlation_length=3.0)
    pts = M.sample_points(h.shape, n_samples=16 * 2 * h.size)  # 131072 points: several chunks
    dirs = np.array([(70.0, 30.0), (80.0, 200.0)])
    a = M.masking_measurement(h, dirs, points=pts, workers=1)
    b = M.masking_measurement(h, dirs, points=pts, workers=3)
    np.testing.assert_array_equal(a.g1, b.g1)
    for th, ph in dirs:
        np.testing.assert_array_equal(M.visibility(h, pts, th, ph, workers=1), M.visibility(h, pts, th, ph, workers=4))


# --- exact cases --------------------------------------------------------------------------------
@pytest.mark.parametrize("level, dx", [(0.0, 1.0), (3.7, 0.3)])
def test_flat_surface_is_fully_visible(level, dx):
    h = np.full((16, 12), level)
    dirs = M.direction_grid(THETAS, [0, 30, 45, 90, 180, 251])
    assert np.array_equal(M.masking_measured(h, dirs, dx=dx), np.ones(len(dirs)))
    assert np.array_equal(M.masking_measured(h, dirs, dx=dx, rng=5, n_samples=1000), np.ones(len(dirs)))
    m = M.masking_measurement(h, dirs, dx=dx)
    np.testing.assert_allclose(m.visible_projected, np.cos(np.radians(dirs[:, 0])), rtol=1e-12)


def test_normal_incidence_is_exactly_one(rough):
    dirs = np.array([(0.0, 0.0), (0.0, 123.0)])
    assert np.array_equal(M.masking_measured(rough, dirs, n_samples=5000, rng=1), [1.0, 1.0])
    assert np.array_equal(M.masking_measured_reference(rough, dirs), [1.0, 1.0])
    assert np.array_equal(M.smith_g1_heightfield(rough, 0.0, [0.0, 90.0]), [1.0, 1.0])


@pytest.mark.parametrize("slope, period", [(1.0, 16), (0.5, 8), (2.0, 32), (1.5, 4)])
def test_v_groove_matches_v_cavity(slope, period):
    h = M.v_groove_heightfield(64, slope, period)
    sx = np.diff(np.concatenate([h[0], h[0, :1]]))
    assert np.allclose(np.abs(sx), slope) and np.all(h == h[:1])  # exactly representable
    # across the grooves (0, 180), oblique (30) and along them (90: nothing masked)
    dirs = M.direction_grid(THETAS, [0, 30, 90, 180])
    got = M.masking_measured(h, dirs, n_samples=4 * 2 * h.size)
    want = M.v_groove_g1(dirs[:, 0], dirs[:, 1], slope)
    np.testing.assert_allclose(got, want, rtol=0, atol=3e-3)
    assert np.min(want) < 0.5 or slope < 1  # real masking was tested
    # the normalisation: the V-cavity model is Smith's formula on the groove's two-facet NDF
    np.testing.assert_allclose(M.smith_g1_heightfield(h, dirs[:, 0], dirs[:, 1]), want, rtol=0, atol=1e-12)


def test_v_groove_closed_form():
    t = np.array([0.0, 20.0, 45.0, 60.0, 80.0])
    s = 1.0
    # across the grooves: G1 = 1 while slope tan(theta) <= 1, then 2 / (1 + slope tan(theta))
    want = np.where(s * np.tan(np.radians(t)) <= 1, 1.0, 2.0 / (1.0 + s * np.tan(np.radians(t))))
    np.testing.assert_allclose(M.v_groove_g1(t, 0.0, s), want, rtol=1e-12)
    np.testing.assert_allclose(M.v_groove_g1(t, 180.0, s), want, rtol=1e-12)
    np.testing.assert_allclose(M.v_groove_g1(t, 90.0, s), 1.0)


def test_heitz_constraint_on_random_surface(rough):
    """The visible projected area equals cos(theta_i) (up to sampling) and G1 the facet identity."""
    dirs = M.direction_grid([20, 45, 60, 75, 85], [0, 70, 200])
    m = M.masking_measurement(rough, dirs, n_samples=64 * 2 * rough.size, rng=0)
    np.testing.assert_allclose(m.visible_projected, m.cos_theta, rtol=0, atol=0.01)
    exact = M.smith_g1_heightfield(rough, dirs[:, 0], dirs[:, 1])
    np.testing.assert_allclose(m.g1, exact, rtol=0, atol=0.02)
    assert np.min(exact) < 0.4


# --- Smith G1 -----------------------------------------------------------------------------------
TARGETS = [BeckmannTarget(0.3), BeckmannTarget(0.5, 0.2), GGXTarget(0.3), GGXTarget(0.6, 0.15)]


@pytest.mark.parametrize("target", TARGETS, ids=repr)
def test_closed_forms_match_numerical(target):
    th, ph = np.meshgrid(THETAS, [0.0, 45.0, 90.0, 300.0], indexing="ij")
    closed = M.smith_g1(target, th, ph)
    num = M.smith_g1_numerical(target.D, th, ph)
    assert closed.shape == th.shape
    np.testing.assert_allclose(closed, num, rtol=0, atol=1e-6)
    np.testing.assert_allclose(M.smith_g1_numerical(target.D, th[::3], ph[::3], normalize=False), closed[::3],
                               rtol=0, atol=1e-6)
    assert np.all(closed[0] == 1.0) and np.all(np.diff(closed, axis=0) <= 1e-15)
    # a binned density (1 x 5 degree bins) approximates it: piecewise constant within bins, the
    # error grows towards grazing incidence (observed <= 3.3e-3 at 85 degrees, anisotropic)
    ndf = target.ndf(*uniform_edges(90, 72))
    np.testing.assert_allclose(M.smith_g1(ndf, th, ph), closed, rtol=0, atol=5e-3)
    np.testing.assert_allclose(M.smith_g1(TabulatedTarget(ndf), th[:15], ph[:15]), closed[:15], rtol=0, atol=1e-3)


def test_closed_form_values():
    # Beckmann at a = 1 / (alpha tan theta) = 1
    alpha = 0.5
    theta = math.degrees(math.atan(1.0 / alpha))
    lam = (math.erf(1.0) - 1.0) / 2.0 + math.exp(-1.0) / (2.0 * math.sqrt(math.pi))
    assert M.smith_g1_beckmann(theta, 0.0, alpha) == pytest.approx(1.0 / (1.0 + lam), rel=1e-14)
    # GGX at alpha tan theta = 1: Lambda = (sqrt(2) - 1) / 2
    assert M.smith_g1_ggx(theta, 0.0, alpha) == pytest.approx(2.0 / (1.0 + math.sqrt(2.0)), rel=1e-14)
    # anisotropic: phi = 90 uses alpha_y
    assert M.smith_g1_ggx(theta, 90.0, 0.1, alpha) == pytest.approx(M.smith_g1_ggx(theta, 0.0, alpha), rel=1e-12)


def test_smith_heightfield_target_is_the_fine_bin_limit():
    h = gaussian_heightfield(64, rng=5, alpha=0.5, correlation_length=4.0)
    tgt = HeightfieldTarget(h, boundary="periodic")
    th, ph = np.array([30.0, 60.0, 80.0]), np.array([0.0, 45.0, 100.0])
    exact = M.smith_g1(tgt, th, ph)
    np.testing.assert_array_equal(exact, M.smith_g1_heightfield(h, th, ph))
    np.testing.assert_allclose(M.smith_g1(tgt, th, ph, bins=(180, 72)), exact, rtol=0, atol=2e-3)


# --- Gaussian surface vs Smith-Beckmann --------------------------------------------------------
def test_gaussian_surface_matches_smith_beckmann():
    alpha = 0.5
    h = gaussian_heightfield(256, rng=0, alpha=alpha, correlation_length=6.0)
    c = M.masking_curves(h, BeckmannTarget(alpha), theta_deg=np.arange(0, 71, 10), phi_deg=(0, 45, 90))
    assert c["shape"] == (8, 3) and c["measured"].shape == (24,)
    np.testing.assert_allclose(c["measured"], c["smith"], rtol=0.02)
    np.testing.assert_array_equal(c["measured"], c["raycast"])
    assert c["source"] == "raycast"
    np.testing.assert_allclose(c["raycast"], c["surface"], rtol=0, atol=2e-3)
    assert c["g1_rmse"] < 0.01
    assert c["smith"].min() < 0.94  # masking is not negligible at 70 degrees


# --- determinism, curves, input checks ----------------------------------------------------------
def test_determinism_per_seed(rough):
    dirs = M.direction_grid([50, 70, 85], [0, 120])
    a = M.masking_measured(rough, dirs, n_samples=4000, rng=7)
    b = M.masking_measured(rough, dirs, n_samples=4000, rng=np.random.default_rng(7))
    c = M.masking_measured(rough, dirs, n_samples=4000, rng=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    np.testing.assert_array_equal(M.masking_measured(rough, dirs), M.masking_measured(rough, dirs))
    # fewer rays than triangles: a subset of triangles, also deterministic
    np.testing.assert_array_equal(M.masking_measured(rough, dirs, n_samples=50),
                                  M.masking_measured(rough, dirs, n_samples=50))


def test_sample_points_cover_their_triangles():
    pts = M.sample_points((3, 4), n_samples=9 * 24, rng=2)
    assert pts.size == 9 * 24 and np.allclose(np.bincount(pts.facet, weights=pts.weight), 1.0)
    t1 = pts.tri == 0
    assert np.all(pts.a[t1] >= pts.b[t1]) and np.all(pts.a[~t1] <= pts.b[~t1])
    assert np.all((pts.a >= 0) & (pts.a <= 1) & (pts.b >= 0) & (pts.b <= 1))
    sub = M.sample_points((3, 4), n_samples=10)
    # a stratified subset: one triangle per stratum of 2 or 3 consecutive triangles in Z-order,
    # weighted by its stratum's size
    assert sub.size == 10 and sub.weight.sum() == 24 and set(sub.weight) <= {2.0, 3.0}
    assert np.unique(sub.facet).size == 10


def test_curves_table_and_csv(tmp_path):
    h = M.v_groove_heightfield(16, 1.0, 8)
    c = M.masking_curves(h, BeckmannTarget(0.3), theta_deg=[0, 40, 70], phi_deg=[0, 90])
    assert set(M.MASKING_CSV_COLUMNS) == set(c["table"])
    np.testing.assert_array_equal(c["table"]["theta_i_deg"], [0, 0, 40, 40, 70, 70])
    np.testing.assert_array_equal(c["table"]["phi_i_deg"], [0, 90] * 3)
    assert c["g1_rmse"] == pytest.approx(np.sqrt(np.mean((c["measured"] - c["smith"]) ** 2)))
    path = tmp_path / "masking.csv"
    M.masking_curves_to_csv(c, path)
    import pandas as pd

    df = pd.read_csv(path)
    assert list(df.columns) == list(M.MASKING_CSV_COLUMNS)
    np.testing.assert_array_equal(df["g1_raycast"].to_numpy(), c["raycast"])
    np.testing.assert_array_equal(df["g1_surface"].to_numpy(), c["surface"])
    pd.DataFrame(c["table"]).to_csv(io.StringIO(), index=False)


@pytest.mark.parametrize("dirs", [[(90.0, 0.0)], [(-1.0, 0.0)], [(10.0, np.nan)], [1.0, 2.0, 3.0]])
def test_bad_directions(rough, dirs):
    with pytest.raises(ValueError):
        M.masking_measured(rough, dirs)


def test_bad_arguments(rough):
    with pytest.raises(ValueError, match="period"):
        M.v_groove_heightfield(16, 1.0, 5)
    with pytest.raises(ValueError, match="divide"):
        M.v_groove_heightfield(18, 1.0, 4)
    with pytest.raises(ValueError, match="n_samples"):
        M.masking_measured(rough, [(10.0, 0.0)], n_samples=0)
    with pytest.raises(ValueError, match="alpha"):
        M.smith_g1_beckmann(10.0, 0.0, -1.0)
    with pytest.raises(ValueError):
        M.smith_g1(object(), 10.0, 0.0)


# --------------------------------------------------------------------------------------------
# masking by facet orientation
# --------------------------------------------------------------------------------------------
def test_orientation_flat_surface_every_populated_bin_is_one():
    h = np.full((8, 8), 0.3)
    r = M.masking_by_orientation(h, M.direction_grid([0, 40, 80], [0, 77]))
    assert r["g1_by_bin"].shape == (6, 6) and r["g1_by_bin_split"].shape == (6, 6, 2)
    # all facets are level: only the first tilt bin (towards side) is populated, and it is exactly 1
    np.testing.assert_array_equal(r["g1_by_bin_split"][:, 0, 0], 1.0)
    assert np.all(np.isnan(r["g1_by_bin_split"][:, 1:])) and np.all(np.isnan(r["g1_by_bin_split"][:, 0, 1]))
    np.testing.assert_array_equal(r["overall"], 1.0)
    np.testing.assert_array_equal(r["orientation_spread"], 0.0)
    assert r["orientation_spread_rms"] == 0.0


def _v_cavity_facet(theta_deg, phi_deg, m):
    """V-cavity per-facet masking min(1, 2 <m, z> <o, z> / <o, m>) (NaN if back-facing)."""
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    o = np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])
    om = float(o @ m)
    return min(1.0, 2.0 * m[2] * o[2] / om) if om > 0 else math.nan


@pytest.mark.parametrize("slope", [1.0, 0.5])
def test_orientation_v_groove_matches_v_cavity_per_facet(slope):
    h = M.v_groove_heightfield(32, slope, 8)
    thetas = np.array([20.0, 45.0, 60.0, 75.0])
    dirs = M.direction_grid(thetas, [0, 180])  # across the grooves
    r = M.masking_by_orientation(h, dirs, n_samples=4 * 2 * h.size)
    k = np.searchsorted(r["theta_m_edges"], math.degrees(math.atan(slope)), side="right") - 1
    n = math.sqrt(1 + slope * slope)
    for q, (t, p) in enumerate(dirs):
        lean = 1.0 if p == 0 else -1.0  # the towards facet's normal leans along +x for phi 0
        want_towards = _v_cavity_facet(t, p, np.array([lean * slope, 0.0, 1.0]) / n)
        want_away = _v_cavity_facet(t, p, np.array([-lean * slope, 0.0, 1.0]) / n)
        got_towards, got_away = r["g1_by_bin_split"][q, k]
        assert got_towards == pytest.approx(want_towards, abs=3e-3)
        if math.isnan(want_away):
            assert math.isnan(got_away)  # back-facing: no front-facing area in the bin
        else:
            assert got_away == pytest.approx(want_away, abs=3e-3)
    # the V-cavity masks the facet leaning towards the light (its lower part, behind the opposite
    # ridge) once slope tan(theta) > 1, when the away facet has turned its back
    masked = slope * np.tan(np.radians(dirs[:, 0])) > 1
    assert masked.any() and (~masked).any()
    assert np.all(r["g1_by_bin_split"][masked, k, 0] < 0.9) and np.all(np.isnan(r["g1_by_bin_split"][masked, k, 1]))
    np.testing.assert_array_equal(r["g1_by_bin_split"][~masked, k], 1.0)
    # one tilt bin only: the tilt-only table equals the overall G1, which is the V-cavity G1
    np.testing.assert_allclose(r["g1_by_bin"][:, k], r["overall"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r["overall"], M.v_groove_g1(dirs[:, 0], dirs[:, 1], slope), atol=3e-3)
    np.testing.assert_array_equal(r["overall"], M.masking_measured(h, dirs, n_samples=4 * 2 * h.size))


def test_orientation_gaussian_surface_masks_away_facing_steep_facets_more():
    h = gaussian_heightfield(128, rng=3, alpha=0.5)
    dirs = M.direction_grid([70.0], [0.0, 90.0])
    r = M.masking_by_orientation(h, dirs)
    np.testing.assert_array_equal(r["overall"], M.masking_measured(h, dirs))
    assert np.all(r["orientation_spread"] > 0.02) and r["orientation_spread_rms"] > 0.02
    g = r["g1_by_bin_split"]
    # steep bins (20-50 degrees, well populated on both sides): away-facing facets are masked more
    for k in (2, 3, 4):
        assert np.all(g[:, k, 1] < g[:, k, 0] - 0.03)
    # and the weighted mean of the bins is the overall G1 (same sample points, same weights)
    w = r["front_projected_by_bin"]
    np.testing.assert_allclose(np.nansum(g * w, axis=(1, 2)) / w.sum(axis=(1, 2)), r["overall"], rtol=1e-12)


def test_orientation_bad_edges():
    h = np.zeros((4, 4))
    for edges in ([10], [0, 0, 90], [0, 100], [-5, 10]):
        with pytest.raises(ValueError, match="theta_m_edges"):
            M.masking_by_orientation(h, [(30.0, 0.0)], theta_m_edges=edges)


# --------------------------------------------------------------------------------------------
# rooms, the bounded (max-pyramid) kernel, the shared cast, default accuracy
# --------------------------------------------------------------------------------------------
from ndf2hf import raycast as R  # noqa: E402
from ndf2hf import smith as S  # noqa: E402

CAST_DIRS = [(35, 10), (60, 77), (75, 200), (85, 300), (45, 45), (50, 90), (70, 180), (80, 270), (65, -30),
             (88, 1), (84, 0), (84, 90)]


def test_old_names_still_import_from_masking():
    import ndf2hf.masking as MM

    for name in MM.__all__:
        assert getattr(MM, name) is not None
    assert M.smith_g1 is S.smith_g1 and M.visibility is R.visibility and M.sample_points is R.sample_points


def test_tile_maxima_bound_every_vertex_of_their_tiles():
    h = np.random.default_rng(0).random((19, 13))
    for t in (1, 4, 8, 64):
        tm = R.tile_maxima(h, t)
        assert tm.shape == (-(-19 // t), -(-13 // t))
        for J in range(tm.shape[0]):
            for I in range(tm.shape[1]):
                rows = np.arange(J * t, min(J * t + t, 19) + 1) % 19
                cols = np.arange(I * t, min(I * t + t, 13) + 1) % 13
                assert tm[J, I] == h[np.ix_(rows, cols)].max()


@pytest.mark.parametrize("shape, scale, tiles", [
    ((9, 12), 3.0, R.TILE_SIZES),   # smaller than a coarse tile, partial fine tiles
    ((17, 23), 8.0, (4, 2)),       # steep, many small partial tiles: many jumps
    ((10, 70), 1.0, (16, 8)),      # tile boundaries along x, wrap within a partial tile
])
def test_tiled_kernel_matches_reference(shape, scale, tiles, monkeypatch):
    monkeypatch.setattr(R, "TILE_SIZES", tiles)
    h = np.random.default_rng(sum(shape)).random(shape) * scale
    pts = R.sample_points(h.shape, n_samples=2 * h.size, rng=1)
    n_occ = 0
    for th, ph in CAST_DIRS[::2] if shape[1] == 70 else CAST_DIRS:
        got = R.visibility(h, pts, th, ph, dx=0.8)
        np.testing.assert_array_equal(got, R.visibility_reference(h, pts, th, ph, dx=0.8), err_msg=f"({th}, {ph})")
        n_occ += int(np.sum(~got))
    assert n_occ > 200


@pytest.mark.parametrize("tiles", [R.TILE_SIZES, (8, 2), (3, 1)])
def test_tiled_kernel_matches_global_kernel(tiles, monkeypatch):
    """Larger fields (too slow for the reference): tiled and global kernels decide identically."""
    monkeypatch.setattr(R, "TILE_SIZES", tiles)
    rng = np.random.default_rng(7)
    for h in (gaussian_heightfield(96, rng=1, alpha=0.8, correlation_length=3.0),
              rng.random((40, 130)) * 5.0,
              M.v_groove_heightfield((24, 48), 1.5, 8)):
        pts = R.sample_points(h.shape, n_samples=4 * 2 * h.size, rng=2)
        a = R.cast(h, pts, CAST_DIRS, method="tiled")
        b = R.cast(h, pts, CAST_DIRS, method="global")
        np.testing.assert_array_equal(a, b)
        assert 0 < a.mean() < 1


def test_smith_g1_facets_kernel_matches_numpy_reference():
    from ndf2hf.geometry import facets
    from ndf2hf.smith import smith_g1_facets, smith_g1_facets_reference

    h = gaussian_heightfield(96, rng=4, alpha=0.7, correlation_length=2.0)  # 18,432 facets: several blocks
    f = facets(h, boundary="periodic", dx=0.7)
    th, ph = np.meshgrid(np.arange(0.0, 89.0, 4.0), [0.0, 33.0, 90.0, 200.0])
    got = smith_g1_facets(f.s_x, f.s_y, th, ph, dx=0.7, a_macro=h.size * 0.49)
    want = smith_g1_facets_reference(f.s_x, f.s_y, th, ph, dx=0.7, a_macro=h.size * 0.49)
    assert got.shape == th.shape and np.all(got[:, 0] == 1.0)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=0)
    assert got.min() < 0.6
    assert smith_g1_facets(f.s_x, f.s_y, 60.0, 10.0, dx=0.7, a_macro=h.size * 0.49).shape == ()


def test_line_tops_bound_every_vertex_a_ray_of_their_band_can_reach():
    h = np.random.default_rng(3).random((11, 11))
    n = 11
    for kind, (lo, hi) in R.LINE_BANDS.items():
        top = R.line_tops(h, kind)
        assert top.shape == (n,)
        for k in range(n):
            y, x = np.mgrid[0:n, 0:n]
            line = {1: y, 2: x, 3: (x - y) % n, 4: (x + y) % n}[kind]
            band = np.isin(line, [(k + e) % n for e in range(lo, hi + 1)])
            assert top[k] == h[band].max()
    with pytest.raises(ValueError, match="square"):
        R.line_tops(np.zeros((4, 5)), 3)


@pytest.mark.parametrize("shape", [(64, 64), (37, 37), (24, 40)])
def test_band_stops_decide_as_the_global_kernel_on_a_spiky_field(shape):
    """Rays along rows, columns and diagonals stop above their band's maximum (line_tops) instead of
    the global one: a tall spike elsewhere (as GGX surfaces have) changes nothing they decide."""
    h = gaussian_heightfield(max(shape), rng=5, alpha=0.6, correlation_length=2.0)[:shape[0], :shape[1]].copy()
    h[3, 5] += 60.0
    h[shape[0] // 2, 1] -= 30.0
    dirs = [(60, 0), (85, 90), (80, 180), (75, 270), (45, 45), (84, 135), (70, 225), (88, 315), (65, -30),
            (30, 0), (20, 90)]
    pts = R.sample_points(h.shape, n_samples=4 * 2 * h.size, rng=2)
    a = R.cast(h, pts, dirs, method="tiled")
    np.testing.assert_array_equal(a, R.cast(h, pts, dirs, method="global"))
    assert 0.05 < a.mean() < 0.95
    if shape == (37, 37):  # and the reference, on a subset
        sub = R.SamplePoints(pts.shape, *(getattr(pts, f)[::61] for f in
                                          ("cell_x", "cell_y", "tri", "a", "b", "facet", "weight")))
        for q in (0, 4, 5, 7):
            np.testing.assert_array_equal(R.visibility(h, sub, *dirs[q]), R.visibility_reference(h, sub, *dirs[q]))


def test_cast_equals_per_direction_visibility(rough):
    pts = R.sample_points(rough.shape, n_samples=500, rng=3)
    v = R.cast(rough, pts, CAST_DIRS[:4])
    assert v.shape == (4, pts.size) and v.dtype == np.uint8
    for q, (th, ph) in enumerate(CAST_DIRS[:4]):
        np.testing.assert_array_equal(v[q].astype(bool), R.visibility(rough, pts, th, ph))
    with pytest.raises(ValueError, match="method"):
        R.cast(rough, pts, CAST_DIRS[:1], method="fast")


PIPELINE_THETA = np.arange(0.0, 85.0 + 1e-9, 5.0)
PIPELINE_ORIENT = [(t, p) for t in (60.0, 75.0, 85.0) for p in (0.0, 90.0)]


def test_analysis_equals_separate_curves_and_orientation():
    """``curves="raycast"``: the previous analysis, every curve direction cast."""
    h = gaussian_heightfield(24, rng=4, alpha=0.6, correlation_length=2.0)
    tgt = GGXTarget(0.6)
    a = M.masking_analysis(h, tgt, theta_deg=PIPELINE_THETA, phi_deg=(0, 45, 90),
                           orientation_directions=PIPELINE_ORIENT, curves="raycast", n_samples=3000, rng=5)
    assert a.n_directions_cast == 18 * 3  # the orientation directions are among the curves': cast once
    c = M.masking_curves(h, tgt, theta_deg=PIPELINE_THETA, phi_deg=(0, 45, 90), n_samples=3000, rng=5)
    o = M.masking_by_orientation(h, PIPELINE_ORIENT, n_samples=3000, rng=5)
    for k in ("measured", "smith", "surface", "raycast", "theta", "phi"):
        np.testing.assert_array_equal(a.curves[k], c[k])
    assert a.curves["shape"] == c["shape"] == (18, 3) and a.curves["source"] == c["source"] == "raycast"
    for k in c["table"]:
        np.testing.assert_array_equal(a.curves["table"][k], c["table"][k])
    for k in ("g1_by_bin", "g1_by_bin_split", "front_projected_by_bin", "overall", "orientation_spread",
              "theta", "phi"):
        np.testing.assert_array_equal(a.orientation[k], o[k])
    assert a.orientation_spread_rms == o["orientation_spread_rms"]
    # the cast directions are the curve directions here, so the sampling error is the curves'
    assert (a.g1_rmse, a.g1_max_abs, a.g1_sampling_rmse) == (c["g1_rmse"], c["g1_max_abs"], c["sampling_rmse"])
    assert a.n_rays == R.sample_points(h.shape, n_samples=3000).size == 2 * 24 * 24 and set(a.metrics()) >= {"g1_rmse", "g1_sampling_rmse", "n_rays"}
    # the previous kernel gives the same analysis
    b = M.masking_analysis(h, tgt, theta_deg=PIPELINE_THETA, orientation_directions=PIPELINE_ORIENT, curves="raycast",
                           n_samples=3000, rng=5, method="global")
    np.testing.assert_array_equal(b.curves["measured"], a.curves["measured"])
    with pytest.raises(ValueError, match="curves"):
        M.masking_analysis(h, tgt, curves="measured")


def test_exact_curves_equal_the_ray_cast_within_its_sampling_error():
    """The default analysis takes the curves from the exact identity and casts only the orientation
    and G2 directions; the ray-cast curves agree with the exact ones within the sampling error, and
    ``g1_sampling_rmse`` is measured on the directions cast. Orientation and G2 are unchanged."""
    from ndf2hf.g2 import g2_pairs

    h = gaussian_heightfield(32, rng=6, alpha=0.5, correlation_length=3.0)
    tgt = GGXTarget(0.5)
    kw = {"theta_deg": PIPELINE_THETA, "phi_deg": (0, 45, 90), "orientation_directions": PIPELINE_ORIENT,
          "g2_pairs": g2_pairs(), "n_samples": 20000, "rng": 3}
    e = M.masking_analysis(h, tgt, **kw)
    r = M.masking_analysis(h, tgt, curves="raycast", **kw)
    assert e.curves["source"] == "exact" and r.curves["source"] == "raycast"
    # exact: the surface's own G1, Smith's formula on its facets
    np.testing.assert_array_equal(e.curves["measured"], e.curves["surface"])
    np.testing.assert_array_equal(e.curves["surface"], M.smith_g1_heightfield(h, e.curves["theta"], e.curves["phi"]))
    np.testing.assert_array_equal(e.curves["surface"], r.curves["surface"])
    # pointwise: 3e-3 at most here (85 degrees), the RMS 6e-4
    np.testing.assert_allclose(r.curves["raycast"], e.curves["surface"], rtol=0, atol=5e-3)
    assert r.curves["sampling_rmse"] < 2e-3 and abs(e.g1_rmse - r.g1_rmse) < 2e-3
    # only the orientation and G2 directions are cast: 4 theta x 4 phi (the orientation ones among them)
    dirs = {(float(t), float(p)) for t, p in zip(e.sampling["theta"], e.sampling["phi"])}
    assert e.n_directions_cast == len(dirs) == 16 and r.n_directions_cast == 18 * 3 + 8
    assert dirs == {(t, p) for t in (30.0, 60.0, 75.0, 85.0) for p in (0.0, 90.0, 180.0, 270.0)}
    exact = M.smith_g1_heightfield(h, e.sampling["theta"], e.sampling["phi"])
    np.testing.assert_array_equal(e.sampling["surface"], exact)
    meas = M.masking_measured(h, np.stack([e.sampling["theta"], e.sampling["phi"]], axis=-1), n_samples=20000, rng=3)
    np.testing.assert_array_equal(e.sampling["raycast"], meas)
    assert e.g1_sampling_rmse == pytest.approx(float(np.sqrt(np.mean((meas - e.sampling["surface"]) ** 2))), rel=1e-12)
    assert 0 < e.g1_sampling_rmse < 2e-3
    # the table: ray-cast G1 where a curve direction was cast (theta 30, 60, 75, 85 at phi 0, 90), NaN elsewhere
    tab = e.curves["table"]
    cast_row = np.isfinite(tab["g1_raycast"])
    assert cast_row.sum() == 8 and set(tab["theta_i_deg"][cast_row]) == {30.0, 60.0, 75.0, 85.0}
    np.testing.assert_array_equal(tab["g1_raycast"][cast_row], r.curves["raycast"][cast_row])
    d = tab["g1_raycast"][cast_row] - tab["g1_surface"][cast_row]  # the curves' own: over those 8
    assert e.curves["sampling_rmse"] == pytest.approx(float(np.sqrt(np.mean(d * d))), rel=1e-12)
    # orientation-resolved masking and G2 do not depend on which curves are cast
    for k in ("g1_by_bin_split", "overall", "orientation_spread"):
        np.testing.assert_array_equal(e.orientation[k], r.orientation[k])
    for k in e.g2.table:
        np.testing.assert_array_equal(e.g2.table[k], r.g2.table[k])
    assert set(e.metrics()) == set(r.metrics()) >= {"g1_rmse", "g1_max_abs", "g1_sampling_rmse", "n_rays",
                                                    "g1_orientation_spread", "g2_rmse_uncorrelated"}
    assert e.n_rays == r.n_rays == R.sample_points(h.shape, n_samples=20000).size
    # same seed, same results, bit for bit
    again = M.masking_analysis(h, tgt, **kw)
    assert again.metrics() == e.metrics()
    for k in e.curves["table"]:
        np.testing.assert_array_equal(again.curves["table"][k], e.curves["table"][k])


def test_analysis_directions_not_in_the_curves_are_cast_too():
    h = np.random.default_rng(2).random((8, 8))
    a = M.masking_analysis(h, BeckmannTarget(0.4), theta_deg=[0, 50], phi_deg=[0], orientation_directions=[(70, 33)],
                           n_samples=512, curves="raycast")
    assert a.n_directions_cast == 3
    # exact curves: only the orientation direction is cast
    e = M.masking_analysis(h, BeckmannTarget(0.4), theta_deg=[0, 50], phi_deg=[0], orientation_directions=[(70, 33)],
                           n_samples=512)
    assert e.n_directions_cast == 1
    np.testing.assert_array_equal(e.orientation["g1_by_bin_split"], a.orientation["g1_by_bin_split"])
    o = M.masking_by_orientation(h, [(70, 33)], n_samples=512)
    np.testing.assert_array_equal(a.orientation["g1_by_bin_split"], o["g1_by_bin_split"])
    empty = M.masking_analysis(h, BeckmannTarget(0.4), theta_deg=[0, 50], phi_deg=[0], orientation_directions=[],
                               n_samples=512, curves="raycast")
    assert empty.orientation["overall"].shape == (0,) and math.isnan(empty.orientation_spread_rms)
    # exact curves and nothing else: no rays at all
    none = M.masking_analysis(h, BeckmannTarget(0.4), theta_deg=[0, 50], phi_deg=[0], orientation_directions=[],
                              n_samples=512)
    assert none.n_directions_cast == 0 and none.n_rays == 0 and math.isnan(none.g1_sampling_rmse)
    assert np.isnan(none.curves["raycast"]).all() and math.isnan(none.orientation_spread_rms)
    np.testing.assert_array_equal(none.curves["measured"], empty.curves["surface"])


def test_default_n_samples():
    assert M.default_n_samples((8, 8)) == 2 * 64 * 45**2
    assert M.default_n_samples((256, 256)) == 2 * 256 * 256
    assert M.default_n_samples((1024, 1024)) == M.DEFAULT_RAYS
    for n in (8, 33, 100, 300, 1024):
        assert M.DEFAULT_RAYS // 2 <= M.default_n_samples((n, n)) <= max(M.DEFAULT_RAYS, 2 * n * n)


@pytest.mark.parametrize("n", [8, 32, 128])
@pytest.mark.parametrize("rng", [None, 0])
def test_default_sampling_is_accurate_at_every_size(n, rng):
    """g1_sampling_rmse (ray cast minus the exact G1 of the surface's own facets) <= 2e-3 by default,
    over the directions the pipeline's analysis casts (orientation and G2: 16 directions at 30-85
    degrees) and over the curve directions when those are cast (``curves="raycast"``).

    Observed on Gaussian surfaces over the 16 directions: 1.0e-4 (8^2), 7e-5 (32^2), 3e-4 (128^2),
    5e-4 (256^2), 2-4e-4 (512^2), 6e-4 (1024^2); over the 54 curve directions on GGX 0.5 projection
    surfaces: 1.4e-4 (8^2), 1.5e-4 (32^2), 8e-4 (128^2), 6e-4 (256^2), 5e-4 (512^2), 1.1e-3
    (1024^2); before the default sampling, a 32^2 field got 2048 rays and was 0.048 off.
    """
    from ndf2hf.g2 import g2_pairs

    h = gaussian_heightfield(n, rng=n, alpha=0.5, correlation_length=min(4.0, n / 4))
    a = M.masking_analysis(h, GGXTarget(0.5), theta_deg=PIPELINE_THETA, orientation_directions=PIPELINE_ORIENT,
                           g2_pairs=g2_pairs(), rng=rng)
    assert a.n_rays == M.default_n_samples(h.shape) and a.n_directions_cast == 16
    assert a.g1_sampling_rmse <= 2e-3
    assert a.curves["surface"].min() < 0.8  # real masking at grazing incidence
    r = M.masking_analysis(h, GGXTarget(0.5), theta_deg=PIPELINE_THETA, orientation_directions=PIPELINE_ORIENT,
                           curves="raycast", rng=rng)
    assert r.g1_sampling_rmse <= 2e-3


# --- Smith Lambda, duck typing ---------------------------------------------------------------
def test_smith_lambda_closed_forms_and_dispatch():
    th, ph = np.meshgrid(THETAS, [0.0, 30.0, 90.0], indexing="ij")
    for tgt in TARGETS:
        lam = S.smith_lambda(tgt, th, ph)
        np.testing.assert_allclose(lam, 1.0 / S.smith_g1(tgt, th, ph) - 1.0, rtol=1e-12, atol=1e-15)
        assert np.all(lam[0] == 0.0)
    np.testing.assert_allclose(S.smith_lambda_ggx(60.0, 0.0, 0.5), (math.sqrt(1 + 0.25 * 3) - 1) / 2, rtol=1e-14)

    class Own:  # a target that knows its own G1 is asked first
        name = "ggx"
        alpha = 0.5

        def smith_g1(self, theta_i, phi_i):
            return np.full(np.broadcast(theta_i, phi_i).shape, 0.25)

    np.testing.assert_array_equal(S.smith_g1(Own(), [10.0, 20.0], 0.0), [0.25, 0.25])
    np.testing.assert_allclose(S.smith_lambda(Own(), 10.0, 0.0), 3.0)

    class Duck:  # a name is not a capability: targets say what they can do by their methods
        name = "beckmann"
        alpha = 0.3

    with pytest.raises(ValueError, match="cannot compute Smith G1"):
        S.smith_g1(Duck(), THETAS, 0.0)
