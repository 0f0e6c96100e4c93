"""Heightfields as triangle meshes, and OBJ / PLY export.

The mesh follows ``shared/CONTRACT.md`` exactly: vertex ``(row, col)`` sits at
``(col * dx, row * dx, h[row, col])`` and the cell whose lowest corner is vertex ``(r, c)`` gives the
two faces ``T1 = (p00, p10, p11)`` and ``T2 = (p00, p11, p01)``, in the order of
:func:`ndf2hf.geometry.facets` (``2 * (cy * ncx + cx) + k``). Both are counter-clockwise seen from
above, so the right-hand face normals are the facets' upward normals.

- ``boundary="periodic"``: the ``ny * nx`` cells wrap; the mesh repeats row 0 and column 0 as an extra
  last row and column, so it has ``(ny + 1) * (nx + 1)`` vertices and ``tiles`` x ``tiles``
  translated copies (``(tiles * ny + 1) * (tiles * nx + 1)`` vertices) join seamlessly.
- ``boundary="open"``: the ``(ny - 1) * (nx - 1)`` interior cells, ``ny * nx`` vertices. An open
  heightfield does not tile by translation (its opposite edges differ), so ``tiles > 1`` lays
  *mirrored* copies (copy ``(j, i)`` is reflected in x when ``i - tiles // 2`` is odd and in y when
  ``j - tiles // 2`` is odd), which keeps the surface continuous; the centre copy
  ``(tiles // 2, tiles // 2)`` is the original. A mirrored copy is the exact mirror image of the
  original's triangles (its cells use the other diagonal, faces wound to stay counter-clockwise
  from above), so every copy has the same facets up to the reflection.

With ``tiles > 1`` the faces come copy by copy (copies row-major, ``j`` along y), each copy's faces in
the original's facet order (:func:`tile_copies` lists the copies).

The files are written by hand (no mesh library needed): OBJ as text with 17 significant digits
(float64 round-trips exactly), binary little-endian PLY with ``double`` coordinates and ``int``
indices. Both keep the vertex and face order of :func:`heightfield_mesh`.
"""

from __future__ import annotations

import os
from numbers import Integral

import numpy as np

from .geometry import check_boundary, check_dx, check_heightfield

__all__ = ["MESH_SUFFIXES", "export_mesh", "face_normals", "grid_faces", "heightfield_mesh", "read_mesh", "tile_copies", "tile_heights"]

#: File name suffixes :func:`export_mesh` writes and :func:`read_mesh` reads.
MESH_SUFFIXES = (".obj", ".ply")


def _check_tiles(tiles) -> int:
    if isinstance(tiles, bool) or not isinstance(tiles, (Integral, np.integer)) or int(tiles) < 1:
        raise ValueError(f"tiles must be a positive integer, got {tiles!r}")
    return int(tiles)


def _mirror_index(i: np.ndarray, n: int) -> np.ndarray:
    period = 2 * (n - 1)
    k = np.mod(i, period)
    return np.where(k <= n - 1, k, period - k)


def tile_heights(h, *, boundary: str = "open", tiles: int = 1) -> np.ndarray:
    """The vertex heights of the (tiled) mesh, ``H[row, col]``.

    Periodic: shape ``(tiles * ny + 1, tiles * nx + 1)``, ``H[r, c] = h[r % ny, c % nx]``.
    Open: shape ``(tiles * (ny - 1) + 1, tiles * (nx - 1) + 1)``, mirrored copies around the
    original at copy ``(tiles // 2, tiles // 2)``.
    """
    h = check_heightfield(h)
    check_boundary(boundary)
    tiles = _check_tiles(tiles)
    ny, nx = h.shape
    if boundary == "periodic":
        rows = np.arange(tiles * ny + 1) % ny
        cols = np.arange(tiles * nx + 1) % nx
    else:
        c = tiles // 2
        rows = _mirror_index(np.arange(tiles * (ny - 1) + 1) - c * (ny - 1), ny)
        cols = _mirror_index(np.arange(tiles * (nx - 1) + 1) - c * (nx - 1), nx)
    return h[np.ix_(rows, cols)]


