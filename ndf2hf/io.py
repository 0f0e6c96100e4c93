"""Reading and writing files: heightfields (``.npy``, ``.png``) and tabulated NDFs (CSV).

Every reader validates what it reads and raises ``ValueError`` with one line naming the file and
the problem (never a traceback from the library underneath). Measured instrument topographies are
read through SurfaceTopography (the optional extra ``measured``) by :func:`read_topography`.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass

import numpy as np

from .geometry import check_heightfield

__all__ = [
    "HEIGHTFIELD_SUFFIXES",
    "MeasuredTopography",
    "TOPOGRAPHY_SUFFIXES",
    "load_heightfield",
    "read_topography",
    "vertex_normals",
    "write_maps",
    "write_topography",
    "read_ndf_csv",
    "save_heightfield_png",
]

#: File name suffixes :func:`load_heightfield` reads.
HEIGHTFIELD_SUFFIXES = (".npy", ".png")

_NPY_MAGIC = b"\x93NUMPY"
_ZIP_MAGIC = b"PK\x03\x04"


def check_readable_file(path, what: str) -> str:
    """``path`` as a string if it is an existing, non-empty regular file, else ``ValueError``."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ValueError(f"{what} {path} does not exist")
    if not os.path.isfile(path):
        raise ValueError(f"{what} {path} is not a regular file")
    if os.path.getsize(path) == 0:
        raise ValueError(f"{what} {path} is empty")
    return path


def load_heightfield(path) -> np.ndarray:
    """Read a heightfield ``h[y, x]`` from a ``.npy`` or a grayscale ``.png`` file.

    ``.npy`` files are read with ``allow_pickle=False`` (never unpickled) and must hold a plain
    numeric 2-D array. ``.png`` files must be single-channel grayscale, 8- or 16-bit; their values are
    scaled to [0, 1] by the bit depth (divided by 255 or 65535).

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    numpy.ndarray
        Heights, shape ``(ny, nx)`` with ``ny, nx >= 2``, float64, finite.

    Raises
    ------
    ValueError
        Naming the file and the problem: unknown suffix, missing or empty file, bad or unknown
        ``.npy`` header, pickled or object data, not an array, not 2-D, too small, NaN or infinite
        values, colour or unreadable PNG.
    """
    path = os.fspath(path)
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in HEIGHTFIELD_SUFFIXES:
        raise ValueError(
            f"heightfield file {path}: unknown file type {suffix or '(none)'!r}; "
            f"use one of {list(HEIGHTFIELD_SUFFIXES)}"
        )
    check_readable_file(path, "heightfield file")
    a = _load_npy(path) if suffix == ".npy" else _load_png(path)
    return check_heightfield(a, name=f"heightfield file {path}")


