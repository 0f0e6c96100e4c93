"""Rendered appearance (Mitsuba 3, optional): skipped when mitsuba is not installed."""

import math
import sys

import numpy as np
import pytest

from ndf2hf.geometry import facets
from ndf2hf.mesh import export_mesh, heightfield_mesh
from ndf2hf.surfaces import gaussian_heightfield
from ndf2hf.targets import BeckmannTarget, GGXTarget, HeightfieldTarget, TabulatedTarget
from pipelines import render as R

# irradiance-1 disk light of the default angular radius: its radiance, what a mirror shows
LE = 1.0 / (math.pi * math.sin(math.radians(R.DEFAULT_LIGHT_SIZE)) ** 2)


@pytest.fixture(scope="module")
def mi():
    return pytest.importorskip("mitsuba")


def test_unavailable_raises_with_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "mitsuba", None)  # import mitsuba -> ImportError
    assert not R.mitsuba_available()
    with pytest.raises(R.MitsubaUnavailable, match=r"pip install.*\[render\]"):
        R.render_heightfield(np.zeros((4, 4)))


def test_available(mi):
    assert R.mitsuba_available()


@pytest.mark.parametrize("boundary", ["open", "periodic"])
@pytest.mark.parametrize(
    "light,view,lit",
    [
        ((30.0, 0.0), (30.0, 180.0), True),  # mirror direction at the light's centre
        ((40.0, 120.0), (35.0, 300.0), True),  # 5 degrees off, inside the disk
        ((0.0, 0.0), (20.0, 45.0), False),  # 20 degrees off: dark
    ],
)
def test_flat_heightfield_renders_as_a_smooth_plane(mi, boundary, light, view, lit):
    kw = dict(light_dir=light, view_dir=view, spp=4, pixels=16)
    a = R.render_heightfield(np.full((6, 6), 0.3), boundary=boundary, dx=0.5, **kw)
    b = R.render_reference(None, bsdf=R.SMOOTH_CONDUCTOR, **kw)
    assert a.shape == b.shape == (16, 16)
    assert np.allclose(a, b, rtol=0, atol=1e-5 * LE)
    assert np.allclose(a, LE if lit else 0.0, rtol=1e-5, atol=1e-5 * LE)


def test_flat_heightfield_with_rough_bsdf_renders_as_the_rough_plane(mi):
    rough = R.reference_bsdf(GGXTarget(0.3))
    for light, view in [((30.0, 0.0), (30.0, 180.0)), ((45.0, 0.0), (10.0, 90.0))]:
        kw = dict(light_dir=light, view_dir=view, spp=16, pixels=16)
        a = R.render_heightfield(np.zeros((5, 5)), bsdf=rough, **kw).mean()
        b = R.render_reference(GGXTarget(0.3), **kw).mean()
        assert a == pytest.approx(b, rel=0.02)


def test_image_is_registered_with_the_heightfield(mi):
    # left half flat (mirrors the view into the light), right half a +-0.5 sawtooth (dark)
    h = np.zeros((16, 16))
    h[:, 9::2] = 0.5
    kw = dict(boundary="periodic", light_dir=(30.0, 0.0), view_dir=(30.0, 180.0), spp=4, pixels=16)
    img = R.render_heightfield(h, **kw) / LE
    assert img[:, 1:7].mean() > 0.95 and img[:, 9:15].max() < 0.05
    img_t = R.render_heightfield(h.T.copy(), **kw) / LE  # rows: the same along y
    assert img_t[1:7, :].mean() > 0.95 and img_t[9:15, :].max() < 0.05


def test_mean_radiance_is_the_facet_average(mi):
    # seen and lit from straight above, nothing is masked or shadowed: the image mean is the
    # true-area-weighted fraction of facets that mirror +z into the light disk, times its radiance
    h = gaussian_heightfield(32, rng=5, alpha=0.3)
    img = R.render_heightfield(h, boundary="periodic", light_dir=(0.0, 0.0), view_dir=(0.0, 0.0), spp=16)
    f = facets(h, boundary="periodic")
    r = 2.0 * f.m[:, 2:3] * f.m - np.array([0.0, 0.0, 1.0])  # mirror of +z about each normal
    lit = r[:, 2] > math.cos(math.radians(R.DEFAULT_LIGHT_SIZE))
    expected = LE * np.sum(f.area[lit] * f.m[lit, 2]) / h.size
    assert img.mean() == pytest.approx(expected, rel=0.02)