def grid_faces(nvy: int, nvx: int) -> np.ndarray:
    """Faces of a ``nvy`` x ``nvx`` vertex grid (row-major vertex ids), shape ``(2 * cells, 3)``.

    Written into one array (no temporaries of its size: at 1024^2 the faces are 48 MB, and fresh
    memory is what costs, up to seconds when the kernel compacts pages for it)."""
    p00 = np.arange(nvy - 1, dtype=np.int64)[:, None] * nvx + np.arange(nvx - 1, dtype=np.int64)[None, :]
    out = np.empty((nvy - 1, nvx - 1, 2, 3), dtype=np.int64)
    t1, t2 = out[:, :, 0], out[:, :, 1]
    t1[..., 0] = p00  # T1 = (p00, p10, p11)
    np.add(p00, 1, out=t1[..., 1])
    np.add(p00, nvx + 1, out=t1[..., 2])
    t2[..., 0] = p00  # T2 = (p00, p11, p01)
    t2[..., 1] = t1[..., 2]
    np.add(p00, nvx, out=t2[..., 2])
    return out.reshape(-1, 3)


def tile_copies(*, boundary: str = "open", tiles: int = 1) -> list[tuple[int, int, bool, bool]]:
    """The copies of a tiled mesh, row-major: ``(j, i, mirror_y, mirror_x)``.

    Copy ``(j, i)`` covers cells ``j * ncy ..`` along y and ``i * ncx ..`` along x (``ncy, ncx`` the
    cells per side, see :func:`ndf2hf.geometry.n_cells`). Mirrors occur only with ``"open"``.
    """
    check_boundary(boundary)
    tiles = _check_tiles(tiles)
    c = tiles // 2
    odd = boundary == "open"
    return [(j, i, odd and (j - c) % 2 == 1, odd and (i - c) % 2 == 1) for j in range(tiles) for i in range(tiles)]


def _tiled_faces(ny: int, nx: int, boundary: str, tiles: int) -> np.ndarray:
    nly, nlx = (ny + 1, nx + 1) if boundary == "periodic" else (ny, nx)  # vertices per copy
    ncy, ncx = nly - 1, nlx - 1
    nvx = tiles * ncx + 1
    local = grid_faces(nly, nlx)
    lr, lc = local // nlx, local % nlx
    out = []
    for j, i, my, mx in tile_copies(boundary=boundary, tiles=tiles):
        rows = j * ncy + (ncy - lr if my else lr)
        cols = i * ncx + (ncx - lc if mx else lc)
        f = rows * nvx + cols
        out.append(f[:, [0, 2, 1]] if my != mx else f)  # one reflection reverses the winding
    return np.concatenate(out).astype(np.int64)


def heightfield_mesh(h, *, dx: float = 1.0, boundary: str = "open", tiles: int = 1):
    """Triangle mesh of a heightfield.

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``, shape ``(ny, nx)``.
    dx : float
        Grid spacing (x and y); heights are used as they are.
    boundary : {"open", "periodic"}
        Which cells (see the module docstring).
    tiles : int
        Copies per side (``tiles * tiles`` in all).

    Returns
    -------
    vertices : numpy.ndarray
        Shape ``(N, 3)``, float64, ``(col * dx, row * dx, height)``, row-major over the vertex grid.
    faces : numpy.ndarray
        Shape ``(M, 3)``, int64 vertex indices, ``M = 2 * tiles**2 * cells``: copy by copy, each in
        the order of :func:`ndf2hf.geometry.facets` (same boundary); with ``tiles=1`` face ``i`` is
        triangle ``i`` of ``facets``.
    """
    dx = check_dx(dx)
    hv = tile_heights(h, boundary=boundary, tiles=tiles)
    nvy, nvx = hv.shape
    vertices = np.empty((nvy, nvx, 3))  # filled in place: no temporaries of its size
    vertices[..., 0] = np.arange(nvx) * dx
    vertices[..., 1] = (np.arange(nvy) * dx)[:, None]
    vertices[..., 2] = hv
    vertices = vertices.reshape(-1, 3)
    if tiles == 1:
        return vertices, grid_faces(nvy, nvx)
    ny, nx = np.shape(h)
    return vertices, _tiled_faces(ny, nx, boundary, int(tiles))


