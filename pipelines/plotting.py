"""Every figure of the pipelines (matplotlib, Agg backend; nothing is shown on screen).

Figures are meant for a paper: constrained layout (no ``bbox_inches="tight"``, which draws every
figure twice), units on every axis, one colour and z scale wherever surfaces are compared, and a
stable colour per level name (:func:`color_for`) so a strategy has the same colour in every report.

- :func:`plot_ndf`: target and measured NDF overlaid, with a residual panel (measured - target);
  for 2-D NDFs also theta x phi heat maps of target, measured and residual.
- :func:`plot_heightfield`: a heightfield as an image.
- :func:`plot_heightfield_3d`: 3-D surface(s) at true aspect (or a stated vertical exaggeration),
  green (low) to red (high) as the paper's figures 7 and 9, one colour bar; with a reference, both
  on one colour and z scale.
- :func:`plot_grid_3d`: several surfaces, optionally on one shared scale.
- :func:`plot_curves`: loss curves (MSE against iteration, log y), one or many overlaid.
- :func:`plot_median_curves`: per level, the median curve with its interquartile band.

Every function returns a :class:`matplotlib.figure.Figure`; :func:`save` writes and closes it.
"""

from __future__ import annotations

import io
import math
import os
import weakref
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .figure_requests import MAX_SURFACE_POINTS, REQUEST_KINDS  # noqa: E402,F401 (one home each)
from .figure_requests import crop as _crop  # noqa: E402
from . import kept_figures  # noqa: E402

#: Low = green, high = red (the paper's figures 7 and 9).
HEIGHT_CMAP = "RdYlGn_r"
RESIDUAL_CMAP = "RdBu_r"
TARGET_COLOR = "#4c72b0"
MEASURED_COLOR = "#dd8452"

#: A fixed, colour-blind-friendly palette (Okabe-Ito, then Tol's muted) for :func:`color_for`.
PALETTE = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#D55E00", "#56B4E9", "#8C6D1F", "#332288",
           "#117733", "#882255", "#44AA99", "#999933", "#AA4499", "#6699CC", "#DDCC77")
#: Names with a colour of their own (the strategies), so they never collide.
FIXED_COLORS = {"basic": PALETTE[0], "theta": PALETTE[1], "phi": PALETTE[2], "projection": PALETTE[3],
                "hybrid": PALETTE[4], "spectral": PALETTE[5]}


GGX_CAPTION = ("GGX's heavy tail puts area in the steepest theta bins; a heightfield can only supply "
               "it with near-vertical facets, so expect cliffs in the surface.")


def color_for(name) -> str:
    """The colour of a level name: the same in every figure and every report (a fixed colour for
    the strategies, else a CRC-32 hash of the name into :data:`PALETTE`)."""
    name = str(name)
    if name in FIXED_COLORS:
        return FIXED_COLORS[name]
    return PALETTE[zlib.crc32(name.encode("utf-8")) % len(PALETTE)]


def save(fig: Figure, path: os.PathLike | str, *, dpi: int = 110) -> None:
    """Write ``fig`` as PNG and close it (one draw: the figures use constrained layout)."""
    fig.savefig(os.fspath(path), format="png", dpi=dpi)
    plt.close(fig)


