"""Kept figures: the per-run figures of a sweep redrawn, not rebuilt, and only where they change.

A sweep draws the same two layouts (``ndf.png``, ``heightfield_3d.png``) for every job. Building a
figure (axes, ticks, their text) costs more than drawing new data into it, so
:mod:`pipelines.plotting` keeps one figure per layout (:func:`kept`) and redraws it. Where most of
a layout never changes (the NDF figure's x axes, labels and caption), :class:`Backdrop` draws that
part once and, per job, only the artists marked as changing over it.

Both write what a fresh figure of :mod:`pipelines.plotting` saves, pixel for pixel
(``tests/test_plotting.py``), as an RGB PNG (the figures are opaque) at zlib level 1.
"""

from __future__ import annotations

import os
import struct
import threading
import zlib
from collections.abc import Hashable, Iterable

import numpy as np
from matplotlib.figure import Figure

#: zlib level 1 for the per-run PNGs (:func:`png_bytes`): the same pixels, written several times
#: faster than at the default level 6.
PNG_COMPRESS_LEVEL = 1
#: Held while a kept figure is drawn (the figure drawer and a job's thread may share them).
LOCK = threading.Lock()
_KEPT: dict[tuple, object] = {}
_MAX_KEPT = 16


def kept(key: tuple, build):
    """The figure kept for ``key``, built by ``build(new_figure)`` the first time (hold :data:`LOCK`)."""
    if key not in _KEPT:
        if len(_KEPT) >= _MAX_KEPT:
            _KEPT.clear()
        _KEPT[key] = build(new_agg_figure)
    return _KEPT[key]


