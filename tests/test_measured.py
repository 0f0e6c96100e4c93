"""Measured targets (contract "Measured targets"): reading, dx/dy, detrending, missing points,
theta_max; checked against an independent plain-NumPy computation on the shared instrument files."""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest

from ndf2hf.geometry import facets
from ndf2hf.ndf import NDF, measure_ndf, uniform_edges
from ndf2hf.statistics import detrend
from ndf2hf.targets import TARGETS, MeasuredTarget, make_target

from pipeline_support import TOPOGRAPHY_DIR

st = pytest.importorskip("SurfaceTopography")

DATA = str(TOPOGRAPHY_DIR)
FILES = ["di-3.di", "top-1.top", "sur-2.sur", "plu-1.plu"]


def _path(name):
    p = os.path.join(DATA, name)
    if not os.path.exists(p):
        pytest.skip(f"shared topography {name} not available")
    return p


# --- an independent reference ---------------------------------------------------------------
def _reference_read(path):
    """heights h[y, x] (NaN where masked), dx, dy straight from SurfaceTopography."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = st.read_topography(path)
        raw = t.heights()
    h = np.ma.filled(np.ma.masked_invalid(np.ma.asarray(raw, dtype=float)), np.nan).T
    nx, ny = t.nb_grid_pts
    sx, sy = t.physical_sizes
    return h, sx / nx, sy / ny, t.unit


def _reference_plane(h):
    ny, nx = h.shape
    y, x = np.mgrid[0:ny, 0:nx].astype(float)
    ok = np.isfinite(h)
    a = np.column_stack([np.ones(ok.sum()), x[ok], y[ok]])
    c = np.linalg.lstsq(a, h[ok], rcond=None)[0]
    return h - (c[0] + c[1] * x + c[2] * y)


def _reference_ndf(h, dx, dy, theta_edges, phi_edges):
    """The contract's histogram from 3-D triangle corners and cross products (open boundary)."""
    ny, nx = h.shape
    y, x = np.mgrid[0:ny, 0:nx].astype(float)
    p = np.stack([x * dx, y * dy, h], axis=-1)
    p00, p10, p01, p11 = p[:-1, :-1], p[:-1, 1:], p[1:, :-1], p[1:, 1:]
    tris = [(p00, p10, p11), (p00, p11, p01)]
    th_all, ph_all, w_all = [], [], []
    for a, b, c in tris:
        n = np.cross(b - a, c - a).reshape(-1, 3)
        keep = np.all(np.isfinite(n), axis=1)
        n = n[keep]
        area = 0.5 * np.linalg.norm(n, axis=1)
        n = n / np.linalg.norm(n, axis=1, keepdims=True)
        assert np.all(n[:, 2] > 0)  # counter-clockwise seen from above: upward normals
        th = np.degrees(np.arccos(np.clip(n[:, 2], -1, 1)))
        ph = np.degrees(np.arctan2(n[:, 1], n[:, 0])) % 360.0
        ph[(n[:, 0] == 0) & (n[:, 1] == 0)] = 0.0
        th_all.append(th)
        ph_all.append(ph)
        w_all.append(area)
    th, ph, w = (np.concatenate(v) for v in (th_all, ph_all, w_all))
    te = np.array(theta_edges, dtype=float)
    te[-1] = 90.0  # steeper than theta_max: the last bin
    hist, _, _ = np.histogram2d(th, ph, bins=[te, phi_edges], weights=w)
    return hist / hist.sum()


@pytest.mark.parametrize("name", FILES)
def test_reads_spacing_unit_and_transposes(name):
    h, dx, dy, unit = _reference_read(_path(name))
    t = MeasuredTarget.from_file(_path(name), detrend="none")
    assert t.shape == h.shape and (t.dx, t.dy) == (dx, dy) and t.unit == unit
    np.testing.assert_array_equal(np.isnan(t.heightfield), np.isnan(h))
    np.testing.assert_array_equal(t.heightfield[np.isfinite(h)], h[np.isfinite(h)])
    assert t.params()["n_missing"] == int(np.isnan(h).sum())