def _npy_magic_problem(path: str) -> str | None:
    """Why the file's first bytes are not an ``.npy`` header, or None if they are."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(_NPY_MAGIC))
    except OSError as e:
        return f"cannot be read: {e.strerror or e}"
    if head == _NPY_MAGIC:
        return None
    if head.startswith(_ZIP_MAGIC):
        return "is an .npz archive, not a single .npy array"
    if len(head) >= 2 and head[0] == 0x80 and 2 <= head[1] <= 5:
        return "holds a pickle stream, which is never loaded; save a plain numeric array with numpy.save"
    return "is not a .npy file: bad or unknown header (no \\x93NUMPY magic); save it with numpy.save"


def _load_npy(path: str) -> np.ndarray:
    problem = _npy_magic_problem(path)
    if problem is not None:
        raise ValueError(f"heightfield file {path} {problem}")
    try:
        a = np.load(path, allow_pickle=False)
    except ValueError as e:
        if "pickle" in str(e).lower():
            raise ValueError(
                f"heightfield file {path} holds pickled (object) data, which is never loaded; "
                "save a plain numeric array with numpy.save"
            ) from None
        raise ValueError(f"heightfield file {path} is not a valid .npy file: {_one_line(e)}") from None
    except (OSError, EOFError) as e:
        raise ValueError(f"heightfield file {path} cannot be read as .npy: {_one_line(e)}") from None
    if not isinstance(a, np.ndarray):
        close = getattr(a, "close", None)
        if close is not None:
            close()
        raise ValueError(f"heightfield file {path} is an .npz archive, not a single .npy array")
    if a.dtype.kind not in "biuf":
        raise ValueError(
            f"heightfield file {path} must hold a real numeric array, got dtype {a.dtype}"
        )
    return a


def _load_png(path: str) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            im.load()
            mode = im.mode
            fmt = im.format
            if mode == "L":
                depth = 8
            elif mode in ("I;16", "I;16B", "I;16L", "I"):
                depth = 16
            else:
                raise ValueError(
                    f"heightfield file {path} must be a grayscale 8- or 16-bit PNG, got image mode "
                    f"{mode!r} (colour, palette or alpha images are not heightfields)"
                )
            a = np.asarray(im)
    except Image.DecompressionBombError as e:
        raise ValueError(f"heightfield file {path} is too large an image: {_one_line(e)}") from None
    except (UnidentifiedImageError, OSError, SyntaxError) as e:
        raise ValueError(f"heightfield file {path} is not a readable PNG image: {_one_line(e)}") from None
    if fmt != "PNG":
        raise ValueError(f"heightfield file {path} is a {fmt} image, not a PNG")
    if a.ndim != 2:
        raise ValueError(f"heightfield file {path} must be single-channel, got array shape {a.shape}")
    return a.astype(np.float64) / (2.0**depth - 1.0)


def save_heightfield_png(h, path) -> tuple[float, float]:
    """Write ``h`` (shape ``(ny, nx)``) as a 16-bit grayscale PNG, min..max mapped to 0..65535.

    A constant field is written as all zeros. Reading it back with :func:`load_heightfield` gives
    ``(h - min) / (max - min)`` to within ``0.5 / 65535``.

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``.
    path : str or os.PathLike
        Output file.

    Returns
    -------
    (float, float)
        The ``(min, max)`` of ``h`` that 0 and 65535 stand for.
    """
    from PIL import Image

    a = check_heightfield(h)
    lo, hi = float(a.min()), float(a.max())
    if hi > lo:
        q = np.rint((a - lo) / (hi - lo) * 65535.0)
    else:
        q = np.zeros_like(a)
    # zlib level 1: 5x faster than PIL's default 6 at 1024^2 (0.09 s against 0.45 s) for a file 6 % larger
    Image.fromarray(np.clip(q, 0, 65535).astype(np.uint16)).save(os.fspath(path), format="PNG", compress_level=1)
    return lo, hi


# --- tabulated NDFs -----------------------------------------------------------------------------
def read_ndf_csv(path):
    """Read a tabulated NDF (the contract's CSV columns ``theta_lo_deg, theta_hi_deg, phi_lo_deg,
    phi_hi_deg, value``) as an :class:`~ndf2hf.ndf.NDF`.

    Raises ``ValueError`` naming the file and the problem: missing columns; a non-numeric, missing,
    NaN or infinite value (naming its row, counted from 1 after the header, and its column);
    negative values, all zero, bins that do not form a grid covering theta 0-90 and phi 0-360.
    """
    from .ndf import CSV_COLUMNS, NDF

    path = os.fspath(path)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise ValueError(f"cannot read NDF table {path}: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise ValueError(f"NDF table {path} is not a text CSV file") from None
    except csv.Error as e:
        raise ValueError(f"NDF table {path} is not a valid CSV file: {_one_line(e)}") from None
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise ValueError(f"NDF table {path} is empty")
    header = [c.strip() for c in rows[0]]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise ValueError(f"NDF table {path} lacks columns {missing}; expected {list(CSV_COLUMNS)}")
    if len(rows) < 2:
        raise ValueError(f"NDF table {path} has a header but no rows")
    cols = [header.index(c) for c in CSV_COLUMNS]
    data = np.empty((len(rows) - 1, len(CSV_COLUMNS)), dtype=np.float64)
    for i, r in enumerate(rows[1:]):
        for j, (name, c) in enumerate(zip(CSV_COLUMNS, cols)):
            where = f"NDF table {path}, data row {i + 1} (below the header), column {name}"
            if c >= len(r) or not r[c].strip():
                raise ValueError(f"{where}: missing value")
            try:
                v = float(r[c])
            except ValueError:
                raise ValueError(f"{where}: non-numeric value {r[c].strip()!r}") from None
            if not np.isfinite(v):
                raise ValueError(f"{where}: {r[c].strip()!r} (NaN or infinite values are not allowed)")
            data[i, j] = v
    try:
        return NDF.from_table(data[:, 0], data[:, 1], data[:, 2], data[:, 3], data[:, 4])
    except ValueError as e:
        raise ValueError(f"NDF table {path}: {e}") from None


def _one_line(e: BaseException) -> str:
    """An exception's message on one line."""
    return " ".join(str(e).split()) or type(e).__name__