def to_png_bytes(fig: Figure, *, dpi: int = 110) -> bytes:
    """``fig`` as PNG bytes (the figure is closed)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


# --- the per-run figures: one figure kept per layout and redrawn (pipelines.kept_figures) --------
def write_ndf_png(path: os.PathLike | str, target, measured, *, mse: float | None = None,
                  title: str | None = None, caption: str | None = "auto", dpi: int = 110) -> None:
    """:func:`plot_ndf` written to ``path``, redrawing a kept figure (1-D NDFs; 2-D ones are
    built afresh)."""
    if target.phi_bins > 1 or measured.phi_bins > 1:
        save(plot_ndf(target, measured, mse=mse, title=title, caption=caption), path, dpi=dpi)
        return
    caption = _ndf_caption(target, caption)
    with kept_figures.LOCK:
        layout = kept_figures.kept(("ndf", caption, title is not None),
                                   lambda new: _ndf_kept(_ndf_layout(new, False, caption, title), title))
        fig, ax, axr, backdrop = layout
        if title:
            fig.suptitle(title, fontsize=10)
        _ndf_data(ax, axr, target, measured, mse)
        backdrop.write(path, dpi, key=(tuple(np.asarray(target.theta_edges, dtype=np.float64)), ax.get_ylim(),
                                       axr.get_ylim()))


def _ndf_kept(layout, title: str | None):
    """The kept NDF figure: its axes (ticks, labels), the axis labels and the caption stay while
    the bins and the y limits do (:func:`ndf_y_limits`); the bars, step, residuals, grid,
    legend and spines are drawn per run."""
    fig, ax, axr, _ = layout
    backdrop = kept_figures.Backdrop(fig, still=(ax.xaxis, axr.xaxis, ax.yaxis, axr.yaxis),
                                     changing=[fig.suptitle(title, fontsize=10)] if title else [])
    return fig, ax, axr, backdrop


def write_heightfield_3d_png(path: os.PathLike | str, h, *, reference=None, title: str = "output heightfield",
                             reference_title: str = "target heightfield", dx: float = 1.0,
                             exaggeration: float | None = None, unit: str = "", dpi: int = 110) -> None:
    """:func:`plot_heightfield_3d` written to ``path``, redrawing a kept figure."""
    n = 1 if reference is None else 2
    with kept_figures.LOCK:
        layout = kept_figures.kept(("3d", n, unit), lambda new: _heightfield_3d_layout(new, n, unit))
        frame = _heightfield_3d_data(layout, h, reference, title, reference_title, dx, exaggeration)
        layout.frame.write(path, dpi, key=frame, changing=[c for ax in layout.axes for c in ax.collections])


def after_fork() -> None:
    """In a process forked from one that drew figures (a figure drawer's copy for a parallel
    sweep's worker), first thing: no font object of the parent's is used here. A FreeType font
    reads its file through a descriptor the fork shares, offset included, so two processes
    loading glyphs at once read each other's bytes ("FT_Load_Glyph failed ... too many hints").
    Matplotlib empties its font cache at a fork itself; its mathtext keeps parsed labels
    (``$\\theta_m$``) with their fonts, emptied here."""
    from matplotlib.mathtext import MathTextParser

    MathTextParser._parse_cached.cache_clear()


# --- the per-run figures drawn from requests (pipelines.figure_requests), here or in a second process
def draw_request(req: Mapping) -> None:
    """Draw one request of :func:`pipelines.figure_requests.ndf_png_request` /
    :func:`~pipelines.figure_requests.heightfield_3d_png_request` /
    :func:`~pipelines.figure_requests.plot_request` to its ``path``, written under a temporary
    name and renamed, so the file is whole or absent."""
    from .figure_requests import BinnedNDF

    kind = req.get("kind")
    if kind not in REQUEST_KINDS:
        raise ValueError(f"figure request kind must be one of {list(REQUEST_KINDS)}, got {kind!r}")
    path = os.fspath(req["path"])
    part = f"{path}.part"
    if kind == "ndf":
        write_ndf_png(part, BinnedNDF.from_request(req["target"]), BinnedNDF.from_request(req["measured"]),
                      mse=req["mse"], title=req["title"], caption=req["caption"], dpi=req["dpi"])
    elif kind == "plot":
        from .figure_requests import check_plot, decode

        save(globals()[f"plot_{check_plot(req['plot'])}"](decode(req["data"])), part, dpi=req["dpi"])
    else:
        ref = req["reference"]
        write_heightfield_3d_png(part, np.asarray(req["h"], dtype=np.float64),
                                 reference=None if ref is None else np.asarray(ref, dtype=np.float64),
                                 title=req["title"], reference_title=req["reference_title"], dx=req["dx"],
                                 exaggeration=req["exaggeration"], unit=req["unit"], dpi=req["dpi"])
    os.replace(part, path)


# --- NDF ----------------------------------------------------------------------------------------
def _is_heavy_tailed(target) -> bool:
    """More than 2 % of the target's area beyond 60 degrees."""
    edges = np.asarray(target.theta_edges, dtype=np.float64)
    pct = target.percent().sum(axis=1)
    return float(pct[edges[:-1] >= 60.0].sum()) > 2.0


def plot_ndf(target, measured, *, mse: float | None = None, title: str | None = None,
             caption: str | None = "auto") -> Figure:
    """Target and measured NDF (both :class:`ndf2hf.NDF` with the same bins) overlaid, with a
    residual panel below (measured - target, percentage points).

    Target as filled bars, measured as an outlined step over them, both in relative frequency (%)
    over ``theta_m`` (summed over phi). With more than one phi bin a second row shows target,
    measured (one colour scale) and the residual (symmetric diverging scale) as theta x phi maps.
    ``caption`` is printed under the figure; the default ``"auto"`` prints :data:`GGX_CAPTION` when
    the target is heavy-tailed (more than 2 % of its area beyond 60 degrees), ``None`` nothing.
    """
    two_d = target.phi_bins > 1 or measured.phi_bins > 1
    caption = _ndf_caption(target, caption)
    fig, ax, axr, bottom = _ndf_layout(plt.figure, two_d, caption, title)
    _ndf_data(ax, axr, target, measured, mse)
    if two_d:
        vmax = max(target.percent().max(), measured.percent().max(), 1e-9)
        resid = measured.percent() - target.percent()
        rlim = max(float(np.abs(resid).max()), 1e-9)
        for k, (data, name, cmap, lo, hi) in enumerate((
                (target.percent(), "target (%)", "viridis", 0, vmax),
                (measured.percent(), "measured (%)", "viridis", 0, vmax),
                (resid, "measured - target", RESIDUAL_CMAP, -rlim, rlim))):
            a = fig.add_subplot(bottom[k])
            im = a.pcolormesh(target.phi_edges, target.theta_edges, data, cmap=cmap, vmin=lo, vmax=hi, shading="flat")
            a.set_title(name, fontsize=9)
            a.set_xlabel(r"$\phi_m$ (deg)")
            if k == 0:
                a.set_ylabel(r"$\theta_m$ (deg)")
            if k >= 1:
                fig.colorbar(im, ax=a, fraction=0.08, pad=0.03)
    return fig


def _ndf_caption(target, caption):
    return (GGX_CAPTION if _is_heavy_tailed(target) else None) if caption == "auto" else caption


def _ndf_layout(new_figure, two_d: bool, caption: str | None, title: str | None):
    """The figure, its overlay and residual axes (and the grid of the theta x phi maps, 2-D only)
    with everything that does not depend on the data: a fixed layout (one draw, no layout
    engine), since this figure is drawn for every run."""
    height = 7.6 if two_d else 4.4
    fig = new_figure(figsize=(7.0, height))
    foot = (0.34 if caption else 0.0) / height  # room for the caption line
    head = (0.42 if title else 0.12) / height
    bottom = None
    if two_d:
        top = fig.add_gridspec(2, 1, height_ratios=[2.2, 1.0], hspace=0.0, left=0.135, right=0.97,
                               top=1 - head, bottom=0.50)
        bottom = fig.add_gridspec(1, 3, left=0.08, right=0.9, top=0.38, bottom=0.07 + foot, wspace=0.45)
    else:
        top = fig.add_gridspec(2, 1, height_ratios=[2.2, 1.0], hspace=0.0, left=0.135, right=0.97,
                               top=1 - head, bottom=0.125 + foot)
    ax = fig.add_subplot(top[0])
    axr = fig.add_subplot(top[1], sharex=ax)
    ax.set_ylabel("relative frequency (%)")
    ax.tick_params(labelbottom=False)
    axr.yaxis.set_major_locator(matplotlib.ticker.MaxNLocator(nbins=4, symmetric=True, prune="upper"))
    axr.set_ylabel("meas. - target\n(% points)", fontsize=8, labelpad=2)
    axr.set_xlabel(r"$\theta_m$ (deg, angle of the facet normal with +z)")
    for a in (ax, axr):
        _add_y_grid(a)
        a.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(_tick_label))  # no offset text
    if caption:
        fig.text(0.5, 0.08 / height, caption, ha="center", va="bottom", fontsize=7.5, style="italic", wrap=True)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig, ax, axr, bottom


