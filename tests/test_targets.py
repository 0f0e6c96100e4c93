"""Tests for ndf2hf.targets: analytic NDFs, heightfield files, tabulated tables, the factory."""

import json
import math
import os

import numpy as np
import pytest
from PIL import Image
from scipy import integrate

from ndf2hf.ndf import NDF, cos_weighted_solid_angles, measure_ndf, solid_angles, uniform_edges
from ndf2hf.surfaces import generate_heightfield
from ndf2hf.targets import (
    TARGETS,
    BeckmannTarget,
    GGXTarget,
    HeightfieldTarget,
    TabulatedTarget,
    Target,
    load_heightfield,
    make_target,
    save_heightfield_png,
)

ROUGHNESS = [(0.1, None), (0.5, None), (1.0, None), (0.1, 0.5), (1.0, 0.3), (0.5, 0.1)]
FAMILIES = [BeckmannTarget, GGXTarget]


def _d_ref(target, th, ph):
    """D(m) written out from the formulas (pure math, scalar): the independent reference."""
    ax, ay = target.alpha_x, target.alpha_y
    c = math.cos(th)
    a = math.cos(ph) ** 2 / ax**2 + math.sin(ph) ** 2 / ay**2
    tan2 = math.tan(th) ** 2
    if isinstance(target, BeckmannTarget):
        return math.exp(-tan2 * a) / (math.pi * ax * ay * c**4)
    return 1.0 / (math.pi * ax * ay * c**4 * (1.0 + tan2 * a) ** 2)


def _quad_bin(target, t0, t1, p0, p1):
    """Independent check: adaptive quadrature of D sin(theta) over one bin (radians)."""
    f = lambda th, ph: _d_ref(target, th, ph) * math.sin(th)  # noqa: E731
    inner = lambda ph: integrate.quad(f, t0, t1, args=(ph,), epsabs=1e-14, epsrel=1e-12, limit=200)[0]  # noqa: E731
    return integrate.quad(inner, p0, p1, epsabs=1e-13, epsrel=1e-11, limit=200)[0]


def _hemisphere(target, weight, eps=1e-10):
    return integrate.dblquad(
        lambda th, ph: _d_ref(target, th, ph) * math.sin(th) * weight(th),
        0.0, 2 * math.pi, 0.0, math.pi / 2, epsabs=eps * 1e-2, epsrel=eps,
    )[0]