@pytest.mark.parametrize("name", FILES)
@pytest.mark.parametrize("theta_max, phi_bins", [(90.0, 1), (30.0, 8)])
def test_ndf_matches_independent_reference(name, theta_max, phi_bins):
    h, dx, dy, _ = _reference_read(_path(name))
    ref_h = _reference_plane(h)
    t = make_target("measured", path=_path(name))
    np.testing.assert_allclose(t.heightfield, ref_h, rtol=0, atol=1e-9 * np.nanmax(np.abs(h)), equal_nan=True)
    te, pe = uniform_edges(18, phi_bins, theta_max=theta_max)
    got = t.ndf(te, pe)
    assert got.values.sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(got.values, _reference_ndf(ref_h, dx, dy, te, pe), rtol=0, atol=1e-9)


def test_missing_points_drop_their_facets():
    name = "sur-2.sur"
    t = MeasuredTarget.from_file(_path(name))
    assert t.n_missing == 117
    ny, nx = t.shape
    valid = t.facets.valid
    assert valid is not None and valid.size == 2 * (ny - 1) * (nx - 1)
    # a point touches at most 6 triangles; every dropped triangle has a NaN corner
    assert 0 < (~valid).sum() <= 6 * 117
    assert np.all(np.isfinite(t.facets.theta_m))


def test_detrend_modes():
    ny, nx = 20, 30
    y, x = np.mgrid[0:ny, 0:nx].astype(float)
    rough = np.random.default_rng(0).normal(size=(ny, nx))
    plane = 3.0 + 0.2 * x - 0.5 * y
    quad = plane + 0.01 * x * x - 0.02 * x * y + 0.03 * y * y
    h = rough + plane
    h[3, 4] = np.nan
    d = detrend(h, "plane")
    assert np.isnan(d[3, 4])
    np.testing.assert_allclose(detrend(plane, "plane"), 0, atol=1e-10)
    np.testing.assert_allclose(detrend(quad, "curvature"), 0, atol=1e-10)
    np.testing.assert_array_equal(detrend(h, "none"), h)
    # residual orthogonal to the plane basis over the valid points
    ok = np.isfinite(d)
    for b in (np.ones_like(x), x, y):
        assert abs(np.sum(d[ok] * b[ok])) < 1e-8 * ok.sum() * np.abs(b).max()
    with pytest.raises(ValueError, match="target.detrend must be one of"):
        detrend(h, "sphere")


def test_tilted_plane_with_non_square_pixels():
    """dx along columns, dy along rows: a plane rising 0.3 per unit x and 0.1 per unit y."""
    dx, dy = 1.0, 2.5
    ny, nx = 7, 9
    y, x = np.mgrid[0:ny, 0:nx].astype(float)
    h = 0.3 * x * dx + 0.1 * y * dy
    t = MeasuredTarget(h, dx=dx, dy=dy, detrend="none")
    f = t.facets
    np.testing.assert_allclose(f.s_x, 0.3)
    np.testing.assert_allclose(f.s_y, 0.1)
    theta = np.degrees(np.arctan(np.hypot(0.3, 0.1)))
    phi = np.degrees(np.arctan2(-0.1, -0.3)) % 360
    np.testing.assert_allclose(f.theta_m, theta)
    np.testing.assert_allclose(f.phi_m, phi)
    np.testing.assert_allclose(f.area.sum(), (nx - 1) * dx * (ny - 1) * dy * np.sqrt(1 + 0.1), rtol=1e-12)
    m = measure_ndf(h, theta_bins=90, phi_bins=360, dx=dx, dy=dy)
    i, j = np.unravel_index(np.argmax(m.values), m.shape)
    assert m.values[i, j] == 1.0 and int(theta) == i and int(phi) == j
    # swapping dx and dy would give other slopes
    assert not np.allclose(facets(h, dx=dy, dy=dx).s_x, 0.3)


def test_theta_max_last_bin_holds_steeper_facets():
    h = np.array([[0.0, 1.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.0]])
    full = measure_ndf(h, theta_bins=90)
    cut = measure_ndf(h, theta_bins=10, theta_max=10.0)
    assert cut.theta_edges[-1] == 10.0 and cut.values.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(cut.values[:-1, 0], full.values[:9, 0])
    np.testing.assert_allclose(cut.values[-1, 0], full.values[9:, 0].sum())
    for bad in (0, -5, 91, "x", True):
        with pytest.raises(ValueError, match="ndf.theta_max"):
            uniform_edges(9, 1, theta_max=bad)
    assert isinstance(NDF(cut.theta_edges, cut.phi_edges, cut.values).density(), np.ndarray)


