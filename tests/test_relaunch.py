"""Relaunching a sweep does not redo work: jobs FINISHED before with the same config hash are
skipped, FAILED or KILLED ones resume from their checkpoints, and the parent says how many."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline_support import Store

LONG = ["strategy=theta", "resolution=32", "boundary=periodic", "step_size=0.05", "schedule.t0=0.01",
        "schedule.gamma=0.99999", "iterations=400000", "checkpoint_every_s=0.01"]


@pytest.fixture
def store(tmp_path) -> Store:
    return Store(tmp_path)


def _jobs(store):
    return [r for r in store.runs() if r.data.tags.get("ndf2hf.kind") == "synthesize"]


def _parents(store):
    return sorted((r for r in store.runs() if r.data.tags.get("ndf2hf.kind") == "sweep"),
                  key=lambda r: r.info.start_time)


def test_relaunch_skips_finished_and_resumes_failed_jobs(store, tmp_path):
    # a sweep whose second job fails midway (after checkpoints)
    p = store.synthesize(*LONG, "seed=0,1", multirun=True)
    assert p.returncode == 0, p.stderr[-3000:]
    p = store.synthesize(*LONG, "seed=2", "debug.fail_at_iteration=150000", multirun=True)
    assert p.returncode == 1
    before = {r.info.run_id: r.info.status for r in _jobs(store)}
    assert sorted(before.values()) == ["FAILED", "FINISHED", "FINISHED"]

    # the relaunch of the whole sweep, without the fault
    p = store.synthesize(*LONG, "seed=0,1,2", multirun=True)
    assert p.returncode == 0, p.stderr[-3000:]
    jobs = _jobs(store)
    new = [r for r in jobs if r.info.run_id not in before]
    assert len(new) == 1, "nothing runs twice: only the failed job ran again"
    (resumed,) = new
    failed = [rid for rid, st in before.items() if st == "FAILED"][0]
    assert resumed.info.status == "FINISHED" and resumed.data.tags["resumed_from"] == failed
    parent = _parents(store)[-1]
    assert parent.data.metrics["sweep_n_skipped"] == 2 and parent.data.metrics["sweep_n_resumed"] == 1

    # the resumed job ends where an uninterrupted run of the same config ends, bit for bit
    p = store.synthesize(*LONG, "seed=2", "relaunch=rerun", multirun=True)
    assert p.returncode == 0, p.stderr[-3000:]
    fresh = [r for r in _jobs(store) if r.info.run_id not in before and r.info.run_id != resumed.info.run_id]
    assert len(fresh) == 1
    c = store.client()
    a = np.load(c.download_artifacts(resumed.info.run_id, "heightfield.npy", str(tmp_path / "a")))
    b = np.load(c.download_artifacts(fresh[0].info.run_id, "heightfield.npy", str(tmp_path / "b")))
    assert np.array_equal(a, b)
