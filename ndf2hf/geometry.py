"""Heightfield facets in plain NumPy: triangles, upward normals, ``theta_m``, ``phi_m``, true areas.

Conventions (``shared/CONTRACT.md``): a heightfield is ``h[y, x]`` with grid spacing ``dx`` along x
(columns) and ``dy`` along y (rows; ``dy`` None means ``dx``). The cell whose lowest corner is
``p00 = (x, y)`` is split into ``T1 = (p00, p10, p11)`` and ``T2 = (p00, p11, p01)``. Each triangle is
a plane ``z = s_x x + s_y y + c`` with

- ``T1``: ``s_x = (h10 - h00) / dx``, ``s_y = (h11 - h10) / dy``
- ``T2``: ``s_x = (h11 - h01) / dx``, ``s_y = (h01 - h00) / dy``

so its upward unit normal is ``m = (-s_x, -s_y, 1) / sqrt(1 + s_x^2 + s_y^2)``, its true area is
``dx dy / 2 * sqrt(1 + s_x^2 + s_y^2)`` and ``tan(theta_m) = sqrt(s_x^2 + s_y^2)``.

Measured heightfields may have missing points (NaN): :func:`facets` with ``allow_missing=True``
drops every triangle with a missing vertex.

Triangles are numbered ``2 * (cy * ncx + cx) + k`` with ``k = 0`` for ``T1`` and ``1`` for ``T2``, where
``ncx`` is the number of cell columns (``nx - 1`` open, ``nx`` periodic). This module is the slow,
obvious reference that the numba kernels in :mod:`ndf2hf.kernels` are tested against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BOUNDARIES = ("open", "periodic")
#: Radians to degrees, used identically by the NumPy reference and the numba kernels.
RAD2DEG = 180.0 / np.pi


def check_boundary(boundary: str) -> str:
    """Return ``boundary`` if it is known, else raise ``ValueError`` listing the choices."""
    if boundary not in BOUNDARIES:
        raise ValueError(f"boundary must be one of {list(BOUNDARIES)}, got {boundary!r}")
    return boundary


def check_heightfield(h, *, name: str = "heightfield", allow_missing: bool = False) -> np.ndarray:
    """Validate a heightfield: a finite 2-D float array with at least 2 points per side.

    With ``allow_missing`` NaN entries (missing points) are allowed, infinities are not.
    Returns it as a C-contiguous float64 array (a copy only when needed).
    """
    a = np.asarray(h)
    if a.dtype == object or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        raise ValueError(f"{name} must be a numeric array, got dtype {a.dtype}")
    if a.ndim != 2:
        raise ValueError(f"{name} must be 2-D (h[y, x]), got shape {a.shape}")
    if min(a.shape) < 2:
        raise ValueError(f"{name} needs at least 2 points per side, got shape {a.shape}")
    a = np.ascontiguousarray(a, dtype=np.float64)
    if allow_missing:
        if np.any(np.isinf(a)):
            raise ValueError(f"{name} contains infinite values")
        if np.all(np.isnan(a)):
            raise ValueError(f"{name} has no valid (non-NaN) points")
    elif not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return a


def check_dx(dx: float, *, name: str = "dx") -> float:
    dx = float(dx)
    if not np.isfinite(dx) or dx <= 0:
        raise ValueError(f"{name} (grid spacing) must be a positive finite number, got {dx}")
    return dx


def check_dy(dy, dx: float) -> float:
    """The spacing along y: ``dx`` when ``dy`` is None, else ``dy`` checked like ``dx``."""
    return float(dx) if dy is None else check_dx(dy, name="dy")


def resolve_spacing(target, dx: float | None, dy: float | None) -> tuple[float, float]:
    """The output spacing ``(dx, dy)``. ``dx`` None: the target's own ``dx`` and (``dy`` None) ``dy``
    when it is a surface (a measured or heightfield target: ``target.heightfield`` and ``target.dx``),
    else 1; ``dy`` None otherwise: ``dx`` (square pixels)."""
    own = dx is None and getattr(target, "heightfield", None) is not None and hasattr(target, "dx")
    dx = check_dx(getattr(target, "dx", 1.0) if own else (1.0 if dx is None else dx))
    return dx, check_dy(getattr(target, "dy", None) if own and dy is None else dy, dx)


def n_cells(shape: tuple[int, int], boundary: str) -> tuple[int, int]:
    """Cells per axis ``(ncy, ncx)``: ``(ny-1, nx-1)`` open, ``(ny, nx)`` periodic."""
    ny, nx = shape
    return (ny - 1, nx - 1) if boundary == "open" else (ny, nx)


def facet_slopes(h: np.ndarray, *, boundary: str = "open", dx: float = 1.0,
                 dy: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Slopes ``(s_x, s_y)`` of every triangle, each shape ``(2 * ncy * ncx,)`` in triangle order.

    NaN heights give NaN slopes in the triangles that touch them."""
    check_boundary(boundary)
    dy = dx if dy is None else dy
    h = np.asarray(h, dtype=np.float64)
    if boundary == "open":
        h00, h10, h01, h11 = h[:-1, :-1], h[:-1, 1:], h[1:, :-1], h[1:, 1:]
    else:
        h00 = h
        h10 = np.roll(h, -1, axis=1)
        h01 = np.roll(h, -1, axis=0)
        h11 = np.roll(h01, -1, axis=1)
    sx = np.stack([(h10 - h00) / dx, (h11 - h01) / dx], axis=-1).reshape(-1)
    sy = np.stack([(h11 - h10) / dy, (h01 - h00) / dy], axis=-1).reshape(-1)
    return sx, sy