#: The y grid of each NDF axes (:func:`_add_y_grid`), gone with its figure.
_Y_GRIDS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _add_y_grid(ax) -> None:
    """A y grid as its own artist, drawn where an axis' grid is drawn (over the bars, under the
    lines), so the y axis itself (ticks pointing out, labels) can stay in a kept figure's
    backdrop (:class:`pipelines.kept_figures.Backdrop`) while the grid is drawn with the data."""
    from matplotlib.collections import LineCollection

    rc = matplotlib.rcParams
    grid = LineCollection([], colors=rc["grid.color"], linewidths=rc["grid.linewidth"],
                          linestyles=rc["grid.linestyle"], alpha=0.3, zorder=1.5, transform=ax.get_yaxis_transform())
    ax.add_collection(grid, autolim=False)
    _Y_GRIDS[ax] = grid


def _tick_label(v: float, _pos=None) -> str:
    """A y tick label of the NDF figure: 3 significant digits, a minus sign as matplotlib's own
    labels have, and no offset text (it would lie inside the axes, over a kept backdrop)."""
    return matplotlib.ticker.Formatter.fix_minus(f"{v + 0.0:.3g}")  # + 0.0: never "-0"


def _set_y_grid(ax) -> None:
    """The y grid at the y axis' ticks for its current limits."""
    lo, hi = sorted(ax.get_ylim())
    ticks = [t for t in ax.yaxis.get_majorticklocs() if lo <= t <= hi]
    _Y_GRIDS[ax].set_segments([[(0.0, t), (1.0, t)] for t in ticks])


def round_limits(lo: float, hi: float, nbins: int) -> tuple[float, float]:
    """``(lo, hi)`` widened to round numbers: the ticks of ``MaxNLocator(nbins)`` (a locator of
    no axis) just outside them, so that figures of similar data share a scale (the 3-D figure's
    z limits, :func:`shared_scale`; the NDF figure's y limits, :func:`round_up`)."""
    ticks = matplotlib.ticker.MaxNLocator(nbins).tick_values(lo, hi)
    below, above = ticks[ticks <= lo], ticks[ticks >= hi]
    return float(below.max()) if below.size else lo, float(above.min()) if above.size else hi


def round_up(x: float) -> float:
    """The smallest round number (a tick of ``MaxNLocator(5)`` counted from 0) at or above
    ``x > 0``: the NDF figure's y limits, so the runs of a sweep share a few scales (their
    figures compare at a glance, and a kept figure draws its y axes once per scale)."""
    return round_limits(0.0, x, 5)[1]


@dataclass
class _NDFArtists:
    """What :func:`_ndf_data` drew into a layout, updated in place by the next call with as many
    bins (re-creating bars and a legend costs more than drawing them)."""

    bars: object
    step: object
    legend: object
    step_label: object  # the legend's text of ``step``
    residual: object


#: The artists of each overlay axes drawn by :func:`_ndf_data` (gone with its figure).
_NDF_ARTISTS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _ndf_data(ax, axr, target, measured, mse) -> None:
    """Draw the bars, the measured step and the residual into the axes of :func:`_ndf_layout`
    (updating what an earlier call drew there)."""
    edges = np.asarray(target.theta_edges, dtype=np.float64)
    t_pct = target.percent().sum(axis=1)
    m_pct = measured.percent().sum(axis=1)
    res = m_pct - t_pct
    label = "measured" + ("" if mse is None else f" (MSE {mse:.4g})")
    colors = np.where(res >= 0, MEASURED_COLOR, TARGET_COLOR)
    drawn = _NDF_ARTISTS.get(ax)
    if drawn is not None and len(drawn.bars) == t_pct.size:
        for bars, heights in ((drawn.bars, t_pct), (drawn.residual, res)):
            for rect, x, w, y in zip(bars, edges[:-1], np.diff(edges), heights):
                rect.set_bounds(x, 0.0, w, y)
        for rect, c in zip(drawn.residual, colors):
            rect.set_facecolor(c)
        drawn.step.set_data(m_pct, edges)
        drawn.step.set_label(label)
        drawn.step_label.set_text(label)
    else:
        if drawn is not None:
            for artist in (drawn.bars, drawn.step, drawn.legend, drawn.residual):
                artist.remove()
        bars = ax.bar(edges[:-1], t_pct, width=np.diff(edges), align="edge", color=TARGET_COLOR, alpha=0.45,
                      edgecolor=TARGET_COLOR, linewidth=0.6, label="target")
        step = ax.stairs(m_pct, edges, color=MEASURED_COLOR, linewidth=1.8, label=label)
        legend = ax.legend(fontsize=8, frameon=False)
        residual = axr.bar(edges[:-1], res, width=np.diff(edges), align="edge", color=colors, edgecolor="black",
                           linewidth=0.4)
        if drawn is None:
            axr.axhline(0, color="black", lw=0.6)
        step_label = next(t for t in legend.get_texts() if t.get_text() == label)
        _NDF_ARTISTS[ax] = _NDFArtists(bars, step, legend, step_label, residual)
    top, lim = ndf_y_limits(t_pct, m_pct)
    ax.set_ylim(0, top)
    axr.set_ylim(-lim, lim)
    axr.set_xlim(edges[0], edges[-1])
    axr.set_xticks(edges if edges.size <= 19 else np.linspace(edges[0], edges[-1], 10))
    for a in (ax, axr):
        _set_y_grid(a)


