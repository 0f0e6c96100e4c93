"""Facets and NDF measurement: conventions of shared/CONTRACT.md checked on surfaces with known answers."""

import numpy as np
import pytest

from ndf2hf import NDF, measure_ndf
from ndf2hf.geometry import facets
from ndf2hf.ndf import bin_index, cos_weighted_solid_angles, solid_angles


def plane(ny, nx, sx, sy, dx=1.0):
    y, x = np.mgrid[0:ny, 0:nx] * dx
    return sx * x + sy * y


@pytest.mark.parametrize("sx,sy,phi", [(1.0, 0.0, 180.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 270.0), (0.0, -1.0, 90.0)])
def test_plane_angles(sx, sy, phi):
    f = facets(plane(5, 6, sx, sy))
    assert np.allclose(f.theta_m, 45.0)
    assert np.allclose(f.phi_m, phi)
    assert np.allclose(f.area, 0.5 * np.sqrt(2.0))


def test_flat_facets_have_theta_and_phi_zero():
    f = facets(np.zeros((4, 4)))
    assert np.all(f.theta_m == 0.0) and np.all(f.phi_m == 0.0)
    assert f.theta_m.size == 2 * 3 * 3


def test_triangle_split_follows_contract():
    # only p11 of the single cell raised: T1 = (p00, p10, p11) tilts in y, T2 = (p00, p11, p01) in x
    h = np.array([[0.0, 0.0], [0.0, 1.0]])
    f = facets(h)
    assert f.s_x.tolist() == [0.0, 1.0] and f.s_y.tolist() == [1.0, 0.0]


def test_periodic_counts_and_projected_area():
    rng = np.random.default_rng(3)
    h = rng.normal(size=(7, 5))
    for boundary, cells in (("open", 6 * 4), ("periodic", 7 * 5)):
        f = facets(h, boundary=boundary, dx=0.3)
        assert f.area.size == 2 * cells
        # projected areas tile the domain exactly
        assert np.isclose(np.sum(f.projected_area), cells * 0.3**2)
        assert np.all(f.area >= f.projected_area)


def test_periodic_tiles():
    rng = np.random.default_rng(4)
    h = rng.normal(size=(6, 6))
    a = measure_ndf(h, theta_bins=18, phi_bins=12, boundary="periodic").values
    b = measure_ndf(np.roll(h, (2, 3), axis=(0, 1)), theta_bins=18, phi_bins=12, boundary="periodic").values
    assert np.allclose(a, b, atol=1e-15)


def test_measure_matches_numpy_histogram():
    rng = np.random.default_rng(5)
    h = rng.random((9, 11))
    f = facets(h, dx=0.5)
    ndf = measure_ndf(h, theta_bins=9, phi_bins=4, dx=0.5)
    ref, _, _ = np.histogram2d(f.theta_m, f.phi_m, bins=[np.linspace(0, 90, 10), np.linspace(0, 360, 5)],
                               weights=f.area)
    assert np.allclose(ndf.values, ref / ref.sum(), atol=1e-15)
    assert np.isclose(ndf.values.sum(), 1.0)
    assert ndf.values.shape == (9, 4)
    assert ndf.theta_edges[0] == 0 and ndf.theta_edges[-1] == 90


def test_edge_value_goes_to_bin_above_like_numpy():
    edges = np.array([0.0, 10.0, 20.0, 90.0])
    x = np.array([0.0, 10.0, 19.999, 20.0, 90.0])
    assert bin_index(x, edges).tolist() == [0, 1, 1, 2, 2]
    counts, _ = np.histogram(x, edges)
    assert np.bincount(bin_index(x, edges), minlength=3).tolist() == counts.tolist()


