"""Renders made at report time (``report.render``): on a small real store (a sweep through the
command line: basic and projection on GGX 0.3, 16x16, two seeds), the report renders the best
surfaces it shows at ``report.render_pixels`` (>= 128) and embeds them; the renders are noise-free
to the eye by the measure ``pipelines.render.pixel_noise`` (two renders with different seeds), which
a cheap render fails; without Mitsuba the report is still written, with one logged line."""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from pipeline_support import ROOT, Store  # noqa: E402

from pipelines import render as R  # noqa: E402
from pipelines import report, report_figures  # noqa: E402
from pipelines.config import ReportOptions  # noqa: E402

EXPERIMENT = "ndf2hf"


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("renders")
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), old]))  # this checkout's code
    try:
        s = Store(tmp)
        p = s.synthesize("strategy=basic,projection", "seed=0,1", "resolution=16", "target=ggx", "target.alpha=0.3",
                         "boundary=periodic", "iterations=300", "analysis.masking=false", "analysis.render=off",
                         "analysis.mesh=none", multirun=True)
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH")
        else:
            os.environ["PYTHONPATH"] = old
    assert p.returncode == 0, p.stderr[-3000:]
    return s


@pytest.fixture(scope="module")
def mi():
    return pytest.importorskip("mitsuba")


def _png_shape(path: Path) -> tuple[int, int]:
    import matplotlib.image

    return matplotlib.image.imread(path).shape[:2]


def test_report_renders_the_best_surfaces_at_report_time(store, mi, tmp_path):
    out = tmp_path / "rep"
    files, runs = report.build_report(store.uri, EXPERIMENT, out, bootstrap=50, render_max=2)
    renders = sorted(out.glob("render_01_*.png"))
    # one set (ggx, 16x16): its two strategies' best surfaces and the target's BRDF, two views each
    assert len(renders) == 3 * len(R.REPORT_DIRECTIONS)
    assert all(_png_shape(p) == (R.REPORT_PIXELS, R.REPORT_PIXELS) for p in renders)
    assert R.REPORT_PIXELS >= 128 and ReportOptions().render_pixels == R.REPORT_PIXELS
    assert set(renders) <= set(files)
    html = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    assert "Rendered appearance of the best surfaces" in html and "renders_01.png" in md
    assert (out / "renders_01.png").is_file()
    # the renders are of the best run of each strategy, named in the caption
    best = {}
    for r in runs:
        if r.strategy not in best or r.metric("best_mse") < best[r.strategy].metric("best_mse"):
            best[r.strategy] = r
    caption = html.split("Rendered appearance of the best surfaces", 2)[2].split("</figcaption>")[0]
    assert all(r.run_id in caption for r in best.values())
    # 16x16 surfaces: a pixel sees an eighth of a cell, so a quarter of the 256 spp
    assert R.surface_spp((16, 16), R.REPORT_PIXELS, R.REPORT_SPP) == 64
    assert "64/64 samples per pixel for the surfaces" in caption
    assert f"{R.REPORT_PIXELS} x {R.REPORT_PIXELS} px" in caption


def test_render_max_bounds_the_renders(store, mi, tmp_path):
    out = tmp_path / "one"
    report.build_report(store.uri, EXPERIMENT, out, bootstrap=50, render_max=1, render_spp=4)
    assert len(list(out.glob("render_*.png"))) == 2 * len(R.REPORT_DIRECTIONS)  # one surface + the reference
    out = tmp_path / "off"
    report.build_report(store.uri, EXPERIMENT, out, bootstrap=50, render_mode="off")
    assert not list(out.glob("render*.png")) and (out / "report.html").is_file()


def test_without_mitsuba_the_report_is_written_with_one_line(store, tmp_path, monkeypatch, caplog):
    monkeypatch.setitem(sys.modules, "mitsuba", None)  # import mitsuba -> ImportError
    out = tmp_path / "nomi"
    with caplog.at_level(logging.INFO, logger="pipelines.report"):
        report.build_report(store.uri, EXPERIMENT, out, bootstrap=50)
    lines = [r for r in caplog.records if "Mitsuba" in r.getMessage()]
    assert len(lines) == 1 and "report.render=auto" in lines[0].getMessage()
    assert (out / "report.html").is_file() and (out / "report.md").is_file()
    assert not list(out.glob("render*.png"))
    with pytest.raises(report.ReportError, match="report.render=on"):
        report.build_report(store.uri, EXPERIMENT, tmp_path / "on", bootstrap=50, render_mode="on")


