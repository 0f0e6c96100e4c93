"""The per-run figures as requests: plain JSON-able dicts of what each figure shows.

A job builds its ``ndf.png`` and ``heightfield_3d.png`` as requests (no matplotlib needed here),
and :func:`pipelines.plotting.draw_request` draws them, in the job's process or in the figure
drawer's (:mod:`pipelines.figure_drawer`); either way the picture is the same. A request holds
the surfaces as drawn (:func:`crop`), so it stays small at any resolution. The analysis figures
(``masking.png``, ``g2.png``, ``appearance.png``) go the same way as :func:`plot_request`: the
data their ``pipelines.plotting.plot_*`` function takes, arrays carried exactly (:func:`encode`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

#: The kinds of :func:`pipelines.plotting.draw_request`.
REQUEST_KINDS = ("ndf", "heightfield_3d", "plot")
#: The figures of :func:`plot_request`: ``pipelines.plotting.plot_<name>(data)``.
PLOTS = ("masking", "g2", "appearance")


def encode(v):
    """``v`` (dicts, lists, tuples, strings, numbers, NumPy arrays and scalars, nested) as JSON-able
    values; :func:`decode` gives it back with every array's dtype, shape and value (JSON writes a
    float as its shortest repr, which reads back to the same double; NaN and inf included)."""
    if isinstance(v, np.ndarray):
        return {"__array__": v.tolist(), "dtype": v.dtype.str}
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, dict):
        return {str(k): encode(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [encode(x) for x in v]
    return v


def decode(v):
    """The inverse of :func:`encode` (tuples come back as lists)."""
    if isinstance(v, dict):
        if "__array__" in v:
            return np.asarray(v["__array__"], dtype=np.dtype(v["dtype"]))
        return {k: decode(x) for k, x in v.items()}
    if isinstance(v, list):
        return [decode(x) for x in v]
    return v


def check_plot(plot: str) -> str:
    """``plot`` if it is one of :data:`PLOTS`, else ValueError (one line)."""
    if plot not in PLOTS:
        raise ValueError(f"plot must be one of {list(PLOTS)}, got {plot!r}")
    return plot


def plot_request(path, plot: str, data: dict, *, dpi: int = 110) -> dict:
    """What ``pipelines.plotting.save(pipelines.plotting.plot_<plot>(data), path)`` draws, as plain
    values (``plot`` one of :data:`PLOTS`)."""
    check_plot(plot)
    return {"kind": "plot", "path": os.path.abspath(path), "plot": plot, "data": encode(data), "dpi": int(dpi)}

#: Larger heightfields are drawn as their corner of this many points per side (a crop keeps the
#: real facets; striding would alias them), which also keeps plot_surface fast at 1024^2.
MAX_SURFACE_POINTS = 48


def crop(h) -> tuple[np.ndarray, str]:
    """``h`` as the 3-D figures draw it (its corner of :data:`MAX_SURFACE_POINTS` per side at
    most) and a note naming the crop ("" when ``h`` is drawn whole)."""
    h = np.asarray(h, dtype=np.float64)
    if max(h.shape) > MAX_SURFACE_POINTS:
        note = (f"{min(h.shape[0], MAX_SURFACE_POINTS)}x{min(h.shape[1], MAX_SURFACE_POINTS)} corner of "
                f"{h.shape[0]}x{h.shape[1]}")
        return h[:MAX_SURFACE_POINTS, :MAX_SURFACE_POINTS], note
    return h, ""


@dataclass(frozen=True)
class BinnedNDF:
    """An NDF as a request carries it: what the figures read of :class:`ndf2hf.NDF` (edges in
    degrees, values of shape ``(theta_bins, phi_bins)`` summing to 1, as they were), without
    importing the core (the figure drawer's process stays light)."""

    theta_edges: np.ndarray
    phi_edges: np.ndarray
    values: np.ndarray

    @classmethod
    def from_request(cls, d: dict) -> "BinnedNDF":
        return cls(*(np.asarray(d[k], dtype=np.float64) for k in ("theta_edges", "phi_edges", "values")))

    @property
    def theta_bins(self) -> int:
        return self.theta_edges.size - 1

    @property
    def phi_bins(self) -> int:
        return self.phi_edges.size - 1

    def percent(self) -> np.ndarray:
        """As :meth:`ndf2hf.NDF.percent`."""
        return 100.0 * self.values


def _ndf(n) -> dict:
    return {"theta_edges": np.asarray(n.theta_edges).tolist(), "phi_edges": np.asarray(n.phi_edges).tolist(),
            "values": np.asarray(n.values).tolist()}


def ndf_png_request(path, target, measured, *, mse: float | None = None, title: str | None = None,
                    caption: str | None = "auto", dpi: int = 110) -> dict:
    """What :func:`pipelines.plotting.write_ndf_png` draws, as plain values (``target``,
    ``measured``: :class:`ndf2hf.NDF`)."""
    return {"kind": "ndf", "path": os.path.abspath(path), "target": _ndf(target), "measured": _ndf(measured),
            "mse": None if mse is None else float(mse), "title": title, "caption": caption, "dpi": int(dpi)}


def heightfield_3d_png_request(path, h, *, reference=None, title: str = "output heightfield",
                               reference_title: str = "target heightfield", dx: float = 1.0,
                               exaggeration: float | None = None, unit: str = "", dpi: int = 110) -> dict:
    """What :func:`pipelines.plotting.write_heightfield_3d_png` draws, as plain values: the
    surfaces cropped as drawn (:func:`crop`), the crop named in their titles."""
    def panel(a, t):
        c, note = crop(a)
        return c.tolist(), (f"{t}\n({note})" if note else t)

    h_crop, title = panel(h, title)
    ref_crop = None
    if reference is not None:
        ref_crop, reference_title = panel(reference, reference_title)
    return {"kind": "heightfield_3d", "path": os.path.abspath(path), "h": h_crop, "reference": ref_crop,
            "title": title, "reference_title": reference_title, "dx": float(dx),
            "exaggeration": None if exaggeration is None else float(exaggeration), "unit": unit, "dpi": int(dpi)}
