"""Every figure of the pipelines (matplotlib, Agg backend; nothing is shown on screen).

- :func:`plot_ndf`: target beside measured, as in the seed paper's figures 4-8 (bar charts of the
  relative frequency in percent over ``theta_m``; for 2-D NDFs also theta x phi heat maps).
- :func:`plot_heightfield`: a heightfield as an image.
- :func:`plot_heightfield_3d`: a 3-D surface coloured green (low) to red (high), as the paper's
  figures 7 and 9; optionally beside a reference (the target's heightfield).
- :func:`plot_curves`: loss curves (MSE against iteration, log y), one or many overlaid.

Every function returns a :class:`matplotlib.figure.Figure`; :func:`save` writes and closes it.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

#: Low = green, high = red (the paper's figures 7 and 9).
HEIGHT_CMAP = "RdYlGn_r"
TARGET_COLOR = "#4c72b0"
MEASURED_COLOR = "#dd8452"


def save(fig: Figure, path: os.PathLike | str, *, dpi: int = 110) -> None:
    """Write ``fig`` as PNG and close it."""
    fig.savefig(os.fspath(path), format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)


def to_png_bytes(fig: Figure, *, dpi: int = 110) -> bytes:
    """``fig`` as PNG bytes (the figure is closed)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _theta_bars(ax, ndf, color: str, title: str, ymax: float) -> None:
    pct = ndf.percent().sum(axis=1)
    edges = np.asarray(ndf.theta_edges)
    ax.bar(edges[:-1], pct, width=np.diff(edges), align="edge", color=color, edgecolor="black", linewidth=0.5)
    ax.set_xlim(edges[0], edges[-1])
    ax.set_ylim(0, ymax)
    ax.set_xticks(edges if edges.size <= 19 else np.linspace(0, 90, 10))
    ax.set_xlabel("theta_m (deg)")
    ax.set_ylabel("relative frequency (%)")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)


def _heat(ax, ndf, title: str, vmax: float):
    im = ax.pcolormesh(ndf.phi_edges, ndf.theta_edges, ndf.percent(), cmap="viridis", vmin=0, vmax=vmax,
                       shading="flat")
    ax.set_xlabel("phi_m (deg)")
    ax.set_ylabel("theta_m (deg)")
    ax.set_title(title)
    return im


def plot_ndf(target, measured, *, mse: float | None = None, title: str | None = None) -> Figure:
    """Target NDF beside measured NDF (both :class:`ndf2hf.NDF` with the same bins).

    Bars of the relative frequency (%) over ``theta_m`` (summed over phi); when the NDFs have more
    than one phi bin, a second row shows both as theta x phi heat maps on one colour scale.
    """
    two_d = target.phi_bins > 1 or measured.phi_bins > 1
    fig, axes = plt.subplots(2 if two_d else 1, 2, figsize=(10, 7.6 if two_d else 3.8), squeeze=False,
                             layout="constrained")
    ymax = 1.1 * max(target.percent().sum(axis=1).max(), measured.percent().sum(axis=1).max(), 1e-9)
    _theta_bars(axes[0, 0], target, TARGET_COLOR, "target NDF", ymax)
    _theta_bars(axes[0, 1], measured, MEASURED_COLOR,
                "measured NDF" + ("" if mse is None else f" (MSE {mse:.4g})"), ymax)
    if two_d:
        vmax = max(target.percent().max(), measured.percent().max(), 1e-9)
        _heat(axes[1, 0], target, "target, theta x phi (%)", vmax)
        im = _heat(axes[1, 1], measured, "measured, theta x phi (%)", vmax)
        fig.colorbar(im, ax=axes[1, :].tolist(), label="relative frequency (%)")
    if title:
        fig.suptitle(title)
    return fig


def plot_heightfield(h, *, title: str = "heightfield", dx: float = 1.0) -> Figure:
    """``h[y, x]`` as an image (x to the right, y down as in the array), with a colour bar."""
    h = np.asarray(h, dtype=np.float64)
    ny, nx = h.shape
    fig, ax = plt.subplots(figsize=(4.6, 4))
    im = ax.imshow(h, cmap=HEIGHT_CMAP, origin="upper", interpolation="nearest",
                   extent=(-0.5 * dx, (nx - 0.5) * dx, (ny - 0.5) * dx, -0.5 * dx))
    fig.colorbar(im, ax=ax, label="height")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(title)
    return fig


#: Larger heightfields are drawn as their corner of this many points per side (a crop keeps the
#: real facets; striding would alias them), which also keeps plot_surface fast at 1024^2.
MAX_SURFACE_POINTS = 96