def _surface(n):
    """A projection surface for GGX 0.3, ``n`` x ``n``."""
    import ndf2hf
    from ndf2hf.targets import GGXTarget

    return ndf2hf.synthesize(GGXTarget(0.3), strategy="projection", resolution=n, boundary="periodic",
                             rng=0).heightfield


def _noise(h, spp):
    kw = dict(boundary="periodic", spp=spp, pixels=R.REPORT_PIXELS)
    a, b = R.render_views(h, seed=0, **kw), R.render_views(h, seed=1, **kw)
    return [R.pixel_noise(x, y) for x, y in zip(a, b)]


@pytest.mark.parametrize("n", [64, 256])  # half a cell per pixel (a quarter of the spp), 2 x 2 cells
def test_report_renders_are_noise_free_and_cheap_ones_are_not(mi, n):
    h = _surface(n)
    spp = R.surface_spp(h.shape, R.REPORT_PIXELS, R.REPORT_SPP)
    assert spp == (R.REPORT_SPP // 4 if n == 64 else R.REPORT_SPP)
    # at the report's samples per pixel every view stays below 1 % of the display range ...
    assert max(_noise(h, spp)) < R.NOISE_FREE
    # ... which the per-run appearance's 16 spp does not at 2 x 2 cells per pixel: the measure sees noise
    if n == 256:
        assert min(_noise(h, 16)) > R.NOISE_FREE


def test_reference_renders_are_noise_free(mi):
    from ndf2hf.targets import GGXTarget

    kw = dict(spp=R.reference_spp(R.REPORT_SPP), pixels=R.REPORT_PIXELS)
    a = R.render_reference_views(GGXTarget(0.3), seed=0, **kw)
    b = R.render_reference_views(GGXTarget(0.3), seed=1, **kw)
    for x, y in zip(a, b):
        # relative to the plane's own mean radiance, stricter than the shared display scale
        assert R.pixel_noise(x, y, vmax=float(np.mean(x))) < R.NOISE_FREE


def test_pixel_noise_is_the_per_pixel_standard_deviation():
    rng = np.random.default_rng(0)
    truth = np.full((128, 128), 2.0)
    a, b = truth + rng.normal(0, 0.05, truth.shape), truth + rng.normal(0, 0.05, truth.shape)
    assert R.pixel_noise(a, b, vmax=2.0) == pytest.approx(0.05 / 2.0, rel=0.02)
    assert R.pixel_noise(truth, truth) == 0.0


def test_allotment_gives_each_set_its_best_surface_first():
    assert report_figures.render_allotment([3, 1, 2], 4) == [2, 1, 1]
    assert report_figures.render_allotment([3, 1, 2], 2) == [1, 1, 0]
    assert report_figures.render_allotment([3, 1, 2], 99) == [3, 1, 2]
    assert report_figures.render_allotment([3, 1], 0) == [0, 0]


def test_set_target_rebuilds_the_target_and_its_bsdf(store):
    from pipelines.report_data import group_sets, search
    from pipelines.tracking import experiment_id

    runs = search(store.uri, experiment_id(store.uri, EXPERIMENT), report.selection_filter())
    (s,) = group_sets(runs, bootstrap=0)
    t = report_figures.set_target(s)
    assert t.bsdf()["distribution"] == "ggx" and t.bsdf()["alpha_u"] == t.bsdf()["alpha_v"] == 0.3


def test_set_target_rebuilds_a_generated_heightfield_target():
    from ndf2hf.surfaces import uniform_heightfield
    from pipelines.report_data import RunSet

    key = tuple(sorted({"target.name": "heightfield", "target.path": "None", "target.height_scale": "1.0",
                        "target.generator": "uniform", "target.generator_resolution": "8",
                        "target.generator_seed": "2024", "target.amplitude": "1.0", "target.generator_options": "{}",
                        "target.boundary": "None", "target.dx": "None", "resolution": "8", "boundary": "open",
                        "dx": "1.0", "ndf.theta_bins": "9", "ndf.phi_bins": "1"}.items()))
    t = report_figures.set_target(RunSet("s", "", key, [], [], {}))
    assert t.name == "heightfield" and t.boundary == "open" and t.bsdf() is None  # rendered as a mesh
    assert np.array_equal(t.heightfield, uniform_heightfield(8, rng=2024))