def test_true_area_weighting():
    # half the cells flat, half at 65 degrees: true area weights steep facets by 1/cos(65)
    h = np.zeros((2, 3))
    h[:, 2] = np.tan(np.radians(65.0))
    f = facets(h)
    assert np.allclose(np.sort(f.theta_m), [0, 0, 65, 65])
    ndf = measure_ndf(h, theta_bins=9)
    w = 1 / np.cos(np.radians(65.0))
    assert np.isclose(ndf.values[0, 0], 1 / (1 + w)) and np.isclose(ndf.values[6, 0], w / (1 + w))


def test_density_normalisation():
    rng = np.random.default_rng(6)
    ndf = measure_ndf(rng.random((16, 16)), theta_bins=18, phi_bins=8)
    d = ndf.density()
    assert np.isclose(np.sum(d * cos_weighted_solid_angles(ndf.theta_edges, ndf.phi_edges)), 1.0)
    assert np.isclose(solid_angles(ndf.theta_edges, ndf.phi_edges).sum(), 2 * np.pi)


def test_csv_roundtrip(tmp_path):
    rng = np.random.default_rng(7)
    ndf = measure_ndf(rng.random((8, 8)), theta_bins=9, phi_bins=3)
    p = tmp_path / "t.csv"
    ndf.to_csv(p)
    back = NDF.from_csv(p)
    assert back.same_bins(ndf) and np.array_equal(back.values, ndf.values)
    assert p.read_text().splitlines()[0] == "theta_lo_deg,theta_hi_deg,phi_lo_deg,phi_hi_deg,value"


def test_rebin_sums():
    rng = np.random.default_rng(8)
    ndf = measure_ndf(rng.random((8, 8)), theta_bins=18, phi_bins=4)
    coarse = ndf.rebin(np.linspace(0, 90, 10), np.array([0.0, 360.0]))
    assert coarse.shape == (9, 1)
    assert np.allclose(coarse.values[:, 0], ndf.values.reshape(9, 2, 4).sum(axis=(1, 2)))
    with pytest.raises(ValueError, match="subset"):
        ndf.rebin(np.linspace(0, 90, 8), np.array([0.0, 360.0]))


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"theta_edges": [5, 10, 90]}, "cover 0 to at most 90"),
        ({"theta_edges": [0, 10, 95]}, "cover 0 to at most 90"),
        ({"theta_edges": [0, 50, 40, 90]}, "strictly increasing"),
        ({"phi_edges": [10, 360]}, "cover 0 to 360"),
        ({"theta_bins": 0}, "theta_bins"),
    ],
)
def test_bad_bins_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        measure_ndf(np.zeros((3, 3)), **kwargs)


@pytest.mark.parametrize(
    "h,match", [(np.zeros((1, 5)), "at least 2"), (np.zeros(5), "2-D"), (np.full((3, 3), np.nan), "NaN")]
)
def test_bad_heightfield_raises(h, match):
    with pytest.raises(ValueError, match=match):
        measure_ndf(h)


def test_facets_computed_once_give_the_same_ndf_and_metrics():
    """measure_ndf / evaluate with the caller's facets (facets_of_h) equal the ones that compute them."""
    from ndf2hf.geometry import facets as _facets
    from ndf2hf.metrics import evaluate
    from ndf2hf.ndf import measure_ndf, uniform_edges
    from ndf2hf.targets import GGXTarget

    h = np.random.default_rng(11).normal(size=(24, 20))
    te, pe = uniform_edges(9, 2)
    for boundary in ("open", "periodic"):
        f = _facets(h, boundary=boundary, dx=0.5, dy=0.8)
        a = measure_ndf(h, theta_edges=te, phi_edges=pe, boundary=boundary, dx=0.5, dy=0.8)
        b = measure_ndf(h, theta_edges=te, phi_edges=pe, boundary=boundary, dx=0.5, dy=0.8, facets_of_h=f)
        np.testing.assert_array_equal(a.values, b.values)
        kw = dict(theta_edges=te, phi_edges=pe, boundary=boundary, dx=0.5, dy=0.8, heldout_factor=4)
        assert evaluate(h, GGXTarget(0.5), **kw) == evaluate(h, GGXTarget(0.5), **kw, facets_of_h=f)
