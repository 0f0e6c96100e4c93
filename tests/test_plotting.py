"""The per-run figures redraw one kept figure per layout: pixel for pixel what a fresh figure draws."""

from __future__ import annotations

import matplotlib.image as mpimg
import numpy as np
import pytest

import ndf2hf
from pipelines import plotting


def _rgb(path) -> np.ndarray:
    """The picture's RGB; an alpha channel, if written, must be opaque (the kept figures write
    RGB, a fresh figure's savefig RGBA)."""
    a = mpimg.imread(path)
    if a.shape[2] == 4:
        assert (a[..., 3] == 1.0).all(), path
    return a[..., :3]


def _same_pixels(a, b) -> bool:
    A, B = _rgb(a), _rgb(b)
    return A.shape == B.shape and np.array_equal(A, B)


def _fields():
    rng = np.random.default_rng(7)
    return [rng.normal(size=(8, 8)), 40.0 + 9.0 * rng.normal(size=(8, 8)), rng.normal(size=(64, 64)),
            np.zeros((8, 8))]


@pytest.mark.parametrize("title", [None, "a title"])
def test_kept_ndf_figure_draws_what_a_fresh_one_draws(tmp_path, title):
    fields = _fields()
    target = ndf2hf.measure_ndf(fields[0])
    for i, h in enumerate(fields):  # each redraw follows a different surface
        m = ndf2hf.measure_ndf(h)
        t = f"{title} {i}" if title else None
        plotting.save(plotting.plot_ndf(target, m, mse=0.5 * i, title=t), tmp_path / f"fresh{i}.png")
        plotting.write_ndf_png(tmp_path / f"kept{i}.png", target, m, mse=0.5 * i, title=t)
        assert _same_pixels(tmp_path / f"fresh{i}.png", tmp_path / f"kept{i}.png"), i


@pytest.mark.parametrize("with_reference", [False, True])
def test_kept_3d_figure_draws_what_a_fresh_one_draws(tmp_path, with_reference):
    fields = _fields()
    ref = fields[1] if with_reference else None
    for i, h in enumerate(fields):
        plotting.save(plotting.plot_heightfield_3d(h, reference=ref, dx=0.5), tmp_path / f"fresh{i}.png")
        plotting.write_heightfield_3d_png(tmp_path / f"kept{i}.png", h, reference=ref, dx=0.5)
        assert _same_pixels(tmp_path / f"fresh{i}.png", tmp_path / f"kept{i}.png"), i


def test_a_kept_3d_frame_is_drawn_once_per_scale_and_reused_pixel_for_pixel(tmp_path):
    """Surfaces on one scale share the figure's frame (axes, ticks, titles, colour bar), drawn
    once; a scale seen a few runs ago reuses its frame too. Each is still the fresh figure."""
    from pipelines import kept_figures

    a, b = _fields()[:2]
    ref = 0.5 * a
    plotting.write_heightfield_3d_png(tmp_path / "warm.png", a, reference=ref)  # the layout exists now
    frame = kept_figures._KEPT[("3d", 2, "")].frame
    # a and 0.99 a fall on one scale; 3 a on another; then back to the first
    runs = [a, 0.99 * a, 3.0 * a, 0.98 * a]
    scales = [plotting.shared_scale([ref, h]) for h in runs]
    assert scales[0] == scales[1] == scales[3] != scales[2]
    before = frame.frames_drawn
    for i, h in enumerate(runs):
        plotting.save(plotting.plot_heightfield_3d(h, reference=ref), tmp_path / f"fresh{i}.png")
        plotting.write_heightfield_3d_png(tmp_path / f"kept{i}.png", h, reference=ref)
        assert _same_pixels(tmp_path / f"fresh{i}.png", tmp_path / f"kept{i}.png"), i
    assert frame.frames_drawn - before == 1  # the new scale's only (a's was drawn warming)