#: The residual panel of the NDF figure spans at least this many percentage points either way:
#: smaller residuals are drawn at their size, not magnified (a matching run looks matched).
RESIDUAL_FLOOR_PTS = 0.1


def ndf_y_limits(t_pct, m_pct) -> tuple[float, float]:
    """``(top, lim)``: the NDF panel's y range ``(0, top)`` and the residual panel's ``(-lim, lim)``
    for target and measured percentages per theta bin, round numbers (:func:`round_up`) with room
    above the bars (12 %) and the residuals (15 %; at least :data:`RESIDUAL_FLOOR_PTS`)."""
    t_pct, m_pct = np.asarray(t_pct, dtype=np.float64), np.asarray(m_pct, dtype=np.float64)
    top = round_up(1.12 * max(float(t_pct.max()), float(m_pct.max()), 1e-9))
    lim = round_up(1.15 * max(float(np.abs(m_pct - t_pct).max()), RESIDUAL_FLOOR_PTS))
    return top, lim


def plot_heightfield(h, *, title: str = "heightfield", dx: float = 1.0, unit: str = "") -> Figure:
    """``h[y, x]`` as an image (x to the right, y down as in the array), with a colour bar."""
    h = np.asarray(h, dtype=np.float64)
    ny, nx = h.shape
    fig, ax = plt.subplots(figsize=(4.6, 4), layout="constrained")
    im = ax.imshow(h, cmap=HEIGHT_CMAP, origin="upper", interpolation="nearest",
                   extent=(-0.5 * dx, (nx - 0.5) * dx, (ny - 0.5) * dx, -0.5 * dx))
    u = _unit(unit)
    fig.colorbar(im, ax=ax, label=f"height ({u})")
    ax.set_xlabel(f"x ({u})")
    ax.set_ylabel(f"y ({u})")
    ax.set_title(title)
    return fig


# --- 3-D surfaces -------------------------------------------------------------------------------
def _unit(unit: str) -> str:
    return unit or "units of dx"


def _nice_exaggeration(lateral: float, zrange: float, min_ratio: float = 0.2) -> float:
    """1 (true aspect) when the relief is at least ``min_ratio`` of the lateral size, else the
    smallest of 2, 5, 10, 20, 50, ... that makes it so."""
    if zrange <= 0 or lateral <= 0 or zrange >= min_ratio * lateral:
        return 1.0
    need = min_ratio * lateral / zrange
    k = 10 ** math.floor(math.log10(need))
    for m in (1, 2, 5, 10):
        if m * k >= need:
            return float(m * k)
    return float(10 * k)


#: Ticks on the z axis of a 3-D panel.
Z_NBINS = 3
#: The z limits of the 3-D panels are the nearest outside ticks of a finer locator with this many
#: bins (:func:`shared_scale`): round numbers, a little headroom, few distinct scales in a sweep.
Z_LIMIT_NBINS = 6


def shared_scale(fields: Sequence, *, dx: float = 1.0, exaggeration: float | None = None):
    """``(zlim, exaggeration)`` common to several heightfields (as drawn, i.e. cropped): ``zlim``
    round numbers (:data:`Z_LIMIT_NBINS`) just outside their heights, so the surfaces of a sweep mostly
    share one frame (:func:`write_heightfield_3d_png` then draws only the surfaces anew)."""
    crops = [_crop(h)[0] for h in fields]
    lo = min(float(c.min()) for c in crops)
    hi = max(float(c.max()) for c in crops)
    if not hi > lo:
        hi = lo + 1.0
    lateral = max(max(c.shape) for c in crops) * dx
    ex = _nice_exaggeration(lateral, hi - lo) if exaggeration is None else float(exaggeration)  # of the heights
    return round_limits(lo, hi, Z_LIMIT_NBINS), ex


def _surface_axes(ax, unit: str = "", zlabel: bool = True) -> None:
    """What a 3-D panel shows whatever the surface: axis labels in ``unit``, ticks, the view."""
    u = _unit(unit)
    ax.set_xlabel(f"x ({u})", fontsize=8, labelpad=-2)
    ax.set_ylabel(f"y ({u})", fontsize=8, labelpad=-2)
    if zlabel:
        ax.set_zlabel(f"height ({u})", fontsize=8, labelpad=-2)
    ax.tick_params(labelsize=7, pad=0)
    ax.zaxis.set_major_locator(matplotlib.ticker.MaxNLocator(Z_NBINS))  # one per axis: a locator knows its axis
    ax.view_init(elev=35, azim=-60)


def _surface_data(ax, h, title: str, dx: float, zlim, exaggeration: float):
    """Draw ``h`` (cropped to :data:`MAX_SURFACE_POINTS`) into a panel of :func:`_surface_axes`,
    replacing what an earlier call drew there; return the colour mapping for the colour bar."""
    for c in list(ax.collections):
        c.remove()
    h, note = _crop(h)
    if note:
        title = f"{title}\n({note})"
    ny, nx = h.shape
    X, Y = np.meshgrid(np.arange(nx) * dx, np.arange(ny) * dx)
    norm = matplotlib.colors.Normalize(*zlim)
    # cmap + norm colours each quad by its mean height (much cheaper than facecolors)
    edges = max(ny, nx) <= 32
    ax.plot_surface(X, Y, h, cmap=HEIGHT_CMAP, norm=norm, rstride=1, cstride=1, linewidth=0.2 if edges else 0.0,
                    edgecolor="k" if edges else None, antialiased=False, shade=False)
    ax.set_zlim(*zlim)
    ax.set_box_aspect((max(nx - 1, 1) * dx, max(ny - 1, 1) * dx, (zlim[1] - zlim[0]) * exaggeration))
    ax.set_title(title, fontsize=9)
    return matplotlib.cm.ScalarMappable(norm=norm, cmap=HEIGHT_CMAP)