# --- measured topographies (SurfaceTopography) --------------------------------------------------
@dataclass(frozen=True, eq=False)
class MeasuredTopography:
    """A 2-D instrument topography as read by :func:`read_topography`.

    Attributes:
        heights: ``h[y, x]``, shape ``(ny, nx)``, float64, read-only; NaN marks missing points.
        dx: spacing along x (columns), ``physical_sizes[0] / nb_grid_pts[0]``, in ``unit``.
        dy: spacing along y (rows), ``physical_sizes[1] / nb_grid_pts[1]``, in ``unit``.
        unit: the file's length unit (of the spacings and of the heights), e.g. ``"nm"``.
        source: the path read.
        periodic: whether the file says the topography is periodic.
    """

    heights: np.ndarray
    dx: float
    dy: float
    unit: str
    source: str
    periodic: bool = False

    @property
    def n_missing(self) -> int:
        return int(np.isnan(self.heights).sum())


def read_topography(path) -> MeasuredTopography:
    """Read any 2-D topography :func:`SurfaceTopography.read_topography` reads.

    Heights ``h[y, x]`` are ``topography.heights()`` transposed (SurfaceTopography indexes x first);
    masked points become NaN. ``dx = physical_sizes[0] / nb_grid_pts[0]`` and
    ``dy = physical_sizes[1] / nb_grid_pts[1]``, in the file's unit.

    Raises ``ValueError`` with one line naming the file when it is missing, unreadable, corrupt,
    not a uniform 2-D map, without physical sizes or without any valid point.
    """
    path = check_readable_file(path, "topography file")
    try:
        import SurfaceTopography
    except ImportError:  # pragma: no cover - depends on the environment
        raise ValueError(
            f"topography file {path}: reading instrument files needs SurfaceTopography "
            "(pip install 'ndf2hf[measured]')"
        ) from None
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            topo = SurfaceTopography.read_topography(path)
            dim = int(topo.dim)
            if dim == 2 and not topo.is_uniform:
                raise ValueError("not a uniform grid")
            if dim == 2:
                raw = topo.heights()
                nb = tuple(int(n) for n in topo.nb_grid_pts)
                sizes = tuple(float(s) for s in topo.physical_sizes)
                unit = topo.unit
                periodic = bool(topo.is_periodic)
    except Exception as e:  # the readers raise anything from struct.error to KeyError
        msg = _one_line(e)
        if msg.startswith("tried ") or "tried " in msg[:40]:  # every reader refused the file
            msg = "no SurfaceTopography reader recognises it (unknown format or corrupt file)"
        elif len(msg) > 200:
            msg = msg[:197] + "..."
        raise ValueError(f"topography file {path} cannot be read as a topography: {msg}") from None
    if dim != 2:
        raise ValueError(f"topography file {path} holds a {dim}-D line scan, not a 2-D topography")
    if not all(np.isfinite(s) and s > 0 for s in sizes):
        raise ValueError(f"topography file {path} has no valid physical size, got {sizes}")
    if np.ma.isMaskedArray(raw):
        a = np.ma.filled(raw.astype(np.float64), np.nan)
    else:
        a = np.asarray(raw, dtype=np.float64)
    a = np.ascontiguousarray(a.T)
    if a.shape != (nb[1], nb[0]):
        raise ValueError(f"topography file {path}: heights of shape {a.shape} do not match nb_grid_pts {nb}")
    if np.any(np.isinf(a)):
        a = np.where(np.isinf(a), np.nan, a)
    check_heightfield(a, name=f"topography file {path}", allow_missing=True)
    a.setflags(write=False)
    return MeasuredTopography(heights=a, dx=sizes[0] / nb[0], dy=sizes[1] / nb[1],
                              unit=str(unit) if unit else "", source=path, periodic=periodic)


#: Suffixes :func:`write_topography` writes (both read back by SurfaceTopography).
TOPOGRAPHY_SUFFIXES = (".nc", ".x3p")


