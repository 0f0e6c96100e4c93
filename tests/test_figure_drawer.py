"""Figures drawn in a second process (pipelines.figure_drawer): the same pixels, nothing lost when
the child fails, and a run ends FINISHED only once its late files are recorded."""

from __future__ import annotations

import os
import signal
import sys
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


def test_encode_gives_every_array_back_exactly():
    rng = np.random.default_rng(5)
    v = {"a": rng.normal(size=(3, 4)), "f32": rng.random((2, 2)).astype(np.float32),
         "i": np.arange(6, dtype=np.int64).reshape(2, 3), "special": np.array([np.nan, np.inf, -np.inf, 1e-300, 0.1]),
         "nested": [rng.random(5), (np.float64(0.3), np.int32(7)), "text"], "shape": (9, 3), "none": None}
    import json

    back = figure_requests.decode(json.loads(json.dumps(figure_requests.encode(v))))
    for k in ("a", "f32", "i", "special"):
        assert back[k].dtype == v[k].dtype and back[k].shape == v[k].shape
        assert np.array_equal(back[k], v[k], equal_nan=True)
    assert np.array_equal(back["nested"][0], v["nested"][0]) and back["nested"][1] == [0.3, 7]
    assert back["nested"][2] == "text" and back["shape"] == [9, 3] and back["none"] is None
    with pytest.raises(ValueError, match="plot must be one of"):
        figure_requests.plot_request("x.png", "histogram", {})


def _analysis_data(seed=2):
    """The masking curves and G2 table of a small periodic surface, and appearance data of the
    shape pipelines.render.appearance_figure_data returns (random images: no Mitsuba needed)."""
    from ndf2hf.masking import masking_analysis
    from ndf2hf.targets import GGXTarget

    rng = np.random.default_rng(seed)
    h = rng.normal(scale=0.4, size=(16, 16))
    m = masking_analysis(h, GGXTarget(0.5), theta_deg=np.arange(0.0, 81.0, 20.0), phi_deg=(0.0, 90.0),
                         g2_pairs=[(20.0, 0.0, 40.0, 180.0), (60.0, 90.0, 30.0, 0.0)], rng=1)
    imgs = [rng.random((8, 8)).astype(np.float32) for _ in range(4)]
    appearance = {"heightfield": imgs[:2], "reference": imgs[2:], "labels": ["pair a", "pair b"],
                  "heightfield_mean": [float(i.mean()) for i in imgs[:2]],
                  "reference_mean": [float(i.mean()) for i in imgs[2:]], "rel_diff": [0.01, -0.02], "vmax": 0.9}
    return {"masking": m.curves, "g2": m.g2.table, "appearance": appearance}


def test_the_analysis_figures_drawn_by_the_child_are_the_ones_drawn_here(tmp_path):
    """masking.png, g2.png and appearance.png as requests (pipelines.analysis with a draw):
    the child's PNGs are pixel for pixel those of plotting.save in this process."""
    data = _analysis_data()
    for plot, d in data.items():
        plotting.save(getattr(plotting, f"plot_{plot}")(d), tmp_path / f"{plot}_here.png")
    drawer = FigureDrawer()
    try:
        batch = drawer.submit([figure_requests.plot_request(tmp_path / f"{plot}_child.png", plot, d)
                               for plot, d in data.items()])
        batch.wait()
        assert batch.drawn_here == 0
    finally:
        drawer.close()
    for plot in data:
        assert _same_pixels(tmp_path / f"{plot}_here.png", tmp_path / f"{plot}_child.png"), plot


def test_joined_batches_wait_for_both(tmp_path):
    drawer = FigureDrawer()
    try:
        a = drawer.submit(_requests(tmp_path, "a"))
        b = drawer.submit([figure_requests.plot_request(tmp_path / "m.png", "masking", _analysis_data()["masking"])])
        both = a.joined(b)
        assert [p.name for p in both.wait()] == ["ndf_a.png", "h3d_a.png", "m.png"]
        assert both.done() and all((tmp_path / n).is_file() for n in ("ndf_a.png", "h3d_a.png", "m.png"))
        with pytest.raises(ValueError, match="joined"):
            both.joined(a)
    finally:
        drawer.close()


JOB_PROCESS = """
import sys
from pipelines import synthesize
sys.argv = ["pipelines.synthesize", *sys.argv[1:]]
synthesize.main()
print("matplotlib imported:", "matplotlib" in sys.modules)
"""


