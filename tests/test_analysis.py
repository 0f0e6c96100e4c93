"""The per-run analysis (pipelines.analysis): the cast started in the background by write_artifacts
gives exactly what analyse measures in line (and the renders beside it are unchanged)."""

from __future__ import annotations

import math

import pytest
from hydra import compose, initialize_config_dir

import ndf2hf
from pipelines import analysis as A
from pipelines import config as C
from pipelines import render as R
from pipelines.jobs import load_config, prepare


def _job(*overrides: str):
    with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["strategy=projection", "target=ggx", "target.alpha=0.5",
                                                       "resolution=32", "boundary=periodic", *overrides])
    return prepare(load_config(cfg))


def test_background_cast_equals_the_inline_analysis(tmp_path):
    job = _job("analysis.render=" + ("on" if R.mitsuba_available() else "off"))
    result = ndf2hf.synthesize(job.target, rng=job.conf.seed, **job.synthesize_kwargs())
    full = A.write_artifacts(tmp_path / "bg", job, result)  # masking in the background
    (tmp_path / "inline").mkdir()
    inline = A.analyse(tmp_path / "inline", job, result.heightfield)
    assert {"g1_sampling_rmse", "n_rays", "g2_rmse_uncorrelated"} <= set(inline)
    assert R.mitsuba_available() <= ("brdf_rel_error" in inline)
    for k, v in inline.items():
        assert full[k] == v or (math.isnan(v) and math.isnan(full[k])), k
    names = ["masking.csv", "g2.csv"] + (["brdf.csv"] if R.mitsuba_available() else [])
    for name in names:
        assert (tmp_path / "bg" / name).read_bytes() == (tmp_path / "inline" / name).read_bytes(), name


def test_background_errors_reach_the_caller():
    def fail():
        raise ValueError("cast failed")

    with pytest.raises(ValueError, match="cast failed"):
        A._Background(fail).get()
    assert A._Background(lambda: 3).get() == 3


def test_references_rendered_beside_the_solve_give_the_same_run(tmp_path, monkeypatch):
    """start_references renders the target's references while the solve runs; the run's BRDF
    table and metrics are those of a run rendering everything after the solve."""
    pytest.importorskip("mitsuba")
    job = _job("analysis.render=on", "analysis.masking=false")
    used = []
    real = R.render_pairs

    def spy(*args, **kwargs):
        used.append(kwargs.get("references"))
        return real(*args, **kwargs)

    monkeypatch.setattr(R, "render_pairs", spy)
    ahead = A.start_references(job)
    assert ahead is not None
    result = ndf2hf.synthesize(job.target, rng=job.conf.seed, **job.synthesize_kwargs())
    ahead.solved()
    with_refs = A.write_artifacts(tmp_path / "ahead", job, result, references=ahead)
    after = A.write_artifacts(tmp_path / "after", job, result)
    assert used[0] is not None and used[1] is None
    assert len(used[0].images) == len(R.DEFAULT_DIRECTIONS)
    assert (tmp_path / "ahead" / "brdf.csv").read_bytes() == (tmp_path / "after" / "brdf.csv").read_bytes()
    assert with_refs["brdf_rel_error"] == after["brdf_rel_error"]
    assert A.start_references(_job("analysis.render=off")) is None


def test_no_references_ahead_on_a_single_thread(monkeypatch):
    """A job limited to one thread (a parallel sweep's, threads_per_job 1) has no core to spare
    beside its solve: its references are rendered after it."""
    pytest.importorskip("mitsuba")
    from ndf2hf import threads

    monkeypatch.setattr(threads, "max_threads", lambda: 1)
    assert A.start_references(_job("analysis.render=on")) is None