def _surface(ax, h, title: str, dx: float, zlim=None) -> None:
    h = np.asarray(h, dtype=np.float64)
    if max(h.shape) > MAX_SURFACE_POINTS:
        title = f"{title}\n({min(h.shape[0], MAX_SURFACE_POINTS)}x{min(h.shape[1], MAX_SURFACE_POINTS)} corner of {h.shape[0]}x{h.shape[1]})"
        h = h[:MAX_SURFACE_POINTS, :MAX_SURFACE_POINTS]
    ny, nx = h.shape
    X, Y = np.meshgrid(np.arange(nx) * dx, np.arange(ny) * dx)
    lo, hi = float(h.min()), float(h.max())
    norm = matplotlib.colors.Normalize(lo, hi if hi > lo else lo + 1.0)
    # plot_surface colours the quad starting at [i, j] with facecolors[i, j]: use the quad's mean
    quad = h.copy()
    if ny > 1 and nx > 1:
        quad[:-1, :-1] = 0.25 * (h[:-1, :-1] + h[1:, :-1] + h[:-1, 1:] + h[1:, 1:])
    colors = plt.get_cmap(HEIGHT_CMAP)(norm(quad))
    edges = max(ny, nx) <= 32
    ax.plot_surface(X, Y, h, facecolors=colors, rstride=1, cstride=1, linewidth=0.2 if edges else 0.0,
                    edgecolor="k" if edges else None, antialiased=True, shade=not edges)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("height")
    if zlim is not None:
        ax.set_zlim(*zlim)
    ax.set_title(title)
    ax.view_init(elev=35, azim=-60)


def plot_heightfield_3d(h, *, reference=None, title: str = "output heightfield",
                        reference_title: str = "target heightfield", dx: float = 1.0) -> Figure:
    """``h`` as a 3-D surface, green (low) to red (high); with ``reference``, the two side by side
    (reference first) on one height axis, as the paper's figure 9."""
    panels = [(reference, reference_title)] if reference is not None else []
    panels.append((h, title))
    zs = np.concatenate([np.ravel(p) for p, _ in panels])
    zlim = (float(zs.min()), float(zs.max()) if zs.max() > zs.min() else float(zs.min()) + 1.0)
    fig = plt.figure(figsize=(5.2 * len(panels), 4.4))
    for i, (a, t) in enumerate(panels):
        _surface(fig.add_subplot(1, len(panels), i + 1, projection="3d"), a, t, dx, zlim)
    return fig


@dataclass(frozen=True)
class Curve:
    """One line: ``steps`` against ``values``; ``group`` picks the colour (one per group)."""

    steps: np.ndarray
    values: np.ndarray
    label: str = ""
    group: str = ""


def plot_curves(curves: Sequence[Curve], *, title: str = "MSE", ylabel: str = "MSE (%^2)",
                xlabel: str = "iteration", logy: bool = True, running_min: Sequence[Curve] = (),
                threshold: float | None = None) -> Figure:
    """Overlaid curves, one colour per ``group`` (the legend names groups, not every line).

    ``running_min`` curves are drawn solid over the others (e.g. the best MSE so far).
    Non-positive values are dropped on a log axis.
    """
    fig, ax = plt.subplots(figsize=(8, 4.4))
    groups = list(dict.fromkeys([c.group for c in curves] + [c.group for c in running_min]))
    palette = plt.get_cmap("tab10")
    color = {g: palette(i % 10) for i, g in enumerate(groups)}
    many = len(curves) > 6
    seen = set()
    for c in curves:
        x, y = np.asarray(c.steps), np.asarray(c.values, dtype=np.float64)
        keep = np.isfinite(y) & ((y > 0) if logy else True)
        label = (c.group or c.label) if many else (c.label or c.group)
        if many and label in seen:
            label = None
        seen.add(label)
        ax.plot(x[keep], y[keep], color=color[c.group], lw=0.8 if many else 1.2,
                alpha=0.45 if many or running_min else 0.9, label=label or None)
    for c in running_min:
        x, y = np.asarray(c.steps), np.asarray(c.values, dtype=np.float64)
        keep = np.isfinite(y) & ((y > 0) if logy else True)
        ax.plot(x[keep], y[keep], color=color[c.group], lw=1.8, label=c.label or None)
    if threshold is not None:
        ax.axhline(threshold, color="gray", ls="--", lw=0.8, label=f"threshold {threshold:g}")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    if any(line.get_label() and not line.get_label().startswith("_") for line in ax.get_lines()):
        ax.legend(fontsize=8)
    return fig