def test_a_kept_ndf_backdrop_is_drawn_once_per_scale_and_reused_pixel_for_pixel(tmp_path):
    """NDF figures on one y scale share the figure's backdrop (axes, tick labels, axis labels,
    caption), drawn once; a scale seen a few runs ago reuses its backdrop too. Each is still the
    fresh figure."""
    from pipelines import kept_figures

    rng = np.random.default_rng(3)
    target = ndf2hf.measure_ndf(rng.normal(size=(16, 16)))
    t = target.percent().sum(axis=1)
    surfaces = [rng.normal(size=(16, 16)) for _ in range(40)]
    by_scale: dict = {}
    for h in surfaces:
        m = ndf2hf.measure_ndf(h)
        by_scale.setdefault(plotting.ndf_y_limits(t, m.percent().sum(axis=1)), []).append(m)
    common = max(by_scale.values(), key=len)
    other = next(ms for ms in by_scale.values() if ms is not common)
    assert len(common) >= 3
    runs = [common[0], common[1], other[0], common[2]]
    plotting.write_ndf_png(tmp_path / "warm.png", target, common[0])  # the layout exists now
    backdrop = kept_figures._KEPT[("ndf", plotting._ndf_caption(target, "auto"), False)][3]
    before = backdrop.backdrops_drawn
    for i, m in enumerate(runs):
        plotting.save(plotting.plot_ndf(target, m, mse=float(i)), tmp_path / f"fresh{i}.png")
        plotting.write_ndf_png(tmp_path / f"kept{i}.png", target, m, mse=float(i))
        assert _same_pixels(tmp_path / f"fresh{i}.png", tmp_path / f"kept{i}.png"), i
    assert backdrop.backdrops_drawn - before == 1  # the other scale's only (the common one was drawn warming)


def test_ndf_scales_are_round_numbers_above_the_bars():
    rng = np.random.default_rng(0)
    for x in np.exp(rng.uniform(np.log(1e-4), np.log(1e4), 2000)):
        r = plotting.round_up(x)
        assert x <= r <= 1.25 * x  # a tick of MaxNLocator(5): steps of 1, 2, 2.5, 5 (x 10^k)
    assert len({plotting.round_up(x) for x in np.linspace(31.0, 34.0, 50)}) == 2  # runs share a few scales
    t = np.array([10.0, 30.0, 60.0])
    top, lim = plotting.ndf_y_limits(t, t + np.array([4.0, -2.0, -2.0]))
    assert top >= 1.12 * 60.0 and lim >= 1.15 * 4.0
    assert plotting.ndf_y_limits(t, t)[1] >= plotting.RESIDUAL_FLOOR_PTS  # a match is not magnified
    assert plotting.ndf_y_limits(t, t)[1] == plotting.ndf_y_limits(t, t + 1e-9)[1]


def test_3d_scales_are_round_numbers_around_the_heights():
    lo_hi, ex = plotting.shared_scale([np.array([[-0.84, 0.6], [0.1, 0.2]])])
    assert lo_hi == (-1.0, 0.75) and ex == 1.0  # steps of 0.25 (6 bins) just outside the heights
    assert plotting.shared_scale([np.array([[-0.81, 0.52]])])[0] == (-1.0, 0.75)  # so runs share a scale
    (lo, hi), _ = plotting.shared_scale([np.full((2, 2), 3.0)])
    assert lo <= 3.0 < hi  # a flat field still gets a range


def test_kept_figures_differ_when_the_data_do(tmp_path):
    """The equality above is not vacuous: two surfaces give two different pictures."""
    a, b = _fields()[:2]
    plotting.write_heightfield_3d_png(tmp_path / "a.png", a)
    plotting.write_heightfield_3d_png(tmp_path / "b.png", b)
    assert not _same_pixels(tmp_path / "a.png", tmp_path / "b.png")
    t = ndf2hf.measure_ndf(a)
    plotting.write_ndf_png(tmp_path / "c.png", t, ndf2hf.measure_ndf(a), mse=0.0)
    plotting.write_ndf_png(tmp_path / "d.png", t, ndf2hf.measure_ndf(b), mse=1.0)
    assert not _same_pixels(tmp_path / "c.png", tmp_path / "d.png")


@pytest.mark.parametrize("shape", [(1, 1), (7, 3), (429, 594)])
def test_png_writer_round_trips_every_pixel(tmp_path, shape):
    """kept_figures.png_bytes against PIL's reader: the same pixels, RGB, the dpi in pHYs."""
    import io

    from PIL import Image

    from pipelines import kept_figures

    rgb = np.random.default_rng(sum(shape)).integers(0, 256, size=(*shape, 3), dtype=np.uint8)
    im = Image.open(io.BytesIO(kept_figures.png_bytes(rgb, 110)))
    assert im.mode == "RGB" and im.size == (shape[1], shape[0])
    assert np.array_equal(np.asarray(im), rgb)
    assert im.info["dpi"] == pytest.approx((110, 110), abs=0.01)