@pytest.mark.parametrize("cls", FAMILIES)
@pytest.mark.parametrize("alpha, alpha_y", ROUGHNESS)
def test_D_matches_formula(cls, alpha, alpha_y):
    t = cls(alpha, alpha_y)
    rng = np.random.default_rng(0)
    th = rng.uniform(0, 0.5 * np.pi * 0.999, 200)
    ph = rng.uniform(0, 2 * np.pi, 200)
    ref = np.array([_d_ref(t, a, b) for a, b in zip(th, ph)])
    np.testing.assert_allclose(t.D(th, ph), ref, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(t.D(th[:, None], ph[None, :5]).shape, (200, 5))


# --- analytic targets ---------------------------------------------------------------------------
@pytest.mark.parametrize("cls", FAMILIES)
@pytest.mark.parametrize("alpha, alpha_y", ROUGHNESS)
def test_D_is_normalised_over_projected_area(cls, alpha, alpha_y):
    t = cls(alpha, alpha_y)
    assert _hemisphere(t, math.cos, eps=1e-8) == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("cls", FAMILIES)
@pytest.mark.parametrize("alpha, alpha_y", ROUGHNESS)
def test_binned_ndf_matches_independent_quadrature(cls, alpha, alpha_y):
    t = cls(alpha, alpha_y)
    te = np.array([0.0, 3.0, 10.0, 30.0, 60.0, 89.0, 90.0])
    pe = np.array([0.0, 20.0, 90.0, 200.0, 360.0])
    n = t.ndf(te, pe)
    assert n.shape == (6, 4)
    assert n.values.sum() == pytest.approx(1.0, abs=1e-12)
    total = _hemisphere(t, lambda th: 1.0)
    assert t.area_ratio() == pytest.approx(total, rel=1e-9)
    for i, j in [(0, 0), (1, 1), (2, 3), (3, 2), (5, 0)]:
        ref = _quad_bin(t, *np.radians([te[i], te[i + 1], pe[j], pe[j + 1]])) / total
        assert n.values[i, j] == pytest.approx(ref, abs=1e-10)


@pytest.mark.parametrize("alpha", [0.1, 0.5, 1.0])
def test_beckmann_area_ratio_closed_form(alpha):
    # Isotropic Beckmann slopes: tan^2(theta) = alpha^2 E with E ~ Exp(1), and the true area per unit
    # projected area is E[sqrt(1 + tan^2 theta)].
    ref = integrate.quad(lambda e: math.sqrt(1 + alpha**2 * e) * math.exp(-e), 0, np.inf, epsabs=1e-13)[0]
    assert BeckmannTarget(alpha).area_ratio() == pytest.approx(ref, rel=1e-10)


@pytest.mark.parametrize("cls", FAMILIES)
@pytest.mark.parametrize("alpha, alpha_y", [(0.5, None), (0.3, 0.7)])
def test_density_of_binned_ndf_matches_D(cls, alpha, alpha_y):
    t = cls(alpha, alpha_y)
    te, pe = uniform_edges(180, 72)
    n = t.ndf(te, pe)
    d = n.density()
    # the binned density integrates to 1 against cos(theta) by construction
    assert np.sum(d * cos_weighted_solid_angles(n.theta_edges, n.phi_edges)) == pytest.approx(1.0, abs=1e-12)
    # D(m) has the same normalisation: the density is the bin average of D, i.e. the bin integral of
    # D over the solid angle, up to the midpoint-rule error of sum(D cos) ~ 1e-5 at 0.5 deg bins
    bin_avg = t._bin_integrals(te, pe) / solid_angles(n.theta_edges, n.phi_edges)
    np.testing.assert_allclose(d, bin_avg, rtol=1e-4, atol=1e-12)
    # and where D is not steep it is D at the bin centre (midpoint error O(bin^2))
    th, ph = np.meshgrid(np.radians(n.theta_centers), np.radians(n.phi_centers), indexing="ij")
    ref = t.D(th, ph)
    big = ref > 0.05 * ref.max()
    np.testing.assert_allclose(d[big], ref[big], rtol=3e-2)


@pytest.mark.parametrize("cls", FAMILIES)
@pytest.mark.parametrize("alpha, alpha_y", [(0.4, None), (0.3, 0.7)])
def test_any_edges_and_rebin_consistency(cls, alpha, alpha_y):
    t = cls(alpha, alpha_y)
    fine = t.ndf(*uniform_edges(360, 8))
    assert fine.shape == (360, 8)
    assert fine.values.sum() == pytest.approx(1.0, abs=1e-12)
    coarse = t.ndf(*uniform_edges(9, 4))
    np.testing.assert_allclose(fine.rebin(*uniform_edges(9, 4)).values, coarse.values, rtol=0, atol=1e-12)
    # irregular edges
    irregular = t.ndf([0, 0.5, 7, 41.3, 90], [0, 1, 359, 360])
    assert irregular.values.sum() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("cls", FAMILIES)
def test_isotropic_phi_uniform_and_alpha_y_default(cls):
    t = cls(0.3)
    assert t.alpha_y == 0.3 and t.isotropic
    n = t.ndf(*uniform_edges(9, 6))
    np.testing.assert_allclose(n.values, n.values[:, :1].repeat(6, axis=1), rtol=1e-13)
    same = cls(0.3, 0.3).ndf(*uniform_edges(9, 6))
    np.testing.assert_allclose(n.values, same.values, rtol=1e-13)


@pytest.mark.parametrize("cls", FAMILIES)
def test_anisotropic_axes_convention(cls):
    # alpha along x (columns): the normals of x-sloped facets point to phi = 0 or 180 degrees, so a
    # rougher x spreads more of the high-theta area into the phi bins around 0 and 180.
    pe = np.array([0.0, 45.0, 135.0, 225.0, 315.0, 360.0])
    v = cls(0.6, 0.2).ndf([0, 20, 90], pe).values
    around_x = v[1, 0] + v[1, 2] + v[1, 4]
    around_y = v[1, 1] + v[1, 3]
    assert around_x > 2 * around_y
    swapped = cls(0.2, 0.6).ndf([0, 20, 90], pe).values
    assert swapped[1, 1] == pytest.approx(v[1, 0] + v[1, 4], rel=1e-9)


def test_theta_cdf():
    t = BeckmannTarget(0.5)
    x = np.array([[0.0, 10.0], [45.0, 90.0]])
    c = t.theta_cdf(x)
    assert c.shape == (2, 2)
    assert c[0, 0] == 0.0 and c[1, 1] == 1.0
    n = t.ndf(np.arange(0.0, 91.0, 5.0), [0, 360])
    cum = np.concatenate([[0.0], np.cumsum(n.values[:, 0])])
    np.testing.assert_allclose(t.theta_cdf(np.arange(0.0, 91.0, 5.0)), cum, atol=1e-12)
    assert np.all(np.diff(t.theta_cdf(np.linspace(-5, 95, 101))) >= 0)


@pytest.mark.parametrize("cls", FAMILIES)
@pytest.mark.parametrize(
    "args, name",
    [
        ((0.0,), "alpha"),
        ((-0.5,), "alpha"),
        ((float("nan"),), "alpha"),
        ((float("inf"),), "alpha"),
        (("rough",), "alpha"),
        ((True,), "alpha"),
        ((0.5, 0.0), "alpha_y"),
        ((0.5, float("nan")), "alpha_y"),
        ((0.5, -1), "alpha_y"),
    ],
)
def test_bad_alpha(cls, args, name):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        cls(*args)


def test_D_below_horizon_is_zero():
    for t in (BeckmannTarget(0.5), GGXTarget(0.5, 0.2)):
        d = t.D(np.array([-0.1, 0.0, 0.5 * np.pi, 2.0]), np.array([0.0, 1.0, 2.0, 3.0]))
        assert d[0] == 0.0 and d[3] == 0.0 and d[1] > 0 and np.isfinite(d).all()


# --- measured surfaces against analytic NDFs ------------------------------------------------
def test_gaussian_surface_measures_beckmann():
    # Sampling noise: a 256x256 surface with correlation length 4 cells has ~(256/4)^2 independent
    # patches. Over 60 seeds the per-bin difference to Beckmann(0.4) at 9 theta bins had std up to
    # 0.0034 (bins 20-30 deg) and the max over bins never exceeded 0.009; the mean (bias) was < 6e-4.
    # A 5 % error in alpha shifts a bin by 0.022 and GGX(0.4) by 0.14, so 0.012 separates them.
    te, pe = uniform_edges(9, 1)
    h = generate_heightfield("gaussian", 256, rng=2024, alpha=0.4)
    measured = HeightfieldTarget(h, boundary="periodic").ndf(te, pe).values
    err = np.abs(measured - BeckmannTarget(0.4).ndf(te, pe).values).max()
    assert err < 0.012
    for other in (BeckmannTarget(0.38), BeckmannTarget(0.42), GGXTarget(0.4)):
        assert np.abs(measured - other.ndf(te, pe).values).max() > err


def test_anisotropic_gaussian_surface_measures_anisotropic_beckmann():
    # Rougher along x (alpha = 0.6) than y (alpha_y = 0.2). The phi bins are centred on the axes
    # (0/360 joined, 90, 180, 270) so the slight s_x-s_y correlation inside a triangle (~ -0.035),
    # which tilts the slope ellipse, cancels to first order. Seen noise: max 0.0034 over 4 seeds;
    # the swapped target (x <-> y) differs by 0.11.
    te = np.array([0.0, 10.0, 20.0, 30.0, 45.0, 90.0])
    pe = np.array([0.0, 45.0, 135.0, 225.0, 315.0, 360.0])

    def fold(v):
        v = v.copy()
        v[:, 0] += v[:, -1]
        return v[:, :-1]

    h = generate_heightfield("gaussian", 256, rng=1, alpha=0.6, alpha_y=0.2)
    measured = fold(HeightfieldTarget(h, boundary="periodic").ndf(te, pe).values)
    good = fold(BeckmannTarget(0.6, 0.2).ndf(te, pe).values)
    swapped = fold(BeckmannTarget(0.2, 0.6).ndf(te, pe).values)
    assert np.abs(measured - good).max() < 0.008
    assert np.abs(measured - swapped).max() > 0.05


def test_tilted_plane_direction():
    # h increases with x: slope s_x > 0, normal (-s_x, 0, 1) points to phi = 180 degrees.
    y, x = np.mgrid[0:6, 0:6]
    n = HeightfieldTarget(0.5 * x.astype(float)).ndf(uniform_edges(9, 4)[0], uniform_edges(9, 4)[1])
    assert n.values[2, 2] == pytest.approx(1.0)  # theta = atan(0.5) = 26.6 deg; phi in [180, 270)


# --- heightfield target and files -----------------------------------------------------------
def test_heightfield_target_basics():
    h = generate_heightfield("uniform", 8, rng=0)
    t = HeightfieldTarget(h, boundary="open", dx=1.0)
    assert isinstance(t, Target)
    te, pe = uniform_edges(9, 2)
    got = t.ndf(te, pe)
    ref = measure_ndf(h, theta_edges=te, phi_edges=pe)
    np.testing.assert_array_equal(got.values, ref.values)
    assert not t.heightfield.flags.writeable
    h[0, 0] = 99.0  # a copy is kept
    assert t.heightfield[0, 0] != 99.0
    p = t.params()
    json.dumps(p)
    assert p["kind"] == "heightfield" and p["shape"] == [8, 8] and p["source"] == "array"
    periodic = HeightfieldTarget(t.heightfield, boundary="periodic", dx=0.5).ndf(te, pe)
    ref = measure_ndf(t.heightfield, theta_edges=te, phi_edges=pe, boundary="periodic", dx=0.5)
    np.testing.assert_array_equal(periodic.values, ref.values)


@pytest.mark.parametrize(
    "h, kwargs, word",
    [
        (np.zeros((2, 3, 4)), {}, "2-D"),
        (np.array([[0.0, np.nan], [1.0, 2.0]]), {}, "NaN"),
        (np.zeros((1, 5)), {}, "at least 2"),
        (np.zeros((3, 3)), {"boundary": "wrap"}, "boundary"),
        (np.zeros((3, 3)), {"dx": 0.0}, "dx"),
    ],
)
def test_heightfield_target_rejects(h, kwargs, word):
    with pytest.raises(ValueError, match=word):
        HeightfieldTarget(h, **kwargs)


def test_npy_roundtrip_and_from_file(tmp_path):
    h = generate_heightfield("uniform", (5, 7), rng=3)
    p = tmp_path / "surface.npy"
    np.save(p, h)
    np.testing.assert_array_equal(load_heightfield(p), h)
    t = HeightfieldTarget.from_file(p, height_scale=2.0, boundary="periodic")
    np.testing.assert_array_equal(t.heightfield, 2.0 * h)
    assert t.params()["source"] == str(p) and t.params()["height_scale"] == 2.0
    np.save(tmp_path / "ints.npy", np.arange(12).reshape(3, 4))
    assert load_heightfield(tmp_path / "ints.npy").dtype == np.float64
    with pytest.raises(ValueError, match="height_scale"):
        HeightfieldTarget.from_file(p, height_scale=0.0)


def _write(path, data: bytes):
    path.write_bytes(data)
    return path


@pytest.mark.parametrize(
    "make, word",
    [
        (lambda d: d / "missing.npy", "does not exist"),
        (lambda d: _write(d / "empty.npy", b""), "empty"),
        (lambda d: _write(d / "garbage.npy", b"this is not numpy"), "npy"),
        (lambda d: _write(d / "surface.txt", b"1 2\n3 4\n"), r"\.npy.*\.png"),
        (lambda d: _write(d / "noext", b"1 2\n3 4\n"), r"\.npy.*\.png"),
    ],
)
def test_bad_files(tmp_path, make, word):
    path = make(tmp_path)
    with pytest.raises(ValueError, match=word) as e:
        load_heightfield(path)
    assert os.path.basename(str(path)) in str(e.value)


def test_pickled_npy_is_refused(tmp_path):
    p = tmp_path / "evil.npy"
    np.save(p, np.array([{"a": 1}, None], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match="pickle") as e:
        load_heightfield(p)
    assert "evil.npy" in str(e.value)
    # a raw pickle stream with an .npy name
    import pickle

    q = _write(tmp_path / "raw.npy", pickle.dumps([[1.0, 2.0], [3.0, 4.0]]))
    with pytest.raises(ValueError, match="raw.npy"):
        load_heightfield(q)


@pytest.mark.parametrize(
    "array, word",
    [
        (np.zeros((2, 3, 4)), "2-D"),
        (np.zeros(5), "2-D"),
        (np.zeros((1, 4)), "at least 2"),
        (np.array([[0.0, np.nan], [1.0, 2.0]]), "NaN"),
        (np.array([[0.0, np.inf], [1.0, 2.0]]), "infinite"),
        (np.zeros((3, 3), dtype=complex), "dtype"),
        (np.array(["a", "b"]).reshape(1, 2).repeat(2, 0), "dtype"),
    ],
)
def test_bad_npy_contents(tmp_path, array, word):
    p = tmp_path / "bad_surface.npy"
    np.save(p, array)
    with pytest.raises(ValueError, match=word) as e:
        load_heightfield(p)
    assert "bad_surface.npy" in str(e.value)


def test_npz_is_refused(tmp_path):
    p = tmp_path / "archive.npy"
    with open(p, "wb") as f:
        np.savez(f, h=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="archive.npy"):
        load_heightfield(p)


def test_png_16bit_roundtrip(tmp_path):
    h = generate_heightfield("gaussian", (20, 30), rng=4)
    p = tmp_path / "heightfield.png"
    lo, hi = save_heightfield_png(h, p)
    assert (lo, hi) == (h.min(), h.max())
    with Image.open(p) as im:
        assert im.mode.startswith("I;16") and im.size == (30, 20)
    back = load_heightfield(p)
    assert back.shape == (20, 30)
    assert back.min() == 0.0 and back.max() == 1.0
    np.testing.assert_allclose(back, (h - lo) / (hi - lo), atol=0.5 / 65535 + 1e-12)
    t = HeightfieldTarget.from_file(p, height_scale=hi - lo)
    np.testing.assert_allclose(t.heightfield + lo, h, atol=(hi - lo) * (0.5 / 65535 + 1e-12))
    # constant field -> zeros
    save_heightfield_png(np.full((3, 3), 5.0), tmp_path / "flat.png")
    np.testing.assert_array_equal(load_heightfield(tmp_path / "flat.png"), np.zeros((3, 3)))


def test_png_8bit_scaled_by_depth(tmp_path):
    a = np.array([[0, 51], [204, 255]], dtype=np.uint8)
    Image.fromarray(a).save(tmp_path / "g8.png")
    np.testing.assert_allclose(load_heightfield(tmp_path / "g8.png"), a / 255.0)
    b = np.array([[0, 1000], [30000, 65535]], dtype=np.uint16)
    Image.fromarray(b).save(tmp_path / "g16.png")
    np.testing.assert_allclose(load_heightfield(tmp_path / "g16.png"), b / 65535.0)


@pytest.mark.parametrize("mode", ["RGB", "RGBA", "LA", "P"])
def test_colour_png_is_refused(tmp_path, mode):
    im = Image.new("RGB", (4, 4), (10, 200, 30)).convert(mode)
    p = tmp_path / f"colour_{mode}.png"
    im.save(p)
    with pytest.raises(ValueError, match="grayscale") as e:
        load_heightfield(p)
    assert p.name in str(e.value)


def test_not_a_png(tmp_path):
    p = _write(tmp_path / "fake.png", b"definitely not an image")
    with pytest.raises(ValueError, match="fake.png"):
        load_heightfield(p)
    j = tmp_path / "photo.png"
    Image.new("L", (4, 4)).save(j, format="JPEG")
    with pytest.raises(ValueError, match="photo.png.*not a PNG"):
        load_heightfield(j)


# --- tabulated ------------------------------------------------------------------------------
def test_tabulated_roundtrip_and_rebin(tmp_path):
    src = BeckmannTarget(0.5, 0.3).ndf(*uniform_edges(18, 4))
    p = tmp_path / "table.csv"
    src.to_csv(p)
    t = TabulatedTarget.from_csv(p)
    json.dumps(t.params())
    assert t.params()["source"] == str(p)
    same = t.ndf(*uniform_edges(18, 4))
    np.testing.assert_allclose(same.values, src.values, rtol=1e-15)
    nudged = t.ndf(uniform_edges(18, 4)[0] + 1e-11, uniform_edges(18, 4)[1])
    np.testing.assert_array_equal(nudged.theta_edges[1:-1], uniform_edges(18, 4)[0][1:-1] + 1e-11)
    np.testing.assert_allclose(nudged.values, src.values, rtol=1e-15)
    coarse = t.ndf(*uniform_edges(9, 2))
    np.testing.assert_allclose(coarse.values, src.rebin(*uniform_edges(9, 2)).values, rtol=1e-14)
    np.testing.assert_allclose(coarse.values, BeckmannTarget(0.5, 0.3).ndf(*uniform_edges(9, 2)).values, atol=1e-12)
    with pytest.raises(ValueError, match=r"table.csv.*theta edges.*only those bins"):
        t.ndf(*uniform_edges(7, 4))
    with pytest.raises(ValueError, match="table.csv"):
        t.ndf(*uniform_edges(9, 3))
    with pytest.raises(ValueError, match="NDF"):
        TabulatedTarget(src.values)


def _csv(path, rows):
    lines = ["theta_lo_deg,theta_hi_deg,phi_lo_deg,phi_hi_deg,value"]
    lines += [",".join(str(v) for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


GOOD_ROWS = [(0, 30, 0, 360, 0.5), (30, 60, 0, 360, 0.3), (60, 90, 0, 360, 0.2)]


@pytest.mark.parametrize(
    "rows, word",
    [
        ([(0, 30, 0, 360, "nan"), *GOOD_ROWS[1:]], "NaN"),
        ([(0, 30, 0, 360, -0.1), *GOOD_ROWS[1:]], "non-negative"),
        ([(0, 30, 0, 360, 0), (30, 60, 0, 360, 0), (60, 90, 0, 360, 0)], "all zero"),
        (GOOD_ROWS[1:], "cover 0 to at most 90"),
        ([(0, 30, 0, 180, 0.5), (0, 30, 180, 360, 0.1), *GOOD_ROWS[1:]], "missing"),
        ([(0, 30, 0, 360, "abc"), *GOOD_ROWS[1:]], "non-numeric"),
        ([], "no rows"),
    ],
)
def test_bad_tables(tmp_path, rows, word):
    p = _csv(tmp_path / "bad_table.csv", rows)
    with pytest.raises(ValueError, match=word) as e:
        TabulatedTarget.from_csv(p)
    assert "bad_table.csv" in str(e.value)
    with pytest.raises(ValueError, match="bad_table.csv"):
        make_target("tabulated", path=str(p))


def test_table_may_end_at_theta_max(tmp_path):
    t = TabulatedTarget.from_csv(_csv(tmp_path / "to60.csv", GOOD_ROWS[:2]))
    assert t.table.theta_edges[-1] == 60.0
    np.testing.assert_allclose(t.table.values[:, 0], [0.625, 0.375])


def test_bad_table_files(tmp_path):
    with pytest.raises(ValueError, match="nowhere.csv"):
        TabulatedTarget.from_csv(tmp_path / "nowhere.csv")
    empty = _write(tmp_path / "empty.csv", b"")
    with pytest.raises(ValueError, match="empty.csv.*empty"):
        TabulatedTarget.from_csv(empty)


def test_ndf_rejects_wrong_shape():
    with pytest.raises(ValueError, match="shape"):
        TabulatedTarget(NDF(*uniform_edges(9, 1), np.ones((8, 1))))


# --- factory --------------------------------------------------------------------------------
def test_targets_registry():
    assert set(TARGETS) == {"heightfield", "measured", "beckmann", "ggx", "tabulated"}


def test_make_target_microfacet():
    t = make_target("beckmann", alpha=0.3)
    assert isinstance(t, BeckmannTarget) and t.alpha_y == 0.3
    t = make_target("ggx", alpha=0.3, alpha_y=0.6)
    assert isinstance(t, GGXTarget) and (t.alpha_x, t.alpha_y) == (0.3, 0.6)
    assert make_target("ggx", alpha=0.3, alpha_y=None).alpha_y == 0.3  # None = not given
    p = t.params()
    assert p == {"kind": "ggx", "alpha": 0.3, "alpha_y": 0.6}
    json.dumps(p)
    assert t.name == "ggx"


def test_make_target_heightfield(tmp_path):
    h = generate_heightfield("uniform", 6, rng=0)
    np.save(tmp_path / "t.npy", h)
    t = make_target("heightfield", path=str(tmp_path / "t.npy"), boundary="periodic", dx=0.5)
    np.testing.assert_array_equal(t.heightfield, h)
    assert (t.boundary, t.dx) == ("periodic", 0.5)
    g1 = make_target("heightfield", generator="gaussian", resolution=32, seed=3, alpha=0.3, dx=0.5)
    g2 = make_target("heightfield", generator="gaussian", resolution=32, seed=3, alpha=0.3, dx=0.5)
    np.testing.assert_array_equal(g1.heightfield, g2.heightfield)
    np.testing.assert_array_equal(
        g1.heightfield, generate_heightfield("gaussian", 32, rng=3, alpha=0.3, dx=0.5)
    )
    assert g1.dx == 0.5
    p = g1.params()
    json.dumps(p)
    assert p["generator"] == "gaussian" and p["seed"] == 3 and p["alpha"] == 0.3
    u = make_target("heightfield", generator="uniform", resolution=[4, 5], path=None)
    assert u.shape == (4, 5)


@pytest.mark.parametrize(
    "kind, params, words",
    [
        ("blinn", {}, ["beckmann", "ggx", "heightfield", "tabulated"]),
        ("beckmann", {}, ["alpha"]),
        ("beckmann", {"alpha": 0.2, "beta": 1}, ["beta"]),
        ("ggx", {"alpha": -1}, ["alpha"]),
        ("ggx", {"alpha": 0.1, "alpha_y": "x"}, ["alpha_y"]),
        ("tabulated", {}, ["path"]),
        ("tabulated", {"path": "x.csv", "alpha": 1}, ["alpha"]),
        ("heightfield", {}, ["path", "generator"]),
        ("heightfield", {"path": "a.npy", "generator": "uniform"}, ["path", "generator"]),
        ("heightfield", {"generator": "perlin", "resolution": 8}, ["perlin", "gaussian"]),
        ("heightfield", {"generator": "gaussian"}, ["resolution"]),
        ("heightfield", {"generator": "gaussian", "resolution": 8, "amplitude": 1}, ["amplitude"]),
        ("heightfield", {"generator": "gaussian", "resolution": 8, "seed": -1}, ["seed"]),
        ("heightfield", {"generator": "gaussian", "resolution": 1}, ["resolution"]),
        ("heightfield", {"generator": "gaussian", "resolution": 8, "alpha": 0}, ["alpha"]),
        ("heightfield", {"generator": "uniform", "resolution": 8, "boundary": "x"}, ["boundary"]),
        ("heightfield", {"path": "a.npy", "resolution": 8}, ["resolution"]),
        ("heightfield", {"path": "/no/such/file.npy"}, ["file.npy"]),
        ("heightfield", {"path": "surface.tiff"}, [".npy", ".png"]),
    ],
)
def test_make_target_errors(kind, params, words):
    with pytest.raises(ValueError) as e:
        make_target(kind, **params)
    for w in words:
        assert w in str(e.value)


# --- file diagnostics (ndf2hf.io) -----------------------------------------------------------
def test_random_bytes_npy_is_a_bad_header_not_pickle(tmp_path):
    rng = np.random.default_rng(3)
    for k in range(20):
        data = rng.integers(0, 256, size=200, dtype=np.uint8).tobytes()
        if data[:1] == b"\x80":  # a pickle protocol marker by chance: not the case under test
            continue
        p = _write(tmp_path / f"noise{k}.npy", data)
        with pytest.raises(ValueError, match=r"bad or unknown header") as e:
            load_heightfield(p)
        assert "pickle" not in str(e.value) and p.name in str(e.value)
        assert "\n" not in str(e.value)


def test_moved_names_are_re_exported():
    import ndf2hf.io as nio
    import ndf2hf.targets as nt

    assert nt.load_heightfield is nio.load_heightfield
    assert nt.save_heightfield_png is nio.save_heightfield_png
    assert nt.HEIGHTFIELD_SUFFIXES == nio.HEIGHTFIELD_SUFFIXES


@pytest.mark.parametrize(
    "rows, where",
    [
        ([GOOD_ROWS[0], (30, 60, 0, 360, "nan"), GOOD_ROWS[2]], r"data row 2 \(below the header\), column value"),
        ([GOOD_ROWS[0], GOOD_ROWS[1], (60, "x", 0, 360, 0.2)], r"data row 3 \(below the header\), column theta_hi_deg"),
        ([(0, 30, "inf", 360, 0.5), *GOOD_ROWS[1:]], r"data row 1 \(below the header\), column phi_lo_deg"),
    ],
)
def test_bad_table_value_names_row_and_column(tmp_path, rows, where):
    p = _csv(tmp_path / "bad_cell.csv", rows)
    with pytest.raises(ValueError, match=where) as e:
        TabulatedTarget.from_csv(p)
    assert "bad_cell.csv" in str(e.value) and "\n" not in str(e.value)