def test_reference_alpha_u_is_along_x(mi):
    t = BeckmannTarget(0.5, 0.15)  # rough along x, smooth along y
    kw = dict(spp=16, pixels=16)
    tilt_x = R.render_reference(t, light_dir=(45.0, 0.0), view_dir=(15.0, 180.0), **kw).mean()
    tilt_y = R.render_reference(t, light_dir=(45.0, 90.0), view_dir=(15.0, 270.0), **kw).mean()
    assert tilt_x > 5.0 * tilt_y  # a half vector tilted 15 deg towards x sees the wide lobe
    swapped = BeckmannTarget(0.15, 0.5)
    assert R.render_reference(swapped, light_dir=(45.0, 90.0), view_dir=(15.0, 270.0), **kw).mean() == (
        pytest.approx(tilt_x, rel=0.02)
    )


@pytest.mark.slow
def test_reference_axis_matches_a_heightfield_rough_along_x(mi):
    h = gaussian_heightfield(64, rng=3, alpha=0.5, alpha_y=0.15)  # slopes mostly along x
    dirs = [((45.0, 0.0), (15.0, 180.0)), ((45.0, 90.0), (15.0, 270.0))]
    kw = dict(boundary="periodic", directions=dirs, spp=16, pixels=32)
    right = R.brdf_grid(h, BeckmannTarget(0.5, 0.15), **kw)
    wrong = R.brdf_grid(h, BeckmannTarget(0.15, 0.5), **kw)
    assert R.brdf_rel_error(right) < 0.3
    assert R.brdf_rel_error(wrong) > max(1.5, 10.0 * R.brdf_rel_error(right))
    assert right["heightfield"][0] > 5.0 * right["heightfield"][1]


def test_brdf_grid_of_a_rough_surface(mi):
    h = gaussian_heightfield(32, rng=2, alpha=0.3)
    pairs = R.render_pairs(h, BeckmannTarget(0.3), boundary="periodic", spp=16, pixels=32)
    table = R.brdf_table(pairs)
    assert list(table.columns) == list(R.BRDF_COLUMNS)
    assert len(table) == len(R.DEFAULT_DIRECTIONS)
    assert np.all(np.isfinite(table[["heightfield", "reference", "rel_diff"]].to_numpy()))
    assert np.all(table["reference"] > 0) and np.all(table["heightfield"] > 0)
    err = R.brdf_rel_error(table)
    assert math.isfinite(err) and 0.0 <= err < 0.5
    fig = R.appearance_figure_data(pairs=pairs)
    assert len(fig["heightfield"]) == len(fig["reference"]) == len(fig["labels"]) == len(R.FIGURE_DIRECTIONS)
    assert fig["heightfield"][0].shape == (32, 32) and fig["vmax"] > 0
    assert fig["rel_diff"][0] == pytest.approx(table["rel_diff"][R.FIGURE_DIRECTIONS[0]])


def test_heightfield_target_is_its_own_perfect_reference(mi):
    h = np.random.default_rng(0).random((8, 8))
    dirs = R.DEFAULT_DIRECTIONS[:2]
    table = R.brdf_grid(h, HeightfieldTarget(h), directions=dirs, spp=4, pixels=16)
    assert np.all(table["rel_diff"] == 0.0)  # same scene, same seed
    assert R.brdf_rel_error(table) == 0.0


def test_bad_arguments(mi):
    h = np.zeros((4, 4))
    with pytest.raises(ValueError, match="view_dir"):
        R.render_heightfield(h, view_dir=(90.0, 0.0))
    with pytest.raises(ValueError, match="light_size_deg"):
        R.render_heightfield(h, light_size_deg=-1.0)
    with pytest.raises(ValueError, match="spp"):
        R.render_heightfield(h, spp=0)
    with pytest.raises(ValueError, match="directions"):
        R.brdf_grid(h, BeckmannTarget(0.3), directions=[(30.0, 0.0)])
    from ndf2hf.ndf import NDF

    tab = TabulatedTarget(NDF(np.array([0.0, 90.0]), np.array([0.0, 360.0]), np.ones((1, 1))))
    with pytest.raises(ValueError, match="beckmann"):
        R.brdf_grid(h, tab)