def test_bad_files_are_one_line(tmp_path):
    garbage = tmp_path / "garbage.di"
    garbage.write_bytes(b"\x00\x01not a topography" * 50)
    truncated = tmp_path / "truncated.di"
    with open(_path("di-3.di"), "rb") as f:
        truncated.write_bytes(f.read(3000))
    for p in (garbage, truncated, tmp_path / "nowhere.sur"):
        with pytest.raises(ValueError) as e:
            make_target("measured", path=str(p))
        msg = str(e.value)
        assert p.name in msg and "\n" not in msg and len(msg) < 400
    with pytest.raises(ValueError, match="unknown parameter"):
        make_target("measured", path=_path("di-3.di"), dx=3)
    with pytest.raises(ValueError, match="target.detrend"):
        make_target("measured", path=_path("di-3.di"), detrend="bogus")
    assert TARGETS["measured"] is MeasuredTarget


# --- projection onto the measurement's own facets -------------------------------------------
def test_rank_match_empirical_keeps_a_matching_surface():
    from ndf2hf.projection import EmpiricalSlopes, rank_match_empirical

    rng = np.random.default_rng(4)
    sx, sy = rng.normal(size=5000) * 0.3, rng.standard_t(3, size=5000) * 0.1
    for sectors in (0, 16):
        emp = EmpiricalSlopes.from_sample(sx, sy, np.ones(sx.size), sectors)
        mx, my = rank_match_empirical(sx, sy, emp)
        np.testing.assert_allclose(mx, sx, atol=1e-12)
        np.testing.assert_allclose(my, sy, atol=1e-12)
        # from any start the matched slopes have the sample's distribution
        ax, ay = rank_match_empirical(rng.normal(size=5000), rng.normal(size=5000), emp)
        np.testing.assert_allclose(np.sort(np.hypot(ax, ay)), np.sort(np.hypot(sx, sy)), atol=1e-12)


def test_projection_matches_measured_facets_at_finer_bins():
    from ndf2hf.metrics import evaluate
    from ndf2hf.projection import project

    t = MeasuredTarget.from_file(_path("di-3.di"))
    theta_max = t.theta_quantile(0.99)
    assert theta_max == float(np.ceil(np.quantile(t.facets.theta_m, 0.99) * 10) / 10)
    te, pe = uniform_edges(9, 1, theta_max=theta_max)
    r = project(t, resolution=64, boundary="periodic", theta_edges=te, phi_edges=pe, projection_iters=60,
                rtol=0, patience=1000, rng=1)
    assert r.info["matching"] == "empirical" and (r.info["dx"], r.info["dy"]) == (t.dx, t.dy)
    ev = evaluate(r.heightfield, t, theta_edges=te, phi_edges=pe, boundary="periodic", dx=t.dx, dy=t.dy)
    assert ev["heldout_rel_error"] < 2e-3  # 64x64 here; 256x256 reaches ~1.5e-5 (benchmark)


