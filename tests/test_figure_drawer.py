"""Figures drawn in a second process (pipelines.figure_drawer): the same pixels, nothing lost when
the child fails, and a run ends FINISHED only once its late files are recorded."""

from __future__ import annotations

import os
import signal
import time

import matplotlib.image as mpimg
import numpy as np
import pytest

import ndf2hf
from pipelines import figure_requests, plotting, recorder, tracking
from pipelines.figure_drawer import FigureDrawer
from pipelines.recorder import RunRecorder


def _same_pixels(a, b) -> bool:
    A, B = mpimg.imread(a), mpimg.imread(b)
    return A.shape == B.shape and np.array_equal(A, B)


def _requests(d, tag, seed=3, n=8):
    rng = np.random.default_rng(seed)
    h, ref = rng.normal(size=(n, n)), 5.0 + rng.normal(size=(n, n))
    return [figure_requests.ndf_png_request(d / f"ndf_{tag}.png", ndf2hf.measure_ndf(ref), ndf2hf.measure_ndf(h),
                                     mse=0.25, title="basic: target beside measured NDF"),
            figure_requests.heightfield_3d_png_request(d / f"h3d_{tag}.png", h, reference=ref, dx=0.5)]


@pytest.mark.parametrize("n", [8, 64])  # 64: drawn as its 48x48 corner, named in the title
def test_a_request_draws_what_the_direct_call_draws(tmp_path, n):
    rng = np.random.default_rng(n)
    h, ref = rng.normal(size=(n, n)), rng.normal(size=(n, n))
    t, m = ndf2hf.measure_ndf(ref), ndf2hf.measure_ndf(h)
    plotting.write_ndf_png(tmp_path / "ndf_direct.png", t, m, mse=1.5, title="x")
    plotting.write_heightfield_3d_png(tmp_path / "h3d_direct.png", h, reference=ref, dx=2.0)
    plotting.draw_request(figure_requests.ndf_png_request(tmp_path / "ndf_req.png", t, m, mse=1.5, title="x"))
    req = figure_requests.heightfield_3d_png_request(tmp_path / "h3d_req.png", h, reference=ref, dx=2.0)
    assert np.asarray(req["h"]).shape == (min(n, figure_requests.MAX_SURFACE_POINTS),) * 2
    plotting.draw_request(req)
    assert _same_pixels(tmp_path / "ndf_direct.png", tmp_path / "ndf_req.png")
    assert _same_pixels(tmp_path / "h3d_direct.png", tmp_path / "h3d_req.png")
    assert not list(tmp_path.glob("*.part"))


def test_a_2d_ndf_request_draws_what_the_direct_call_draws(tmp_path):
    rng = np.random.default_rng(5)
    t = ndf2hf.measure_ndf(rng.normal(size=(16, 16)), theta_bins=6, phi_bins=4)
    m = ndf2hf.measure_ndf(rng.normal(size=(16, 16)), theta_bins=6, phi_bins=4)
    plotting.write_ndf_png(tmp_path / "direct.png", t, m, mse=2.0)
    plotting.draw_request(figure_requests.ndf_png_request(tmp_path / "req.png", t, m, mse=2.0))
    assert _same_pixels(tmp_path / "direct.png", tmp_path / "req.png")


def test_an_unknown_request_is_refused_in_one_line(tmp_path):
    with pytest.raises(ValueError, match="kind must be one of"):
        plotting.draw_request({"kind": "pie", "path": str(tmp_path / "x.png")})


def test_the_child_draws_the_same_pixels(tmp_path):
    here = _requests(tmp_path, "here")
    for r in here:
        plotting.draw_request(r)
    d = FigureDrawer()
    try:
        batches = [d.submit(_requests(tmp_path, f"child{i}")) for i in range(3)]  # kept figures, redrawn
        paths = [p for b in batches for p in b.wait()]
        assert all(b.done() for b in batches)
        assert [b.drawn_here for b in batches] == [0, 0, 0]  # drawn there, not here
        assert d._proc.poll() is None
    finally:
        d.close()
    assert d._proc.poll() is not None  # stopped once it had answered everything
    assert [p.name for p in paths] == [f"{k}_child{i}.png" for i in range(3) for k in ("ndf", "h3d")]
    for i in range(3):
        assert _same_pixels(tmp_path / "ndf_here.png", tmp_path / f"ndf_child{i}.png")
        assert _same_pixels(tmp_path / "h3d_here.png", tmp_path / f"h3d_child{i}.png")


def test_a_dead_child_costs_nothing_but_speed(tmp_path):
    d = FigureDrawer()
    try:
        d.submit(_requests(tmp_path, "first")).wait()
        os.kill(d._proc.pid, signal.SIGKILL)
        d._proc.wait()
        deadline = time.monotonic() + 10
        while d._dead is None and time.monotonic() < deadline:  # the reader sees EOF
            time.sleep(0.01)
        batch = d.submit(_requests(tmp_path, "after"))
        paths = batch.wait()
    finally:
        d.close()
    assert batch.drawn_here == 2  # drawn here instead
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths)
    assert _same_pixels(tmp_path / "h3d_first.png", tmp_path / "h3d_after.png")


class _LateFiles:
    """A batch whose files appear when the test says so."""

    def __init__(self, path):
        self.path, self.ready = path, False

    def done(self):
        return self.ready

    def wait(self):
        if not self.ready:
            self.path.write_text("late\n")
            self.ready = True
        return [self.path]


def test_a_run_ends_finished_only_once_its_late_files_are_recorded(tmp_path):
    uri = f"sqlite:///{tmp_path / 'store.db'}"
    exp = tracking.ensure_store(uri, "late")
    with RunRecorder.start(uri, exp, run_name="late", tags={}, local_dir=tmp_path / "job") as rec:
        late = _LateFiles(rec.local_dir / "late.png")
        rec.finish_later(late)
    client = tracking.client(uri)
    try:
        assert client.get_run(rec.run_id).info.status == "RUNNING"  # its figure is not written yet
        assert recorder.finish_deferred() == 1  # not ready: still waiting
        late.path.write_text("late\n")
        late.ready = True
        assert recorder.finish_deferred() == 0
    finally:
        recorder.finish_deferred(block=True)
    assert client.get_run(rec.run_id).info.status == "FINISHED"
    assert "late.png" in {a.path for a in client.list_artifacts(rec.run_id)}


def test_deferred_runs_are_bounded_and_a_block_waits_for_all(tmp_path):
    uri = f"sqlite:///{tmp_path / 'store.db'}"
    exp = tracking.ensure_store(uri, "late")
    recs = []
    for i in range(recorder.MAX_DEFERRED + 2):
        with RunRecorder.start(uri, exp, run_name=f"late{i}", tags={}, local_dir=tmp_path / f"job{i}") as rec:
            rec.finish_later(_LateFiles(rec.local_dir / "late.png"))
        recs.append(rec)
    client = tracking.client(uri)
    status = [client.get_run(r.run_id).info.status for r in recs]
    assert status == ["FINISHED"] * 2 + ["RUNNING"] * recorder.MAX_DEFERRED  # the oldest were waited for
    assert recorder.finish_deferred(block=True) == 0
    assert all(client.get_run(r.run_id).info.status == "FINISHED" for r in recs)