@pytest.mark.slow
def test_a_single_run_draws_every_figure_aside_and_never_imports_matplotlib(tmp_path):
    """A periodic run with masking: ndf.png, heightfield_3d.png, masking.png and g2.png all come
    from the figure drawer; the job's process never imports matplotlib, and the run has them all."""
    from pipeline_support import Store

    store = Store(tmp_path)
    p = store.run_code(JOB_PROCESS, "strategy=projection", "resolution=16", "boundary=periodic",
                       "analysis.render=off", *store.cli_args(), "progress=false")
    assert p.returncode == 0, p.stderr
    assert "matplotlib imported: False" in p.stdout, p.stdout + p.stderr
    (run,) = store.runs()
    names = {a.path for a in store.client().list_artifacts(run.info.run_id)}
    assert {"ndf.png", "heightfield_3d.png", "masking.png", "g2.png", "masking.csv"} <= names
    assert run.info.status == "FINISHED"


# --- a parallel sweep's forked workers share the parent's drawer ----------------------------------
def _draw_in_a_forked_worker(d_str):
    """In a forked worker (ForkedWorkers' job function): one batch through this process's drawer."""
    from pathlib import Path

    from pipelines import figure_drawer

    batch = figure_drawer.shared().submit(_requests(Path(d_str), f"worker{os.getpid()}"))
    paths = batch.wait()
    return [str(p) for p in paths], batch.drawn_here, figure_drawer.shared().address


def _new_scales(d, tag: str) -> list[dict]:
    """NDF figures of surfaces ever rougher against one target: each on new y scales, so the
    drawer draws each figure's axes (their labels, mathtext among them) anew."""
    rng = np.random.default_rng(5)
    target = ndf2hf.measure_ndf(rng.normal(size=(8, 8)))
    out = []
    for k in range(8):
        h = 0.2 * 1.7 ** k * rng.normal(size=(8, 8))
        out += [figure_requests.ndf_png_request(d / f"ndf_{tag}{k}.png", target, ndf2hf.measure_ndf(h), mse=k,
                                                title="basic: target beside measured NDF"),
                figure_requests.heightfield_3d_png_request(d / f"h3d_{tag}{k}.png", h, dx=0.5)]
    return out


def _draw_many_in_a_forked_worker(d_str):
    """In a forked worker: figures on new scales through this process's drawer copy; how many
    it had to draw itself."""
    from pathlib import Path

    from pipelines import figure_drawer

    batch = figure_drawer.shared().submit(_new_scales(Path(d_str), "worker"))
    batch.wait()
    return batch.drawn_here


def test_a_drawer_and_its_forked_copy_draw_at_once_without_sharing_fonts(tmp_path, monkeypatch):
    """The drawer and its copy for a forked worker both draw figures whose axes are new to them
    (new scales: their labels, mathtext included, drawn again), at the same time. A font object
    kept across the fork reads its file through a descriptor both processes share, and glyphs
    then fail to load ("FT_Load_Glyph ... too many hints"): plotting.after_fork. Every figure is
    drawn by a drawer, none by the processes asking."""
    from hydra_plugins.ndf2hf_launcher.forked_workers import ForkedWorkers
    from pipelines import figure_drawer

    drawer = FigureDrawer(workers=1, warm=True)
    monkeypatch.setattr(figure_drawer, "_SHARED", drawer)
    drawer.start()
    workers = ForkedWorkers(1, lambda idx, overrides: _draw_many_in_a_forked_worker(overrides[0]))
    try:
        mine = drawer.submit(_new_scales(tmp_path, "parent"))
        drawn_there = workers.run(0, 0, [str(tmp_path)])
        mine.wait()
    finally:
        workers.release()
        figure_drawer.close_shared()
    assert drawn_there == 0 and mine.drawn_here == 0
    assert len(list(tmp_path.glob("*.png"))) == 32