def write_topography(path, h, *, dx: float, dy: float | None = None, unit: str = "", periodic: bool = False) -> str:
    """Write heights ``h[y, x]`` with spacings ``dx`` (along x) and ``dy`` (along y, default ``dx``)
    and their length unit as a topography that SurfaceTopography reads: NetCDF (``.nc``, exact,
    keeps ``periodic``) or ISO 25178-72 XML 3-D (``.x3p``, which SurfaceTopography stores in metres).
    :func:`read_topography` gives back ``h``, ``dx``, ``dy`` and ``unit`` (``.nc``). Returns the path.
    """
    from .geometry import check_dx, check_dy

    path = os.fspath(path)
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in TOPOGRAPHY_SUFFIXES:
        raise ValueError(f"topography file {path}: can write only {list(TOPOGRAPHY_SUFFIXES)}, not {suffix or '(none)'!r}")
    a = check_heightfield(h, name="heights to write")
    dx = check_dx(dx)
    dy = check_dy(dy, dx)
    import SurfaceTopography

    ny, nx = a.shape
    topo = SurfaceTopography.Topography(a.T.copy(), physical_sizes=(nx * dx, ny * dy), unit=unit or None,
                                        periodic=bool(periodic))
    if suffix == ".nc":
        topo.to_netcdf(path)
    else:
        topo.to_x3p(path)
    return path


def _write_png16(path: str, rgb: np.ndarray) -> None:
    """A 16-bit-per-channel RGB PNG (Pillow writes only 8-bit RGB), rows top to bottom."""
    import struct
    import zlib

    h, w, _ = rgb.shape
    raw = np.empty((h, 1 + w * 6), dtype=np.uint8)
    raw[:, 0] = 0  # filter: none
    raw[:, 1:] = rgb.astype(">u2").view(np.uint8).reshape(h, w * 6)

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n")
        f.write(chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 2, 0, 0, 0)))
        f.write(chunk(b"IDAT", zlib.compress(raw.tobytes(), 6)))
        f.write(chunk(b"IEND", b""))


def vertex_normals(h, *, dx: float = 1.0, dy: float | None = None, periodic: bool = True) -> np.ndarray:
    """Unit upward normals at the grid points, shape ``(ny, nx, 3)``, from central differences
    (one-sided at the edges of a non-periodic field): ``(-dh/dx, -dh/dy, 1) / norm``."""
    from .geometry import check_dx, check_dy

    a = check_heightfield(h)
    dx = check_dx(dx)
    dy = check_dy(dy, dx)
    if periodic:
        gx = (np.roll(a, -1, axis=1) - np.roll(a, 1, axis=1)) / (2.0 * dx)
        gy = (np.roll(a, -1, axis=0) - np.roll(a, 1, axis=0)) / (2.0 * dy)
    else:
        gy, gx = np.gradient(a, dy, dx)
    n = np.stack([-gx, -gy, np.ones_like(a)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def write_maps(stem, h, *, dx: float, dy: float | None = None, unit: str = "", periodic: bool = True) -> dict:
    """Write a 16-bit height map ``STEM_height.png`` (min..max of ``h`` as 0..65535), a 16-bit RGB
    normal map ``STEM_normal.png`` (:func:`vertex_normals`, each component ``n`` as
    ``(n + 1) / 2 * 65535``; +x right, +y down the image rows, +z out) and ``STEM_maps.json``
    with their scale: ``height_min``, ``height_max`` (in ``unit``), ``dx``, ``dy``, ``unit``,
    ``periodic`` and the encodings. Row 0 of the images is ``y = 0``. Returns that JSON's content.
    """
    import json

    from .geometry import check_dx, check_dy

    stem = os.fspath(stem)
    dx = check_dx(dx)
    dy = check_dy(dy, dx)
    lo, hi = save_heightfield_png(h, stem + "_height.png")
    n = vertex_normals(h, dx=dx, dy=dy, periodic=periodic)
    _write_png16(stem + "_normal.png", np.clip(np.rint((n + 1.0) * 0.5 * 65535.0), 0, 65535))
    meta = {
        "height_png": os.path.basename(stem + "_height.png"),
        "normal_png": os.path.basename(stem + "_normal.png"),
        "height_min": lo,
        "height_max": hi,
        "height_encoding": "h = height_min + value / 65535 * (height_max - height_min)",
        "normal_encoding": "n = value / 65535 * 2 - 1, (x, y, z) in (R, G, B); x along columns, y along rows",
        "dx": dx,
        "dy": dy,
        "unit": unit,
        "periodic": bool(periodic),
        "shape": [int(v) for v in np.shape(h)],
    }
    with open(stem + "_maps.json", "w", encoding="utf-8") as f:
        json.dump(meta, f, indent=2)
    return meta