def face_normals(vertices, faces) -> np.ndarray:
    """Unit right-hand normals ``(v1 - v0) x (v2 - v0)`` of every face, shape ``(M, 3)``."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def _suffix(path: str) -> str:
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in MESH_SUFFIXES:
        raise ValueError(
            f"mesh file {path}: unknown file type {suffix or '(none)'!r}; use one of {list(MESH_SUFFIXES)}"
        )
    return suffix


def export_mesh(h, path, *, dx: float = 1.0, boundary: str = "open", tiles: int = 1) -> str:
    """Write the mesh of :func:`heightfield_mesh` to ``path``: ``.obj`` (text) or ``.ply`` (binary).

    Returns the path written. Raises ``ValueError`` for any other suffix, naming the allowed ones,
    before anything is written.
    """
    path = os.fspath(path)
    suffix = _suffix(path)
    vertices, faces = heightfield_mesh(h, dx=dx, boundary=boundary, tiles=tiles)
    if suffix == ".obj":
        _write_obj(path, vertices, faces)
    else:
        _write_ply(path, vertices, faces)
    return path


def _write_obj(path: str, vertices: np.ndarray, faces: np.ndarray) -> None:
    with open(path, "w", encoding="ascii", newline="\n") as f:
        f.write(f"# ndf2hf heightfield mesh: {len(vertices)} vertices, {len(faces)} faces\n")
        np.savetxt(f, vertices, fmt="v %.17g %.17g %.17g")
        np.savetxt(f, faces + 1, fmt="f %d %d %d")


def _ply_header(nv: int, nf: int) -> bytes:
    return (
        "ply\nformat binary_little_endian 1.0\ncomment ndf2hf heightfield mesh\n"
        f"element vertex {nv}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {nf}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")


_PLY_FACE = np.dtype([("n", "u1"), ("i", "<i4", (3,))])


def _write_ply(path: str, vertices: np.ndarray, faces: np.ndarray) -> None:
    if len(vertices) > np.iinfo(np.int32).max:
        raise ValueError(f"mesh file {path}: {len(vertices)} vertices is too many for PLY int indices")
    rec = np.empty(len(faces), dtype=_PLY_FACE)
    rec["n"] = 3
    rec["i"] = faces
    with open(path, "wb") as f:
        f.write(_ply_header(len(vertices), len(faces)))
        f.write(np.ascontiguousarray(vertices, dtype="<f8").tobytes())
        f.write(rec.tobytes())


def read_mesh(path):
    """Read back a file written by :func:`export_mesh`: ``(vertices (N, 3) float64, faces (M, 3) int64)``.

    Only the subset of OBJ (``v`` and triangular ``f`` lines) and PLY (the exact binary layout) that
    :func:`export_mesh` writes is understood; anything else raises ``ValueError``.
    """
    path = os.fspath(path)
    if _suffix(path) == ".obj":
        return _read_obj(path)
    return _read_ply(path)


def _read_obj(path: str):
    verts, faces = [], []
    with open(path, encoding="ascii") as f:
        for line in f:
            parts = line.split()
            if not parts or parts[0].startswith("#"):
                continue
            if parts[0] == "v" and len(parts) == 4:
                verts.append([float(p) for p in parts[1:]])
            elif parts[0] == "f" and len(parts) == 4:
                faces.append([int(p.split("/")[0]) - 1 for p in parts[1:]])
            else:
                raise ValueError(f"mesh file {path}: unsupported OBJ line {line.strip()!r}")
    return np.array(verts, dtype=np.float64).reshape(-1, 3), np.array(faces, dtype=np.int64).reshape(-1, 3)


def _read_ply(path: str):
    with open(path, "rb") as f:
        data = f.read()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ValueError(f"mesh file {path} is not a PLY file")
    header = data[: end + len(b"end_header\n")]
    counts = {}
    for line in header.decode("ascii").splitlines():
        parts = line.split()
        if parts and parts[0] == "element" and len(parts) == 3:
            counts[parts[1]] = int(parts[2])
    nv, nf = counts.get("vertex", -1), counts.get("face", -1)
    if header != _ply_header(nv, nf):
        raise ValueError(f"mesh file {path}: not the binary PLY layout that export_mesh writes")
    body = data[len(header) :]
    vbytes = nv * 24
    if len(body) != vbytes + nf * _PLY_FACE.itemsize:
        raise ValueError(f"mesh file {path}: truncated or oversized PLY body")
    vertices = np.frombuffer(body[:vbytes], dtype="<f8").reshape(nv, 3).astype(np.float64)
    rec = np.frombuffer(body[vbytes:], dtype=_PLY_FACE)
    if np.any(rec["n"] != 3):
        raise ValueError(f"mesh file {path}: only triangles are supported")
    return vertices, rec["i"].astype(np.int64)
