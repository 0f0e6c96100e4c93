"""The ambiguity explorer: K surfaces for one NDF, one parent run with their comparison."""

import pytest

from pipeline_support import Store


@pytest.fixture
def store(tmp_path):
    return Store(tmp_path)


def test_ambiguity_explorer_compares_surfaces_with_the_same_ndf(store):
    def hlist(items):  # a Hydra override list of strings (each quoted: they contain '=')
        return "[" + ",".join(f"'{i}'" for i in items) + "]"

    common = hlist(["target=ggx", "target.alpha=0.5", "resolution=48", "boundary=periodic", "analysis.render=off",
                    "analysis.mesh=none"])
    surfaces = "[" + ",".join(hlist(s) for s in (
        ["strategy=projection", "seed=0", "strategy.correlation_length=2"],
        ["strategy=projection", "seed=1", "strategy.correlation_length=6"],
        ["strategy=hybrid", "seed=2", "iterations=100000", "strategy.correlation_length=3"])) + "]"
    p = store.run("pipelines.ambiguity", f"common={common}", f"surfaces={surfaces}", *store.cli_args())
    assert p.returncode == 0, p.stderr
    runs = store.runs()
    parent = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "ambiguity"]
    kids = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent[0].info.run_id]
    assert len(parent) == 1 and len(kids) == 3
    assert all(k.data.tags["ndf2hf.kind"] == "synthesize" and "g1_rmse" in k.data.metrics
               and k.data.metrics["g1_orientation_spread"] > 0 for k in kids)
    par = parent[0]
    arts = {f.path for f in store.client().list_artifacts(par.info.run_id)}
    assert {"surfaces.csv", "pairs.csv", "surfaces.png", "masking_overlay.png", "ambiguity.md"} <= arts
    m = par.data.metrics
    assert m["n_surfaces"] == 3
    assert m["autocorrelation_length_max"] > 2 * m["autocorrelation_length_min"]  # different surfaces ...
    assert m["max_heldout_rel_error"] < 0.01                                     # ... with the same NDF
    assert m["max_g1_orientation_spread"] > 0 and m["max_g1_by_orientation_rmse_between"] > 0
    assert "## Between surfaces" in p.stdout and all(k.info.run_id in p.stdout for k in kids)
    # the report pipeline includes the exploration
    r = store.run("pipelines.report", f"mlflow.tracking_uri={store.uri}", f"report.out={store.tmp / 'rep'}",
                  "report.render=off")  # renders: tests/test_report_renders.py
    assert r.returncode == 0, r.stderr
    md = (store.tmp / "rep" / "report.md").read_text()
    assert f"(run {par.info.run_id})" in md and "g1_rmse_between" in md


def test_ambiguity_needs_periodic_surfaces(store):
    p = store.run("pipelines.ambiguity", "common=['target=ggx','boundary=open']", *store.cli_args())
    assert p.returncode == 2 and "periodic" in p.stderr and "Traceback" not in p.stderr