def test_a_forked_worker_draws_through_its_own_copy_of_the_parents_drawer(tmp_path, monkeypatch):
    from hydra_plugins.ndf2hf_launcher.forked_workers import ForkedWorkers
    from pipelines import figure_drawer

    here = _requests(tmp_path, "here")
    for r in here:
        plotting.draw_request(r)
    drawer = FigureDrawer(workers=1, warm=True)
    monkeypatch.setattr(figure_drawer, "_SHARED", drawer)
    drawer.start()
    (address,) = drawer.worker_addresses
    folder = os.path.dirname(address)
    assert os.stat(folder).st_mode & 0o777 == 0o700  # the socket's folder is private
    assert drawer._reader is None  # no thread at the fork: the reader starts with the first figure
    workers = ForkedWorkers(1, lambda idx, overrides: _draw_in_a_forked_worker(overrides[0]))
    try:
        mine = drawer.submit(_requests(tmp_path, "parent"))
        paths, drawn_here, worker_address = workers.run(0, 0, [str(tmp_path)])
        mine.wait()
    finally:
        workers.release()
        figure_drawer.close_shared()
    assert drawn_here == 0 and mine.drawn_here == 0  # drawn by the drawer and its copy, not here
    assert worker_address == address
    assert drawer._proc.poll() is not None and not os.path.exists(folder)  # stopped, the socket removed
    for kind in ("ndf", "h3d"):
        worker_png = next(p for p in paths if os.path.basename(p).startswith(kind))
        assert _same_pixels(tmp_path / f"{kind}_here.png", worker_png)
        assert _same_pixels(tmp_path / f"{kind}_here.png", tmp_path / f"{kind}_parent.png")


@pytest.mark.parametrize("how", ["close", "stdin closed"])
def test_the_workers_copies_are_gone_when_the_drawer_is(tmp_path, how):
    """The drawer stops its copies by their pids and reaps them before it ends: none is left
    behind (they used to notice their drawer was gone up to 0.2 s later, orphans meanwhile)."""
    drawer = FigureDrawer(workers=2)
    drawer.start()
    drawer.submit(_requests(tmp_path, "x")).wait()  # warm and forked by now
    pid = drawer._proc.pid
    copies = [int(c) for c in open(f"/proc/{pid}/task/{pid}/children").read().split()]
    assert len(copies) == 2
    if how == "close":
        drawer.close()  # SIGTERM by pid, once every figure is answered
    else:  # the parent gone without a word: the drawer's stdin closes
        drawer._proc.stdin.close()
        drawer._proc.wait(timeout=10)
    left = [c for c in copies if os.path.exists(f"/proc/{c}")]  # at once: no waiting here
    assert left == [], [open(f"/proc/{c}/status").read().splitlines()[:3] for c in left]
    drawer.close()


def test_a_forked_worker_draws_itself_when_its_drawer_is_gone(tmp_path, monkeypatch):
    from hydra_plugins.ndf2hf_launcher.forked_workers import ForkedWorkers
    from pipelines import figure_drawer

    drawer = FigureDrawer(workers=1)
    monkeypatch.setattr(figure_drawer, "_SHARED", drawer)
    drawer.start()
    (address,) = drawer.worker_addresses
    os.kill(drawer._proc.pid, signal.SIGKILL)
    drawer._proc.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:  # its copy (if it was forked yet) leaves too
        try:
            import socket

            with socket.socket(socket.AF_UNIX) as probe:
                probe.connect(address)
        except OSError:
            break
        time.sleep(0.05)
    workers = ForkedWorkers(1, lambda idx, overrides: _draw_in_a_forked_worker(overrides[0]))
    try:
        paths, drawn_here, _ = workers.run(0, 0, [str(tmp_path)])
    finally:
        workers.release()
        figure_drawer.close_shared()
    assert drawn_here == 2 and all(os.path.getsize(p) > 0 for p in paths)  # nothing lost but speed


def test_where_a_job_draws_its_figures(tmp_path, monkeypatch):
    from pipelines import figure_drawer, synthesize
    from pipelines.config import SynthesizeConfig

    untimed, timed = SynthesizeConfig(), SynthesizeConfig(time_budget_s=1.5)
    serial = synthesize.JobContext(out_dir=tmp_path, multirun=True, figures_aside=True, sweep={"figures_aside": True})
    shared = synthesize.JobContext(out_dir=tmp_path, multirun=True, figures_aside=True,
                                   sweep={"figures_aside": True, "drawer_shares_cores": True})
    monkeypatch.setattr(figure_drawer, "started", lambda: True)
    for conf in (untimed, timed):  # a core of its own
        assert synthesize.figure_place(conf, serial) == synthesize.FIGURES_BESIDE
    assert synthesize.figure_place(untimed, shared) == synthesize.FIGURES_BESIDE
    assert synthesize.figure_place(timed, shared) == synthesize.FIGURES_HANDED  # no CPU taken from timed solves
    monkeypatch.setattr(figure_drawer, "started", lambda: False)  # a loky worker: no drawer there
    assert synthesize.figure_place(untimed, shared) == synthesize.FIGURES_HERE
    assert synthesize.figure_place(timed, shared) == synthesize.FIGURES_HERE
    assert synthesize.figure_place(untimed, synthesize.JobContext(out_dir=tmp_path)) == synthesize.FIGURES_HERE