# --- round trip and non-square pixels --------------------------------------------------------
def test_synthesized_tile_round_trips_through_a_measured_target(tmp_path):
    from ndf2hf.io import read_topography, write_maps, write_topography
    from ndf2hf.projection import project

    src = MeasuredTarget.from_file(_path("top-1.top"))
    r = project(src, resolution=48, boundary="periodic", projection_iters=5, rng=2)
    h = r.heightfield
    p = write_topography(tmp_path / "tile.nc", h, dx=src.dx, dy=src.dy, unit=src.unit, periodic=True)
    back = read_topography(p)
    assert (back.dx, back.dy, back.unit, back.periodic) == (src.dx, src.dy, src.unit, True)
    np.testing.assert_array_equal(back.heights, h)
    t = make_target("measured", path=str(p), detrend="none")
    te, pe = uniform_edges(18, 8, theta_max=40.0)
    want = measure_ndf(h, theta_edges=te, phi_edges=pe, boundary="open", dx=src.dx, dy=src.dy)
    np.testing.assert_allclose(t.ndf(te, pe).values, want.values, rtol=0, atol=1e-14)
    # x3p: SurfaceTopography stores metres; the NDF does not depend on the length unit
    x = make_target("measured", path=write_topography(tmp_path / "tile.x3p", h, dx=src.dx, unit="nm"),
                    detrend="none")
    assert x.dx == pytest.approx(src.dx * 1e-9)
    np.testing.assert_allclose(x.ndf(te, pe).values, want.values, atol=1e-9)
    # 16-bit height and normal maps with their scale
    from PIL import Image

    meta = write_maps(tmp_path / "tile", h, dx=src.dx, unit=src.unit)
    assert meta["height_min"] == h.min() and meta["height_max"] == h.max() and meta["unit"] == src.unit
    with Image.open(tmp_path / "tile_height.png") as im:
        v = np.asarray(im).astype(float)
    np.testing.assert_allclose(meta["height_min"] + v / 65535 * (meta["height_max"] - meta["height_min"]), h,
                               atol=(h.max() - h.min()) / 65535)
    import zlib

    data = (tmp_path / "tile_normal.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[24:26] == bytes([16, 2])  # 16-bit RGB
    i = data.index(b"IDAT")
    n = int.from_bytes(data[i - 4:i], "big")
    raw = np.frombuffer(zlib.decompress(data[i + 4:i + 4 + n]), dtype=np.uint8).reshape(48, 1 + 48 * 6)
    rgb = raw[:, 1:].copy().view(">u2").reshape(48, 48, 3) / 65535 * 2 - 1
    gx = (np.roll(h, -1, 1) - np.roll(h, 1, 1)) / (2 * src.dx)
    np.testing.assert_allclose(rgb[..., 0], -gx / np.sqrt(1 + gx**2 + ((np.roll(h, -1, 0) - np.roll(h, 1, 0))
                                                                       / (2 * src.dx)) ** 2), atol=2e-5)


def test_non_square_pixels_from_a_resampled_file(tmp_path):
    """di-3 resampled along y to half as many rows (dy = 2 dx), written and read back: dy is along
    rows; a tilted plane added along y shows up in the NDF at the azimuth and angle of dh/dy."""
    from ndf2hf.io import read_topography, write_topography

    src = read_topography(_path("di-3.di"))
    h = 0.5 * (src.heights[0::2] + src.heights[1::2])  # y resampled: 128 rows, 256 columns
    dx, dy = src.dx, 2 * src.dy
    p = write_topography(tmp_path / "aniso.nc", h, dx=dx, dy=dy, unit=src.unit)
    back = read_topography(p)
    assert back.heights.shape == (128, 256) and (back.dx, back.dy) == (dx, dy)
    # a pure tilt along y with that spacing: every facet has s_x = 0, s_y = 0.7
    ny, nx = back.heights.shape
    tilt = 0.7 * np.arange(ny)[:, None] * dy + np.zeros((1, nx))
    p2 = write_topography(tmp_path / "tilt.nc", tilt, dx=dx, dy=dy, unit=src.unit)
    t = make_target("measured", path=str(p2), detrend="none")
    ndf = t.ndf(*uniform_edges(90, 360))
    i, j = np.unravel_index(np.argmax(ndf.values), ndf.shape)
    assert ndf.values[i, j] == 1.0
    assert i == int(np.degrees(np.arctan(0.7))) and j == 270  # normal leans to -y
    # swapped spacings would give s_y = 0.7 * dy / dx = 1.4, a steeper angle
    assert int(np.degrees(np.arctan(1.4))) != i
    # and the resampled measurement's NDF matches the independent reference with these spacings
    te, pe = uniform_edges(18, 4, theta_max=45.0)
    m = make_target("measured", path=str(p))
    np.testing.assert_allclose(m.ndf(te, pe).values, _reference_ndf(_reference_plane(h), dx, dy, te, pe), atol=1e-9)


def test_explicit_dx_does_not_take_the_measurements_dy():
    from ndf2hf.projection import project
    from ndf2hf.spectral import spectral

    h = np.random.default_rng(1).normal(size=(20, 24))
    t = MeasuredTarget(h, dx=2.0, dy=3.0)
    for solve, n in ((project, "projection_iters"), (spectral, "alternations")):
        one = {n: 1, "boundary": "periodic"}
        assert (solve(t, resolution=8, rng=0, **one).info["dx"],
                solve(t, resolution=8, rng=0, **one).info["dy"]) == (2.0, 3.0)
        r = solve(t, resolution=8, dx=1.0, rng=0, **one)
        assert (r.info["dx"], r.info["dy"]) == (1.0, 1.0)
        r = solve(t, resolution=8, dx=1.0, dy=5.0, rng=0, **one)
        assert (r.info["dx"], r.info["dy"]) == (1.0, 5.0)