@dataclass(frozen=True)
class Facets:
    """Per-triangle quantities of a heightfield, each of shape ``(n_triangles,)``.

    ``theta_m`` and ``phi_m`` are in degrees; ``area`` is the true (not projected) area.
    ``valid`` is None when every triangle is present, else the boolean mask, shape
    ``(n_all_triangles,)`` in triangle order, of the triangles kept (those without a missing vertex).
    """

    s_x: np.ndarray
    s_y: np.ndarray
    theta_m: np.ndarray
    phi_m: np.ndarray
    area: np.ndarray
    valid: np.ndarray | None = None

    @property
    def m(self) -> np.ndarray:
        """Upward unit normals, shape ``(n_triangles, 3)``."""
        n = np.stack([-self.s_x, -self.s_y, np.ones_like(self.s_x)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    @property
    def projected_area(self) -> np.ndarray:
        return self.area * np.cos(np.radians(self.theta_m))


def theta_phi_from_slopes(sx: np.ndarray, sy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``theta_m`` in [0, 90] and ``phi_m`` in [0, 360) degrees from slopes (flat facets get phi 0)."""
    sx = np.asarray(sx, dtype=np.float64)
    sy = np.asarray(sy, dtype=np.float64)
    s2 = sx * sx + sy * sy
    theta = np.arctan(np.sqrt(s2)) * RAD2DEG
    phi = np.arctan2(-sy, -sx) * RAD2DEG
    phi = np.where(phi < 0.0, phi + 360.0, phi)
    phi = np.where((phi >= 360.0) | (s2 == 0.0), 0.0, phi)
    return theta, phi


def facets(h, *, boundary: str = "open", dx: float = 1.0, dy: float | None = None,
           allow_missing: bool = False) -> Facets:
    """All triangles of ``h`` (shape ``(ny, nx)``) with their angles and true areas.

    With ``allow_missing`` the heights may contain NaN (missing points); triangles with a missing
    vertex are dropped (see :attr:`Facets.valid`). Raises ``ValueError`` if none is left.
    """
    h = check_heightfield(h, allow_missing=allow_missing)
    dx = check_dx(dx)
    dy = check_dy(dy, dx)
    sx, sy = facet_slopes(h, boundary=boundary, dx=dx, dy=dy)
    valid = None
    if allow_missing and np.isnan(h).any():
        valid = np.isfinite(sx) & np.isfinite(sy)
        if not valid.any():
            raise ValueError("heightfield has no triangle without a missing vertex")
        sx, sy = sx[valid], sy[valid]
    theta, phi = theta_phi_from_slopes(sx, sy)
    area = 0.5 * dx * dy * np.sqrt(1.0 + sx * sx + sy * sy)
    return Facets(s_x=sx, s_y=sy, theta_m=theta, phi_m=phi, area=area, valid=valid)