def plot_run_curve(history) -> Figure:
    """A run's MSE and best-so-far MSE against iteration (log y), from a :class:`ndf2hf.History`."""
    it = np.asarray(history.iteration)
    return plot_curves([Curve(it, history.mse, "MSE", "mse")],
                       running_min=[Curve(it, history.best_mse, "best MSE so far", "best")],
                       title="MSE against iteration")


def plot_grid_3d(fields: Sequence[tuple[np.ndarray, str]], *, dx: float = 1.0, ncols: int = 3) -> Figure:
    """Several heightfields as 3-D surfaces in a grid, each with its own height scale."""
    n = max(len(fields), 1)
    ncols = min(ncols, n)
    nrows = (n + ncols - 1) // ncols
    fig = plt.figure(figsize=(4.8 * ncols, 4.2 * nrows))
    for i, (h, t) in enumerate(fields):
        _surface(fig.add_subplot(nrows, ncols, i + 1, projection="3d"), h, t, dx)
    return fig


def plot_masking(curves: dict, *, title: str = "masking: measured G1 against Smith") -> Figure:
    """Measured masking (ray cast on the heightfield, markers) against the target's Smith G1
    (lines), one colour per incidence azimuth; ``curves`` from :func:`ndf2hf.masking.masking_curves`."""
    n_t, n_p = curves["shape"]
    theta = np.asarray(curves["theta"]).reshape(n_t, n_p)
    phi = np.asarray(curves["phi"]).reshape(n_t, n_p)
    meas = np.asarray(curves["measured"]).reshape(n_t, n_p)
    smith = np.asarray(curves["smith"]).reshape(n_t, n_p)
    fig, ax = plt.subplots(figsize=(7, 4.4))
    palette = plt.get_cmap("tab10")
    for j in range(n_p):
        c = palette(j % 10)
        ax.plot(theta[:, j], smith[:, j], "-", color=c, label=f"Smith, phi {phi[0, j]:g} deg")
        ax.plot(theta[:, j], meas[:, j], "o", color=c, ms=4, mfc="none", label=f"measured, phi {phi[0, j]:g} deg")
    ax.set_xlabel("incidence theta_i (deg)")
    ax.set_ylabel("G1 (visible fraction of projected area)")
    ax.set_ylim(min(0.0, float(np.nanmin(meas)) - 0.02), 1.02)
    ax.set_title(f"{title}  (RMS difference {curves['g1_rmse']:.3g})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return fig


def plot_masking_overlay(named: Sequence[tuple[str, dict]], *, phi_index: int = 0) -> Figure:
    """Several surfaces' measured G1 at one azimuth, over the (common) Smith G1."""
    fig, ax = plt.subplots(figsize=(7, 4.4))
    palette = plt.get_cmap("tab10")
    for i, (name, c) in enumerate(named):
        n_t, n_p = c["shape"]
        th = np.asarray(c["theta"]).reshape(n_t, n_p)[:, phi_index]
        if i == 0:
            ax.plot(th, np.asarray(c["smith"]).reshape(n_t, n_p)[:, phi_index], "k-", lw=2, label="Smith G1 of the target")
        ax.plot(th, np.asarray(c["measured"]).reshape(n_t, n_p)[:, phi_index], "o-", ms=3, color=palette(i % 10),
                label=name)
    ax.set_xlabel("incidence theta_i (deg)")
    ax.set_ylabel("G1")
    ax.set_title("masking of surfaces with the same NDF")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def plot_appearance(data: dict) -> Figure:
    """Rendered heightfield (top) beside the target's ``roughconductor`` (bottom) for a few light /
    view pairs; ``data`` from :func:`pipelines.render.appearance_figure_data`."""
    n = len(data["heightfield"])
    fig, axes = plt.subplots(2, n, figsize=(3.0 * n, 6.2), squeeze=False)
    for j in range(n):
        for i, (key, name) in enumerate((("heightfield", "heightfield"), ("reference", "roughconductor"))):
            ax = axes[i, j]
            ax.imshow(data[key][j], cmap="gray", vmin=0.0, vmax=data["vmax"], origin="upper")
            ax.set_xticks([])
            ax.set_yticks([])
            mean = data[f"{key}_mean"][j]
            ax.set_title(f"{name}\nmean {mean:.3g}" + (f"  ({data['rel_diff'][j]:+.1%})" if i == 0 else ""),
                         fontsize=8)
        axes[1, j].set_xlabel(data["labels"][j], fontsize=7)
    fig.suptitle("rendered appearance: heightfield mesh (smooth conductor) vs microfacet BRDF")
    return fig