@pytest.mark.parametrize("suffix", [".ply", ".obj"])
def test_mitsuba_reads_the_exported_mesh(mi, tmp_path, suffix):
    h = np.random.default_rng(1).normal(size=(4, 5))
    path = export_mesh(h, tmp_path / f"hf{suffix}", dx=0.5, boundary="periodic")
    R._mitsuba(R.DEFAULT_VARIANT)
    mesh = mi.load_dict({"type": suffix[1:], "filename": str(path), "face_normals": True})
    params = mi.traverse(mesh)
    pos = np.array(params["vertex_positions"]).reshape(-1, 3)
    faces = np.array(params["faces"]).reshape(-1, 3)
    v, f = heightfield_mesh(h, dx=0.5, boundary="periodic")
    # Mitsuba may renumber vertices; the corners of every face, in order, must be ours
    assert faces.shape == f.shape
    assert np.allclose(pos[faces], v[f].astype(np.float32), atol=1e-6)


@pytest.mark.parametrize("boundary", ["open", "periodic"])
def test_instanced_tiles_render_as_the_tiled_mesh(mi, boundary):
    # the renderer instances one copy (mirrored for open); the exported tiled mesh must look the same
    from ndf2hf.surfaces import uniform_heightfield

    h = uniform_heightfield((7, 9), rng=3)
    kw = dict(spp=4, pixels=16, light_size_deg=10.0, max_depth=3, seed=0)  # with interreflections
    inst = R._heightfield_scene(h, dx=1.0, boundary=boundary, tiles=3, bsdf=None, variant=R.DEFAULT_VARIANT, **kw)
    v, f = heightfield_mesh(h, boundary=boundary, tiles=3)
    whole = R._Scene(inst.mi, {"mesh": R._mesh_shape(inst.mi, v, f, R.SMOOTH_CONDUCTOR)}, center=inst.center,
                     size=inst.size, z_lo=h.min(), z_hi=h.max(), **kw)
    for light, view in [((30.0, 0.0), (30.0, 180.0)), ((45.0, 90.0), (15.0, 270.0)), ((60.0, 0.0), (60.0, 180.0))]:
        a, b = inst.render(light, view), whole.render(light, view)
        assert a.mean() > 0
        # the light is an environment map whose disk edge is interpolated over one texel (0.18 deg):
        # rays that differ in the last float bits near that edge differ by a little (an instancing
        # mistake would differ by O(LE))
        assert np.allclose(a, b, rtol=0, atol=2e-3 * LE)


def test_rel_diff_and_error_handle_zero_references():
    z, one, two = np.zeros((2, 2)), np.ones((2, 2)), np.full((2, 2), 2.0)
    pairs = [
        R.RenderPair((0.0, 0.0), (0.0, 0.0), two, one),  # +1
        R.RenderPair((30.0, 0.0), (30.0, 180.0), z, z),  # both dark: 0
        R.RenderPair((30.0, 0.0), (10.0, 0.0), one, z),  # only the reference dark: NaN, skipped
        R.RenderPair((45.0, 0.0), (15.0, 180.0), z, two),  # -1
    ]
    table = R.brdf_table(pairs)
    assert table["rel_diff"].tolist()[:2] == [1.0, 0.0] and math.isnan(table["rel_diff"][2])
    assert R.brdf_rel_error(table) == pytest.approx(2.0 / 3.0)
    assert math.isnan(R.brdf_rel_error(table.iloc[[2]]))
    csv = table.to_csv(index=False).splitlines()
    assert csv[0] == ",".join(R.BRDF_COLUMNS)


def test_references_rendered_ahead_are_the_ones_render_pairs_makes(mi):
    """A job renders its target's references beside the solve (render_references, one thread
    fewer while spare_core holds); render_pairs given them makes the same pairs, pixel for pixel,
    and renders them afresh when they were made with other settings."""
    import drjit as dr

    from ndf2hf.threads import max_threads

    h = gaussian_heightfield(16, rng=3, alpha=0.4)
    target = GGXTarget(0.4)
    kw = dict(spp=16, pixels=24, tiles=3, seed=5)
    plain = R.render_pairs(h, target, boundary="periodic", **kw)
    R.spare_core()
    try:
        assert dr.thread_count() == max(1, max_threads() - 1)
        ahead = R.render_references(target, **kw)
    finally:
        R.release_core()
    assert dr.thread_count() == max_threads()
    given = R.render_pairs(h, target, boundary="periodic", references=ahead, **kw)
    for a, b in zip(plain, given, strict=True):
        assert np.array_equal(a.heightfield, b.heightfield) and np.array_equal(a.reference, b.reference)
    other = R.render_references(target, **{**kw, "seed": 6})  # another seed: not these pairs' references
    again = R.render_pairs(h, target, boundary="periodic", references=other, **kw)
    assert all(np.array_equal(a.reference, b.reference) for a, b in zip(plain, again, strict=True))
    assert not all(np.array_equal(a.reference, b) for a, b in zip(plain, other.images, strict=True))
