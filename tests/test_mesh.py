"""Heightfield meshes: the contract's triangulation, tiling, OBJ / PLY files."""

import numpy as np
import pytest

from ndf2hf.geometry import facets
from ndf2hf.mesh import MESH_SUFFIXES, export_mesh, face_normals, heightfield_mesh, read_mesh, tile_heights


@pytest.fixture
def h():
    return np.random.default_rng(7).normal(size=(5, 7))


@pytest.mark.parametrize(
    "boundary,tiles,nv,nf",
    [
        ("open", 1, 5 * 7, 2 * 4 * 6),
        ("periodic", 1, 6 * 8, 2 * 5 * 7),
        ("open", 3, (3 * 4 + 1) * (3 * 6 + 1), 2 * 9 * 4 * 6),
        ("periodic", 3, (3 * 5 + 1) * (3 * 7 + 1), 2 * 9 * 5 * 7),
    ],
)
def test_counts(h, boundary, tiles, nv, nf):
    v, f = heightfield_mesh(h, boundary=boundary, tiles=tiles)
    assert v.shape == (nv, 3) and v.dtype == np.float64
    assert f.shape == (nf, 3) and f.dtype == np.int64
    assert f.min() == 0 and f.max() == nv - 1
    assert np.unique(f).size == nv  # every vertex is used


@pytest.mark.parametrize("boundary", ["open", "periodic"])
def test_vertex_positions(h, boundary):
    v, _ = heightfield_mesh(h, dx=0.25, boundary=boundary)
    nvx = 7 if boundary == "open" else 8
    idx = 2 * nvx + 3  # vertex (row 2, col 3)
    assert v[idx].tolist() == [3 * 0.25, 2 * 0.25, h[2, 3]]
    if boundary == "periodic":  # the extra last column and row repeat column 0 and row 0
        assert v[2 * nvx + 7].tolist() == [7 * 0.25, 2 * 0.25, h[2, 0]]
        assert v[5 * nvx + 0].tolist() == [0.0, 5 * 0.25, h[0, 0]]


def test_single_cell_split_follows_contract():
    h = np.array([[0.0, 0.0], [0.0, 1.0]])  # only p11 raised
    v, f = heightfield_mesh(h)
    # vertices row-major: p00=0, p10=1, p01=2, p11=3; T1 = (p00, p10, p11), T2 = (p00, p11, p01)
    assert f.tolist() == [[0, 1, 3], [0, 3, 2]]
    assert np.allclose(face_normals(v, f), facets(h).m)


@pytest.mark.parametrize("boundary", ["open", "periodic"])
def test_face_normals_equal_facet_normals(h, boundary):
    v, f = heightfield_mesh(h, dx=0.5, boundary=boundary)
    n = face_normals(v, f)
    m = facets(h, boundary=boundary, dx=0.5).m
    assert n.shape == m.shape
    assert np.allclose(n, m, atol=1e-12)  # same order, upward
    assert np.all(n[:, 2] > 0)


@pytest.mark.parametrize("suffix", MESH_SUFFIXES)
@pytest.mark.parametrize("boundary", ["open", "periodic"])
def test_exported_file_round_trips_and_keeps_the_facets(tmp_path, h, suffix, boundary):
    path = export_mesh(h, tmp_path / f"hf{suffix}", dx=0.5, boundary=boundary)
    v, f = read_mesh(path)
    v0, f0 = heightfield_mesh(h, dx=0.5, boundary=boundary)
    assert np.array_equal(v, v0)  # float64 exactly, both formats
    assert np.array_equal(f, f0)
    assert np.allclose(face_normals(v, f), facets(h, boundary=boundary, dx=0.5).m, atol=1e-12)


def test_obj_is_plain_text(tmp_path):
    path = export_mesh(np.zeros((2, 3)), tmp_path / "flat.OBJ")
    lines = [ln for ln in open(path).read().splitlines() if not ln.startswith("#")]
    assert lines[0] == "v 0 0 0" and lines[2] == "v 2 0 0"
    assert lines[6:] == ["f 1 2 5", "f 1 5 4", "f 2 3 6", "f 2 6 5"]


def _triangles(v, f):
    # the set of triangles as coordinates, independent of face order and of the starting corner
    t = v[f]
    k = np.argmin(t[:, :, 0] * 1e6 + t[:, :, 1], axis=1)  # rotate each face to its lowest corner
    t = np.stack([np.roll(t[n], -k[n], axis=0) for n in range(len(t))])
    flat = t.reshape(len(t), -1)
    return flat[np.lexsort(flat.T[::-1])]