def _surface(ax, h, title: str, dx: float, zlim, exaggeration: float, unit: str = "", zlabel: bool = True):
    _surface_axes(ax, unit, zlabel)
    return _surface_data(ax, h, title, dx, zlim, exaggeration)


def _aspect_note(exaggeration: float) -> str:
    return "true aspect" if exaggeration == 1 else f"vertical exaggeration x{exaggeration:g}"


def plot_heightfield_3d(h, *, reference=None, title: str = "output heightfield",
                        reference_title: str = "target heightfield", dx: float = 1.0,
                        exaggeration: float | None = None, unit: str = "") -> Figure:
    """``h`` as a 3-D surface, green (low) to red (high), at true aspect unless the relief is
    under a fifth of the lateral size (then a stated vertical exaggeration of 2, 5, 10, ...);
    with ``reference``, the two side by side (reference first) on one colour and z scale, as the
    paper's figure 9. One colour bar; axes in the unit of ``dx``."""
    layout = _heightfield_3d_layout(plt.figure, 1 if reference is None else 2, unit)
    _heightfield_3d_data(layout, h, reference, title, reference_title, dx, exaggeration)
    return layout.fig


@dataclass
class _Surfaces3D:
    fig: Figure
    axes: list
    bar: object  # the colour bar's image (:func:`_height_bar`)
    note: object
    frame: object  # all but the surfaces, drawn once per scale and titles (:class:`kept_figures.Frame`)


def _height_bar(cax, label: str):
    """A colour bar of :data:`HEIGHT_CMAP` in ``cax`` drawn as an image of its 256 colours, ticks and
    label on the right; :func:`_set_height_bar` sets its range. It looks as ``fig.colorbar`` of
    a surface's mappable, and costs a fraction of one to update per run."""
    im = cax.imshow(np.linspace(0.0, 1.0, 256)[:, None], cmap=HEIGHT_CMAP, vmin=0.0, vmax=1.0, origin="lower",
                    aspect="auto", interpolation="nearest", extent=(0.0, 1.0, 0.0, 1.0))
    cax.set_xticks([])
    cax.yaxis.set_major_locator(matplotlib.ticker.MaxNLocator(nbins=6, steps=[1, 2, 5, 10]))  # short labels
    cax.yaxis.tick_right()
    cax.yaxis.set_label_position("right")
    cax.set_ylabel(label)
    cax.set_navigate(False)
    return im


def _set_height_bar(im, zlim) -> None:
    im.set_extent((0.0, 1.0, *zlim))
    im.axes.set_ylim(*zlim)


def _heightfield_3d_layout(new_figure, n_panels: int, unit: str) -> _Surfaces3D:
    """The figure of :func:`plot_heightfield_3d` without its data: a fixed layout (one draw, no
    layout engine), since this figure is drawn for every run."""
    width = 4.2 * n_panels + 1.2
    fig = new_figure(figsize=(width, 3.9))
    right = 1.0 - 1.2 / width
    fig.subplots_adjust(left=0.0, right=right, bottom=0.02, top=0.9, wspace=0.05)
    axes = [fig.add_subplot(1, n_panels, i + 1, projection="3d") for i in range(n_panels)]
    for i, ax in enumerate(axes):
        _surface_axes(ax, unit, zlabel=i == 0)
    cax = fig.add_axes((right + 0.45 / width, 0.2, 0.12 / width, 0.6))
    bar = _height_bar(cax, f"height ({_unit(unit)})")
    return _Surfaces3D(fig, axes, bar, fig.text(0.01, 0.98, "", fontsize=8, va="top"), kept_figures.Frame(fig))


def _heightfield_3d_data(layout: _Surfaces3D, h, reference, title, reference_title, dx, exaggeration) -> tuple:
    """Draw the panels' data into ``layout``; returns what its frame depends on (scale, shapes, titles)."""
    panels = [(reference, reference_title)] if reference is not None else []
    panels.append((h, title))
    zlim, ex = shared_scale([p for p, _ in panels], dx=dx, exaggeration=exaggeration)
    for ax, (a, t) in zip(layout.axes, panels):
        _surface_data(ax, a, t, dx, zlim, ex)
    _set_height_bar(layout.bar, zlim)
    layout.note.set_text(_aspect_note(ex))
    return zlim, ex, float(dx), tuple((np.shape(a), ax.get_title()) for ax, (a, _) in zip(layout.axes, panels))


def plot_grid_3d(fields: Sequence[tuple[np.ndarray, str]], *, dx: float = 1.0, ncols: int = 3,
                 shared: bool = True, exaggeration: float | None = None, unit: str = "") -> Figure:
    """Several heightfields as 3-D surfaces in a grid; with ``shared`` (default) on one colour and
    z scale with one colour bar, else each on its own scale (its aspect in its title)."""
    n = max(len(fields), 1)
    ncols = min(ncols, n)
    nrows = (n + ncols - 1) // ncols
    # fixed margins and a colour bar axis of its own: a layout engine costs more than the drawing
    width, height = 3.9 * ncols + (0.9 if shared else 0.0), 3.6 * nrows + 0.6
    fig = plt.figure(figsize=(width, height))
    right = 1.0 - (0.9 / width if shared else 0.0)
    fig.subplots_adjust(left=0.0, right=right, bottom=0.02, top=1 - 0.75 / height, wspace=0.08, hspace=0.3)
    if shared and fields:
        zlim, ex = shared_scale([h for h, _ in fields], dx=dx, exaggeration=exaggeration)
    sm = None
    for i, (h, t) in enumerate(fields):
        ax = fig.add_subplot(nrows, ncols, i + 1, projection="3d")
        if not shared:
            zlim, ex = shared_scale([h], dx=dx, exaggeration=exaggeration)
            t = f"{t}\n({_aspect_note(ex)})"
        sm = _surface(ax, h, t, dx, zlim, ex, unit, zlabel=not shared)
    if shared and sm is not None:
        cax = fig.add_axes((right + 0.15 / width, 0.25, 0.12 / width, 0.5))
        fig.colorbar(sm, cax=cax, label=f"height ({_unit(unit)})")
        fig.text(0.01, 1 - 0.05 / height, f"one colour and z scale for all panels; {_aspect_note(ex)}",
                 fontsize=8, va="top")
    return fig