def new_agg_figure(**kw) -> Figure:
    """A figure outside pyplot's registry (kept figures are never closed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = Figure(**kw)
    FigureCanvasAgg(fig)
    return fig


def png_bytes(rgb: np.ndarray, dpi: float) -> bytes:
    """``rgb`` (``uint8``, shape ``(height, width, 3)``) as a PNG file: 8-bit RGB, no row filter,
    zlib level :data:`PNG_COMPRESS_LEVEL`, ``dpi`` in its pHYs chunk. Twice as fast as PIL's
    encoder at level 1 for these figures (its per-row filter search costs more than it saves on
    flat-coloured plots, whose files come out smaller here)."""
    height, width, _ = rgb.shape
    rows = np.zeros((height, 1 + 3 * width), dtype=np.uint8)  # each row: filter type 0, then its pixels
    np.copyto(rows[:, 1:].reshape(height, width, 3), rgb, casting="same_kind")  # a view of ``rows``

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    per_metre = round(dpi / 0.0254)
    return b"".join((b"\x89PNG\r\n\x1a\n",
                     chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)),
                     chunk(b"pHYs", struct.pack(">IIB", per_metre, per_metre, 1)),
                     chunk(b"IDAT", zlib.compress(rows, PNG_COMPRESS_LEVEL)),
                     chunk(b"IEND", b"")))


def write_png(fig: Figure, path: os.PathLike | str, dpi: int) -> None:
    """``fig``'s canvas as drawn last, to ``path`` as an RGB PNG at ``dpi`` (:func:`png_bytes`; the
    pixels ``fig.savefig(path, dpi=dpi)`` writes for an opaque figure, without its alpha channel)."""
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
    with open(os.fspath(path), "wb") as f:
        f.write(png_bytes(rgb, dpi))


def draw(fig: Figure, path: os.PathLike | str, dpi: int) -> None:
    """Draw all of ``fig`` at ``dpi`` and write it (:func:`write_png`)."""
    if fig.dpi != dpi:
        fig.set_dpi(dpi)
    fig.canvas.draw()
    write_png(fig, path, dpi)


class Frame:
    """A kept figure drawn whole once per ``key`` without the artists that change per call, which
    are then drawn over a copy of it: the 3-D figure's axes, panes, ticks, titles and colour bar
    stay while its scale and titles do, and only its surfaces are drawn per run.

    A full draw, pixel for pixel, when the changing artists are drawn last in a full draw too: a
    3-D axes draws its panes and axes first and its collections over them (their ``zorder``
    follows the axes'), and the collections of different axes do not overlap."""

    #: Frames kept per figure (the scales a sweep's surfaces fall on; about 2 MB each).
    MAX_FRAMES = 8

    def __init__(self, fig: Figure) -> None:
        from collections import OrderedDict

        self.fig = fig
        self._frames: OrderedDict = OrderedDict()  # (dpi, key) -> the frame's pixels, newest last
        self.frames_drawn = 0  # how often a frame itself was drawn (the other calls reused one)

    def write(self, path: os.PathLike | str, dpi: int, *, key: Hashable, changing: Iterable) -> None:
        """Draw the figure and write it to ``path`` (:func:`write_png`): the frame for ``key``
        (drawn now unless one of the last :data:`MAX_FRAMES` keys), then ``changing`` over it
        (3-D collections are projected first, as their axes' draw does)."""
        fig, canvas = self.fig, self.fig.canvas
        changing = list(changing)
        for a in changing:
            a.set_animated(True)
        if fig.dpi != dpi:
            fig.set_dpi(dpi)
        k = (dpi, key)
        if k in self._frames:
            self._frames.move_to_end(k)
            for ax in fig.axes:  # a 3-D axes' box and projection for this scale, as its draw sets them
                if hasattr(ax, "get_proj"):
                    ax._unstale_viewLim()
                    ax.apply_aspect()
                    ax.M = ax.get_proj()
                    ax.invM = np.linalg.inv(ax.M)
        else:
            canvas.draw()  # not saving: the animated artists are left out
            self._frames[k] = canvas.copy_from_bbox(fig.bbox)
            while len(self._frames) > self.MAX_FRAMES:
                self._frames.popitem(last=False)
            self.frames_drawn += 1
        canvas.restore_region(self._frames[k])
        renderer = canvas.get_renderer()
        for a in changing:
            if hasattr(a, "do_3d_projection"):
                a.do_3d_projection()
            a.draw(renderer)
        write_png(fig, path, dpi)


class Backdrop:
    """A kept figure whose unchanging part is drawn once.

    ``still``: the artists inside the figure's axes that stay as they are while the backdrop's
    ``key`` (:meth:`write`) does (say an x axis); every other child of an axes changes per draw
    (its data, y axis, spines, legend), as do the figure-level artists listed in ``changing``
    (say a suptitle). Per draw, the backdrop is restored and, axes by axes in the figure's
    order, the axes' background patch and its changing artists are drawn over it in ``zorder`` as
    :meth:`matplotlib.axes.Axes.draw` orders them, then the figure's changing artists. That is a
    full draw pixel for pixel as long as no still artist lies inside an axes (ticks pointing out,
    no grid of the still axis). The backdrops of the last :data:`MAX_BACKDROPS` keys are kept."""

    #: Backdrops kept per figure (the scales a sweep's runs fall on; about 1.5 MB each).
    MAX_BACKDROPS = 8

    def __init__(self, fig: Figure, *, still: Iterable = (), changing: Iterable = ()) -> None:
        from collections import OrderedDict

        self.fig = fig
        self._still = {id(a) for a in still}
        for ax in fig.axes:
            self._still.update(id(t) for t in (ax.title, ax._left_title, ax._right_title))
        self._changing = list(changing)
        for a in self._changing:
            a.set_animated(True)
        self._backgrounds: OrderedDict = OrderedDict()  # (dpi, key) -> the backdrop's pixels, newest last
        self.backdrops_drawn = 0  # how often a backdrop itself was drawn (the other calls reused one)

    def _axes_changing(self, ax) -> list:
        out = [a for a in ax.get_children() if a is not ax.patch and id(a) not in self._still]
        for a in out:
            a.set_animated(True)
        return sorted(out, key=lambda a: a.get_zorder())  # stable: the axes' own order on ties

    def write(self, path: os.PathLike | str, dpi: int, key: Hashable) -> None:
        """Draw the figure and write it to ``path`` (:func:`write_png`); ``key`` names the state of
        the still artists (a key not among the last :data:`MAX_BACKDROPS` draws its backdrop)."""
        fig, canvas = self.fig, self.fig.canvas
        changing = [(ax, self._axes_changing(ax)) for ax in fig.axes]
        if fig.dpi != dpi:
            fig.set_dpi(dpi)
        k = (dpi, key)
        if k in self._backgrounds:
            self._backgrounds.move_to_end(k)
        else:
            canvas.draw()  # not saving: the animated artists are left out
            self._backgrounds[k] = canvas.copy_from_bbox(fig.bbox)
            while len(self._backgrounds) > self.MAX_BACKDROPS:
                self._backgrounds.popitem(last=False)
            self.backdrops_drawn += 1
        canvas.restore_region(self._backgrounds[k])
        renderer = canvas.get_renderer()
        for ax, mine in changing:
            if mine:
                ax.patch.draw(renderer)  # what the axes covers, as in a full draw
                for a in mine:
                    a.draw(renderer)
        for a in sorted(self._changing, key=lambda a: a.get_zorder()):
            a.draw(renderer)
        write_png(fig, path, dpi)