def test_periodic_tiles_are_seamless(h):
    v3, f3 = heightfield_mesh(h, dx=0.5, boundary="periodic", tiles=3)
    vt, ft = heightfield_mesh(np.tile(h, (3, 3)), dx=0.5, boundary="periodic")
    # the same vertex grid and the same triangles as the periodic mesh of the 3x3 tiled array
    assert np.array_equal(v3, vt)
    assert np.array_equal(_triangles(v3, f3), _triangles(vt, ft))
    # copy by copy, each in the facets' order, all with the original's normals
    n = face_normals(v3, f3)
    m = facets(h, boundary="periodic", dx=0.5).m
    assert np.allclose(n, np.tile(m, (9, 1)), atol=1e-12)
    assert np.all(np.bincount(f3.ravel(), minlength=len(v3)) > 0)


def test_open_tiles_mirror_around_the_original(h):
    hv = tile_heights(h, boundary="open", tiles=3)
    ny, nx = h.shape
    assert hv.shape == (3 * (ny - 1) + 1, 3 * (nx - 1) + 1)
    assert np.array_equal(hv[ny - 1 : 2 * ny - 1, nx - 1 : 2 * nx - 1], h)  # centre copy
    assert np.array_equal(hv[ny - 1 : 2 * ny - 1, :nx], h[:, ::-1])  # left copy mirrored in x
    assert np.array_equal(hv[:ny, nx - 1 : 2 * nx - 1], h[::-1, :])  # top copy mirrored in y
    # continuous: neighbouring vertices never jump more than the original's largest step
    step = max(np.abs(np.diff(h, axis=0)).max(), np.abs(np.diff(h, axis=1)).max())
    assert np.abs(np.diff(hv, axis=0)).max() <= step and np.abs(np.diff(hv, axis=1)).max() <= step
    v, f = heightfield_mesh(h, dx=0.5, boundary="open", tiles=3)
    n = face_normals(v, f).reshape(9, -1, 3)  # copy by copy
    m = facets(h, boundary="open", dx=0.5).m
    assert np.all(n[..., 2] > 0)  # every copy faces up
    assert np.allclose(n[4], m, atol=1e-12)  # the centre copy is the original
    # copy (j, i) = (1, 0) is mirrored in x: the same facets with n_x negated
    assert np.allclose(n[3], m * [-1.0, 1.0, 1.0], atol=1e-12)
    assert np.allclose(n[1], m * [1.0, -1.0, 1.0], atol=1e-12)  # (0, 1): mirrored in y
    assert np.allclose(n[0], m * [-1.0, -1.0, 1.0], atol=1e-12)  # (0, 0): both
    assert np.all(np.bincount(f.ravel(), minlength=len(v)) > 0)


def test_tiled_mesh_has_no_duplicate_or_missing_cells(h):
    for boundary in ("open", "periodic"):
        v, f = heightfield_mesh(h, boundary=boundary, tiles=3)
        t = _triangles(v, f)
        assert len(np.unique(t, axis=0)) == len(t)
        # projected areas add up to the tiled ground area exactly
        e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
        proj = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        assert np.all(proj > 0)
        span = v[:, :2].max(axis=0) - v[:, :2].min(axis=0)
        assert np.isclose(proj.sum(), span[0] * span[1])


@pytest.mark.parametrize("name", ["hf.stl", "hf", "hf.obj.gz"])
def test_bad_extension_names_the_allowed_ones(tmp_path, h, name):
    with pytest.raises(ValueError, match=r"\.obj.*\.ply"):
        export_mesh(h, tmp_path / name)
    assert not (tmp_path / name).exists()


@pytest.mark.parametrize(
    "kwargs,match",
    [({"tiles": 0}, "tiles"), ({"tiles": 1.5}, "tiles"), ({"boundary": "wrap"}, "boundary"), ({"dx": -1}, "dx")],
)
def test_bad_arguments(h, kwargs, match):
    with pytest.raises(ValueError, match=match):
        heightfield_mesh(h, **kwargs)


def test_read_rejects_foreign_files(tmp_path):
    p = tmp_path / "quad.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    with pytest.raises(ValueError, match="unsupported OBJ line"):
        read_mesh(p)
    q = tmp_path / "ascii.ply"
    q.write_text("ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    with pytest.raises(ValueError, match="binary PLY layout"):
        read_mesh(q)