# --- curves -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Curve:
    """One line: ``steps`` against ``values``; ``group`` picks the colour (:func:`color_for`)."""

    steps: np.ndarray
    values: np.ndarray
    label: str = ""
    group: str = ""


def plot_curves(curves: Sequence[Curve], *, title: str = "MSE", ylabel: str = "MSE (%^2)",
                xlabel: str = "iteration", logy: bool = True, running_min: Sequence[Curve] = (),
                threshold: float | None = None, layout: str | None = "constrained") -> Figure:
    """Overlaid curves, one colour per ``group`` (the legend names groups, not every line).

    ``layout=None`` uses fixed margins (cheaper: the per-run curve).

    ``running_min`` curves are drawn solid over the others (e.g. the best MSE so far).
    Non-positive values are dropped on a log axis.
    """
    fig, ax = plt.subplots(figsize=(7, 4), layout=layout)
    if layout is None:
        fig.subplots_adjust(left=0.135, right=0.97, top=0.92, bottom=0.12)
    many = len(curves) > 6
    seen = set()
    for c in curves:
        x, y = np.asarray(c.steps), np.asarray(c.values, dtype=np.float64)
        keep = np.isfinite(y) & ((y > 0) if logy else True)
        label = (c.group or c.label) if many else (c.label or c.group)
        if many and label in seen:
            label = None
        seen.add(label)
        ax.plot(x[keep], y[keep], color=color_for(c.group), lw=0.8 if many else 1.2,
                alpha=0.45 if many or running_min else 0.9, label=label or None)
    for c in running_min:
        x, y = np.asarray(c.steps), np.asarray(c.values, dtype=np.float64)
        keep = np.isfinite(y) & ((y > 0) if logy else True)
        ax.plot(x[keep], y[keep], color=color_for(c.group), lw=1.8, label=c.label or None)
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
    fig = plot_curves([Curve(it, history.mse, "MSE", "mse")],
                      running_min=[Curve(it, history.best_mse, "best MSE so far", "best")],
                      title="MSE against iteration", layout=None)
    return fig


def median_band(curves: Sequence[tuple[np.ndarray, np.ndarray]], *, points: int = 200, running_min: bool = True):
    """``(grid, q1, median, q3)`` of several curves on a common step grid.

    Each curve is interpolated (linearly) onto ``points`` steps from 0 to the longest curve's
    last step and held at its last value beyond its own end (a run that stopped early stays at
    its final MSE); with ``running_min`` each curve is first replaced by its best-so-far value.
    """
    ok = [(np.asarray(s, dtype=np.float64), np.asarray(v, dtype=np.float64)) for s, v in curves if len(s)]
    if not ok:
        e = np.zeros(0)
        return e, e, e, e
    top = max(float(s[-1]) for s, _ in ok)
    grid = np.linspace(0.0, top, points) if top > 0 else np.zeros(1)
    rows = []
    for s, v in ok:
        v = np.where(np.isfinite(v), v, np.inf)
        if running_min:
            v = np.minimum.accumulate(v)
        rows.append(np.interp(grid, s, v, left=v[0], right=v[-1]))
    a = np.vstack(rows)
    q1, med, q3 = np.percentile(a, [25, 50, 75], axis=0)
    return grid, q1, med, q3


