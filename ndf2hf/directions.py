"""Directions of incidence/view for masking: ``omega = (sin t cos p, sin t sin p, cos t)``, degrees.

``t = theta_i`` in ``[0, 90)`` and ``p = phi_i`` (any real) are in **degrees**, ``p`` measured like
``phi_m`` (``atan2(y, x)``, x along columns of ``h[y, x]``); ``omega`` points from the surface
towards the viewer (or light).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["DEG", "check_directions", "check_theta", "direction_grid", "omega"]

#: Degrees to radians.
DEG = math.pi / 180.0


def check_directions(directions) -> tuple[np.ndarray, np.ndarray, tuple]:
    """``(theta_deg, phi_deg, shape)`` from an array of shape ``(..., 2)``; raises ``ValueError``."""
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim < 1 or d.shape[-1] != 2:
        raise ValueError(
            f"directions must have shape (..., 2) holding (theta_i_deg, phi_i_deg), got shape {d.shape}"
        )
    theta = d[..., 0].ravel()
    phi = d[..., 1].ravel()
    check_theta(theta)
    if not np.all(np.isfinite(phi)):
        raise ValueError("phi_i contains NaN or infinite values")
    return theta, phi, d.shape[:-1]


def check_theta(theta: np.ndarray) -> None:
    """Raise ``ValueError`` unless every ``theta`` (degrees) is finite and in ``[0, 90)``."""
    if not np.all(np.isfinite(theta)):
        raise ValueError("theta_i contains NaN or infinite values")
    if np.any((theta < 0.0) | (theta >= 90.0)):
        raise ValueError(
            f"theta_i must be in [0, 90) degrees, got values from {theta.min():g} to {theta.max():g}"
        )


def direction_grid(theta_deg, phi_deg) -> np.ndarray:
    """All ``(theta_i, phi_i)`` pairs, theta-major, shape ``(n_theta * n_phi, 2)`` (degrees)."""
    t = np.atleast_1d(np.asarray(theta_deg, dtype=np.float64)).ravel()
    p = np.atleast_1d(np.asarray(phi_deg, dtype=np.float64)).ravel()
    tt, pp = np.meshgrid(t, p, indexing="ij")
    return np.stack([tt.ravel(), pp.ravel()], axis=-1)


def omega(theta_deg: float, phi_deg: float) -> tuple[float, float, float]:
    """Unit vector ``(omega_x, omega_y, omega_z)`` of direction ``(theta_deg, phi_deg)``."""
    t = theta_deg * DEG
    p = phi_deg * DEG
    st = math.sin(t)
    return st * math.cos(p), st * math.sin(p), math.cos(t)

