"""The per-run figures redraw one kept figure per layout: pixel for pixel what a fresh figure draws."""

from __future__ import annotations

import matplotlib.image as mpimg
import numpy as np
import pytest

import ndf2hf
from pipelines import plotting


def _same_pixels(a, b) -> bool:
    A, B = mpimg.imread(a), mpimg.imread(b)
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