def plot_median_curves(panels: Sequence[tuple[str, Mapping[str, Sequence]]], *, title: str = "",
                       ylabel: str = "best MSE so far (%^2)", logy: bool = True,
                       threshold: float | None = None) -> Figure:
    """One axis per panel ``(xlabel, {level: [(steps, values), ...]})``: per level its median
    best-so-far curve with the interquartile band, in the level's :func:`color_for` colour.

    Panels keep different x axes apart (annealing moves are not projection iterations). Levels
    whose names hash to the same colour keep it (colours are stable across reports) and are told
    apart by line style."""
    n = max(len(panels), 1)
    fig, axes = plt.subplots(1, n, figsize=(5.6 * n, 3.8), squeeze=False, layout="constrained")
    styles = ("-", "--", ":", "-.")
    for ax, (xlabel, levels) in zip(axes[0], panels):
        used: dict[str, int] = {}
        for level, curves in levels.items():
            grid, q1, med, q3 = median_band(curves)
            if grid.size == 0:
                continue
            if logy:
                floor = np.finfo(float).tiny
                q1, med, q3 = (np.maximum(q, floor) for q in (q1, med, q3))
            c = color_for(level)
            k = used.get(c, 0)
            used[c] = k + 1
            ax.fill_between(grid, q1, q3, color=c, alpha=0.2, linewidth=0)
            ax.plot(grid, med, color=c, lw=1.6, ls=styles[k % len(styles)], label=f"{level} (n={len(curves)})")
        if threshold is not None:
            ax.axhline(threshold, color="gray", ls="--", lw=0.8, label=f"MSE {threshold:g}")
        if logy:
            ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, which="both")
        if ax.get_lines():
            ax.legend(fontsize=7, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


# --- analysis figures ---------------------------------------------------------------------------
def plot_g2(table: dict, *, title: str = "joint masking-shadowing G2: Smith's forms against the ray cast") -> Figure:
    """Smith's uncorrelated ``G1(wi) G1(wo)`` and height-correlated ``1 / (1 + Lambda_i + Lambda_o)``
    forms (of the target's NDF) against the ray-cast ``G2`` of the surface, one point per
    direction pair (``table``: :data:`ndf2hf.g2.G2_CSV_COLUMNS`); on the diagonal a form holds."""
    fig, ax = plt.subplots(figsize=(5.2, 4.6))
    fig.subplots_adjust(left=0.14, bottom=0.12, right=0.96, top=0.9)
    meas = np.asarray(table["g2_measured"], dtype=np.float64)
    for key, label, marker in (("g2_uncorrelated", "uncorrelated G1(wi) G1(wo)", "o"),
                               ("g2_height_correlated", "height-correlated 1/(1+L(wi)+L(wo))", "^")):
        v = np.asarray(table[key], dtype=np.float64)
        rmse = float(np.sqrt(np.nanmean((meas - v) ** 2)))
        ax.plot(meas, v, marker, ms=4, alpha=0.8, label=f"{label}  (RMS {rmse:.3g})")
    lo = float(np.nanmin([meas.min(), 0.0]))
    ax.plot([lo, 1.0], [lo, 1.0], "k-", lw=0.8)
    ax.set_xlabel("G2 measured (ray cast on the surface)")
    ax.set_ylabel("G2 by Smith's form (target NDF)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    return fig


def plot_masking(curves: dict, *, title: str = "masking: the surface's G1 against Smith") -> Figure:
    """The surface's masking (markers) against the target's Smith G1 (lines), one colour per
    incidence azimuth; ``curves`` from :func:`ndf2hf.masking.masking_curves` or
    :func:`ndf2hf.masking.masking_analysis`. Open circles are ``curves["measured"]`` (the exact G1 of
    the surface's own facets, or the ray cast, as ``curves["source"]`` says); crosses, where the
    exact curves are shown, the ray-cast G1 of the directions that were cast."""
    n_t, n_p = curves["shape"]
    theta = np.asarray(curves["theta"]).reshape(n_t, n_p)
    phi = np.asarray(curves["phi"]).reshape(n_t, n_p)
    meas = np.asarray(curves["measured"]).reshape(n_t, n_p)
    smith = np.asarray(curves["smith"]).reshape(n_t, n_p)
    exact = curves.get("source") == "exact"
    ray = np.asarray(curves["raycast"]).reshape(n_t, n_p) if exact and "raycast" in curves else None
    what = "surface (exact)" if exact else "ray cast"
    fig, ax = plt.subplots(figsize=(7, 4.4), layout="constrained")
    palette = plt.get_cmap("tab10")
    for j in range(n_p):
        c = palette(j % 10)
        ax.plot(theta[:, j], smith[:, j], "-", color=c, label=f"Smith, phi {phi[0, j]:g} deg")
        ax.plot(theta[:, j], meas[:, j], "o", color=c, ms=4, mfc="none", label=f"{what}, phi {phi[0, j]:g} deg")
        if ray is not None and np.isfinite(ray[:, j]).any():
            ax.plot(theta[:, j], ray[:, j], "x", color=c, ms=5, label=f"ray cast, phi {phi[0, j]:g} deg")
    ax.set_xlabel("incidence theta_i (deg)")
    ax.set_ylabel("G1 (visible fraction of projected area)")
    ax.set_ylim(min(0.0, float(np.nanmin(meas)) - 0.02), 1.02)
    ax.set_title(f"{title}  (RMS difference {curves['g1_rmse']:.3g})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return fig


def plot_masking_overlay(named: Sequence[tuple[str, dict]], *, phi_index: int = 0) -> Figure:
    """Several surfaces' G1 (``curves["measured"]``) at one azimuth, over the (common) Smith G1."""
    fig, ax = plt.subplots(figsize=(7, 4.4), layout="constrained")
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
    fig, axes = plt.subplots(2, n, figsize=(3.0 * n, 6.2), squeeze=False, layout="constrained")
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


def plot_renders(rows: Sequence[tuple[str, Sequence[np.ndarray]]], columns: Sequence[str], *, vmax: float,
                 title: str = "") -> Figure:
    """Renders on one grey scale (0 to ``vmax``): one row per surface (``(label, images)``, one
    image per column), one column per light / view pair (``columns``), pixels shown unsmoothed
    and each panel at least as large as the image."""
    nrows, ncols = len(rows), len(columns)
    side = max(2.2, max(img.shape[0] for _, imgs in rows for img in imgs) / 100.0)  # inches at 110 dpi
    fig, axes = plt.subplots(nrows, ncols, figsize=(side * ncols + 0.6, side * nrows + 0.6), squeeze=False,
                             layout="constrained")
    for i, (label, imgs) in enumerate(rows):
        for j, img in enumerate(imgs):
            ax = axes[i, j]
            ax.imshow(img, cmap="gray", vmin=0.0, vmax=vmax, origin="upper", interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{label}\nmean {float(np.mean(img)):.3g}", fontsize=8)
            if i == nrows - 1:
                ax.set_xlabel(columns[j], fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


# --- measured surfaces --------------------------------------------------------------------------
#: Length units in metres, for the heights' colour bar (:func:`height_unit`).
LENGTH_UNITS = {"m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "nm": 1e-9, "pm": 1e-12}


def height_unit(unit: str, span: float) -> tuple[float, str]:
    """``(factor, unit)`` to draw heights spanning ``span`` (in ``unit``) with at least one unit
    of range: the largest of m, mm, µm, nm, pm that does (the lateral axes keep ``unit``); ``(1, unit)``
    for an unknown unit."""
    if unit not in LENGTH_UNITS or not span > 0:
        return 1.0, unit
    for cand in ("m", "mm", "µm", "nm", "pm"):
        f = LENGTH_UNITS[unit] / LENGTH_UNITS[cand]
        if span * f >= 1.0:
            return f, (unit if LENGTH_UNITS[cand] == LENGTH_UNITS[unit] else cand)
    return LENGTH_UNITS[unit] / LENGTH_UNITS["pm"], "pm"


def _length(v: float) -> str:
    return f"{v:.0f}" if abs(v) >= 1000 else f"{v:.4g}"


def plot_measured_comparison(measurement, tile, *, dx: float, dy: float | None = None, unit: str = "",
                             target_ndf=None, tile_ndf=None, spectra: Mapping | None = None,
                             acl: tuple[float, float] = (math.nan, math.nan), title: str = "") -> Figure:
    """A measured surface beside the tile synthesized from it.

    Top: both as images on one colour scale (the 0.5-99.5 percentiles of their heights together,
    the colour bar extended beyond; heights in the unit of :func:`height_unit`), axes in ``unit``, missing points of the measurement grey and
    the tile's size outlined on it. Bottom: the two NDFs over theta (summed over phi, %), the
    radially averaged PSDs (log-log) and the radially averaged autocorrelations with 1/e and the
    autocorrelation lengths ``acl`` (measurement, tile) marked. ``spectra`` as
    :func:`pipelines.report_measured.spectra` returns.
    """
    dy = dx if dy is None else dy
    u = _unit(unit)
    meas = np.asarray(measurement, dtype=np.float64)
    tile = np.asarray(tile, dtype=np.float64)
    both = np.concatenate([meas[np.isfinite(meas)], tile[np.isfinite(tile)]])
    lo, hi = (np.percentile(both, [0.5, 99.5]) if both.size else (0.0, 1.0))
    if not hi > lo:
        hi = lo + 1.0
    zf, zu = height_unit(unit, float(hi - lo))
    meas, tile, lo, hi = meas * zf, tile * zf, lo * zf, hi * zf
    fig = plt.figure(figsize=(12.0, 8.2), layout="constrained")
    gs = fig.add_gridspec(2, 6, height_ratios=[1.25, 1.0])
    cmap = matplotlib.colormaps[HEIGHT_CMAP].with_extremes(bad="#b0b0b0")
    im = None
    colors = (TARGET_COLOR, MEASURED_COLOR)
    names = ("measurement", "synthesized tile")
    for k, (a, name) in enumerate(((meas, "measurement (detrended)"), (tile, "synthesized tile"))):
        ax = fig.add_subplot(gs[0, 3 * k: 3 * k + 3])
        ny, nx = a.shape
        im = ax.imshow(a, cmap=cmap, vmin=lo, vmax=hi, origin="upper", interpolation="nearest",
                       extent=(0.0, nx * dx, ny * dy, 0.0))
        ax.set_xlabel(f"x ({u})")
        ax.set_ylabel(f"y ({u})")
        missing = int(np.count_nonzero(~np.isfinite(a)))
        ax.set_title(f"{name}: {ny}x{nx} points, {_length(nx * dx)} x {_length(ny * dy)} {u}"
                     + (f"\n{missing} missing points (grey)" if missing else ""), fontsize=9)
        if k == 0 and (tile.shape[0] < ny or tile.shape[1] < nx):
            ax.add_patch(matplotlib.patches.Rectangle((0, 0), tile.shape[1] * dx, tile.shape[0] * dy, fill=False,
                                                      ls="--", lw=1.2, ec="black"))
            ax.text(tile.shape[1] * dx, tile.shape[0] * dy, " tile size", fontsize=7, va="top")
    fig.colorbar(im, ax=fig.axes[:2], label=f"height ({_unit(zu)})", extend="both", shrink=0.85)
    # NDFs
    ax = fig.add_subplot(gs[1, 0:2])
    if target_ndf is not None and tile_ndf is not None:
        edges = np.asarray(target_ndf.theta_edges, dtype=np.float64)
        ax.stairs(target_ndf.percent().sum(axis=1), edges, color=colors[0], fill=True, alpha=0.35,
                  label=names[0])
        ax.stairs(tile_ndf.percent().sum(axis=1), np.asarray(tile_ndf.theta_edges, dtype=np.float64),
                  color=colors[1], lw=1.8, label=names[1])
        ax.set_xlim(edges[0], edges[-1])
    ax.set_xlabel(r"$\theta_m$ (deg)")
    ax.set_ylabel("relative frequency (%)")
    ax.set_title("NDF", fontsize=9)
    ax.legend(fontsize=8, frameon=False)
    ax.grid(alpha=0.3)
    # PSDs
    ax = fig.add_subplot(gs[1, 2:4])
    if spectra:
        for (q, c), col, name in zip(spectra["psd"], colors, names):
            ok = np.isfinite(c) & (c > 0)
            ax.loglog(q[ok], c[ok], "-o", ms=2.5, color=col, label=name)
    ax.set_xlabel(f"wavenumber q (rad/{u})")
    ax.set_ylabel(f"PSD ({u}$^4$)")
    ax.set_title("radially averaged PSD", fontsize=9)
    ax.legend(fontsize=8, frameon=False)
    ax.grid(alpha=0.3, which="major", lw=0.5)
    # ACFs
    ax = fig.add_subplot(gs[1, 4:6])
    if spectra:
        for (r, c), col, name, length in zip(spectra["acf"], colors, names, acl):
            ok = np.isfinite(c)
            lab = name + (f" (length {length:.3g} {u})" if length is not None and math.isfinite(length) else "")
            ax.plot(r[ok], c[ok], color=col, lw=1.6, label=lab)
            if length is not None and math.isfinite(length):
                ax.axvline(length, color=col, ls="--", lw=0.9)
    ax.axhline(math.exp(-1.0), color="black", ls=":", lw=0.9)
    ax.axhline(0.0, color="black", lw=0.5)
    ax.set_xlabel(f"lag r ({u})")
    ax.set_ylabel("autocorrelation")
    ax.set_title("radially averaged autocorrelation", fontsize=9)
    ax.legend(fontsize=8, frameon=False)
    ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=11)
    return fig