SWEEP_PROCESS = """
import os, sys
from pipelines import recorder, synthesize
log = sys.argv.pop(1)
_run_job, _defer = synthesize.run_job, recorder._defer
deferred = [0]

def defer(rec):  # a run left to end once its figures are in
    deferred[0] += 1
    _defer(rec)

def run_job(conf, ctx):  # after each job, in whichever process ran it: was matplotlib needed there?
    try:
        return _run_job(conf, ctx)
    finally:
        with open(log, "a") as f:
            f.write(f"{os.getpid()} {'matplotlib' in sys.modules} {deferred[0]}\\n")

synthesize.run_job, recorder._defer = run_job, defer
sys.argv = ["pipelines.synthesize", *sys.argv[1:]]
synthesize.main()
"""


@pytest.mark.slow
@pytest.mark.parametrize("budget", [None, 0.3])
def test_a_parallel_sweeps_figures_go_to_the_drawer(tmp_path, budget):
    """hydra/launcher=parallel with forked workers: the jobs send their figures to the drawers
    started with the command (neither slot imports matplotlib); time-budgeted ones wait for them
    (no run is left to end later), so a drawer takes no CPU from the other slot's timed solve.
    Every run FINISHED with its figures."""
    from pipeline_support import Store

    store = Store(tmp_path)
    log = tmp_path / "jobs.txt"
    work = ["iterations=1000000000", f"time_budget_s={budget}"] if budget else ["iterations=300"]
    p = store.run_code(SWEEP_PROCESS, str(log), "-m", "hydra/launcher=parallel", "hydra.launcher.verbose=1", "hydra.launcher.join=start",
                       "seed=0,1,2,3", *work, *store.cli_args(), "progress=false")
    assert p.returncode == 0, p.stderr
    jobs = [line.split() for line in log.read_text().splitlines()]
    assert len(jobs) == 4 and len({pid for pid, _, _ in jobs}) == 2, jobs  # the parent and its forked worker
    assert {imported for _, imported, _ in jobs} == {"False"}, jobs
    if budget:
        assert {n for _, _, n in jobs} == {"0"}, jobs
    runs = [r for r in store.runs() if r.data.tags.get("ndf2hf.kind") == "synthesize"]
    assert len(runs) == 4 and {r.info.status for r in runs} == {"FINISHED"}
    for r in runs:
        names = {a.path for a in store.client().list_artifacts(r.info.run_id)}
        assert {"ndf.png", "heightfield_3d.png", "heightfield.npy", "history.csv"} <= names, names


@pytest.mark.slow
def test_a_parallel_sweep_of_one_job_at_a_time_draws_aside_as_a_serial_one(tmp_path):
    """hydra/launcher=parallel with n_jobs=1 runs every job in the parent process, as the basic
    launcher does, and its figures go to a drawer as a serial sweep's do (it drew them in the
    parent, importing matplotlib, and its jobs took twice as long)."""
    from pipeline_support import Store

    store = Store(tmp_path)
    log = tmp_path / "jobs.txt"
    p = store.run_code(SWEEP_PROCESS, str(log), "-m", "hydra/launcher=parallel", "hydra.launcher.n_jobs=1",
                       "seed=0,1,2", "iterations=300", *store.cli_args(), "progress=false")
    assert p.returncode == 0, p.stderr
    jobs = [line.split() for line in log.read_text().splitlines()]
    assert len(jobs) == 3 and len({pid for pid, _, _ in jobs}) == 1, jobs
    assert {imported for _, imported, _ in jobs} == {"False"}, jobs  # drawn aside
    runs = [r for r in store.runs() if r.data.tags.get("ndf2hf.kind") == "synthesize"]
    assert len(runs) == 3 and {r.info.status for r in runs} == {"FINISHED"}
    for r in runs:
        names = {a.path for a in store.client().list_artifacts(r.info.run_id)}
        assert {"ndf.png", "heightfield_3d.png"} <= names, names
