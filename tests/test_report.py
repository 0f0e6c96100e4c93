"""The report on a synthetic mixed store (two targets, two resolutions, annealing and projection,
several seeds) built cheaply through MlflowClient: comparable sets, statistics, CSVs, templates,
line budget; the paper table; 1000 runs (slow); verify on a real tiny sweep (slow)."""

from __future__ import annotations

import csv
import os
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import report_store  # noqa: E402
from pipeline_support import Store, html_body_text  # noqa: E402

from pipelines import plotting, report, report_data  # noqa: E402


def _read(path: Path) -> list[dict]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


BOOTSTRAP = 200


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    root = tmp_path_factory.mktemp("mixed")
    uri = report_store.make_store(root, seeds=2)
    out = root / "report"
    # renders: tests/test_report_renders.py
    files, runs = report.build_report(uri, report_store.EXPERIMENT, out, bootstrap=BOOTSTRAP, render_mode="off")
    return {"uri": uri, "out": out, "runs": runs, "files": files,
            "runs_csv": _read(out / "runs.csv"), "summary_csv": _read(out / "summary.csv")}


def test_outputs_exist_with_contract_columns(mixed):
    out = mixed["out"]
    for name in ("report.html", "report.md", "runs.csv", "summary.csv"):
        assert (out / name).is_file()
    with (out / "summary.csv").open() as f:
        header = next(csv.reader(f))
    assert header == report_data.SUMMARY_COLUMNS
    # the contract's columns first, in its order; the bootstrap interval after them
    assert header[:10] == ["set", "factor", "level", "n", "best_mse_median", "best_mse_q1", "best_mse_q3",
                           "heldout_rel_error_median", "heldout_rel_error_q1", "heldout_rel_error_q3"]
    assert header[10:] == ["best_mse_ci_lo", "best_mse_ci_hi", "heldout_rel_error_ci_lo", "heldout_rel_error_ci_hi"]
    with (out / "runs.csv").open() as f:
        header = next(csv.reader(f))
    assert header[:5] == ["run_id", "set", "strategy", "target", "resolution"] and header[-1] == "command"
    assert {"best_mse", "heldout_rel_error", "step_size", "strategy.projection_iters"} <= set(header)
    assert len(mixed["runs_csv"]) == len(report_store.designs(2)) + 1


def test_sets_never_mix(mixed):
    rows = mixed["runs_csv"]
    params = {r.run_id: dict(r.set_key) for r in mixed["runs"]}
    by_set: dict[str, set] = {}
    for row in rows:
        p = params[row["run_id"]]
        by_set.setdefault(row["set"], set()).add(
            (p["target.name"], p["target.alpha"], p["resolution"], p["boundary"], p["ndf.theta_bins"], p["ndf.phi_bins"]))
    assert all(len(v) == 1 for v in by_set.values())
    assert len(by_set) == 4  # 2 targets x 2 resolutions
    assert len({next(iter(v)) for v in by_set.values()}) == 4  # and no two sets share a key


def test_summary_equals_a_recomputation(mixed):
    rows = mixed["runs_csv"]
    summary = mixed["summary_csv"]
    assert summary
    checked = 0
    for s in summary:
        if s["factor"] == "config":
            continue
        col = s["factor"]
        level = [r for r in rows if r["set"] == s["set"] and r[col] == s["level"]]
        for metric in ("best_mse", "heldout_rel_error"):
            x = np.array([float(r[metric]) for r in level])
            q1, med, q3 = np.percentile(x, [25, 50, 75])
            assert float(s[f"{metric}_median"]) == pytest.approx(med, rel=1e-12)
            assert float(s[f"{metric}_q1"]) == pytest.approx(q1, rel=1e-12)
            assert float(s[f"{metric}_q3"]) == pytest.approx(q3, rel=1e-12)
        assert int(s["n"]) == len(level)
        checked += 1
    assert checked > 10
    # only factors that vary in a set: strategy, step_size, projection_iters (not seed, not fixed ones)
    factors = {s["factor"] for s in summary}
    assert {"strategy", "step_size", "strategy.projection_iters", "config"} <= factors
    assert not factors & {"seed", "schedule.t0", "iterations", "target.alpha", "resolution"}


def _bootstrap_median_interval(x: np.ndarray, resamples: int, seed: int = 0) -> tuple[float, float]:
    """The 95 % percentile-bootstrap interval of the median, written out here on its own."""
    if x.size == 1:
        return float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(resamples, x.size))
    meds = np.median(x[idx], axis=1)
    return float(np.percentile(meds, 2.5)), float(np.percentile(meds, 97.5))


def test_summary_interval_equals_a_recomputation(mixed):
    rows = mixed["runs_csv"]
    checked = 0
    for s in mixed["summary_csv"]:
        if s["factor"] == "config":
            continue
        col = s["factor"]
        # a level's runs in the set's order: strategy, then best_mse, then run id (the resampling's
        # seed is fixed, so the order of the values is part of the result)
        level = sorted((r for r in rows if r["set"] == s["set"] and r[col] == s["level"]),
                       key=lambda r: (r["strategy"], float(r["best_mse"]), r["run_id"]))
        for metric in ("best_mse", "heldout_rel_error"):
            x = np.array([float(r[metric]) for r in level])
            lo, hi = _bootstrap_median_interval(x, BOOTSTRAP)
            assert float(s[f"{metric}_ci_lo"]) == pytest.approx(lo, rel=1e-12)
            assert float(s[f"{metric}_ci_hi"]) == pytest.approx(hi, rel=1e-12)
            assert float(s[f"{metric}_ci_lo"]) <= float(s[f"{metric}_median"]) <= float(s[f"{metric}_ci_hi"])
            checked += float(s[f"{metric}_ci_lo"]) < float(s[f"{metric}_ci_hi"])  # a real interval
    assert checked > 10


def test_config_rows_differ_only_by_seed(mixed):
    for s in (x for x in mixed["summary_csv"] if x["factor"] == "config"):
        n = int(s["n"])
        assert n in (2, 3)  # 2 seeds (+1 old-style run)


def test_options_a_strategy_does_not_use_are_blank(mixed):
    for row in mixed["runs_csv"]:
        if row["strategy"] == "projection":
            assert row["step_size"] == row["iterations"] == row["schedule.t0"] == row["strategy.chains"] == ""
            assert row["strategy.projection_iters"] != ""
        else:
            assert row["strategy.projection_iters"] == "" and row["step_size"] != ""
        assert "mlflow.experiment" not in row and "progress" not in row


def test_documents_name_every_run_and_stay_short(mixed):
    html = (mixed["out"] / "report.html").read_text()
    md = (mixed["out"] / "report.md").read_text()
    for r in mixed["runs"]:
        assert r.run_id in html
        assert r.run_id in md  # fewer than 50 runs: report.md names them all
    assert len(md.splitlines()) <= report.MD_MAX_LINES
    assert "<details>" in html and "data:image/png;base64," in html and "<script" not in html
    assert "http" not in html_body_text(html)  # no external link or resource
    for line in md.splitlines():
        if line.startswith("!["):
            assert (mixed["out"] / line.split("](", 1)[1].rstrip(")")).is_file()
    assert "Set beckmann-8-periodic-9x1" in md


def test_curve_axes_keep_projection_apart():
    from pipelines.report_data import MOVES_AXIS, axis_of

    assert axis_of("basic") == axis_of("phi") == MOVES_AXIS
    assert axis_of("projection") != MOVES_AXIS


def test_colour_per_level_is_stable():
    assert plotting.color_for("basic") == plotting.FIXED_COLORS["basic"]
    assert plotting.color_for("step_size=0.1") == plotting.color_for("step_size=0.1")
    assert len({plotting.color_for(s) for s in ("basic", "theta", "phi", "projection", "hybrid")}) == 5
    # a CRC, not Python's salted hash(): the same in another process
    import subprocess
    code = "from pipelines import plotting; print(plotting.color_for('step_size=0.1'))"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                       cwd=Path(__file__).resolve().parent.parent)
    assert p.stdout.strip() == plotting.color_for("step_size=0.1")


def test_bootstrap_interval_brackets_the_median():
    st = report_data.stats(np.arange(1.0, 21.0), bootstrap=500)
    assert st.n == 20 and st.median == 10.5 and st.ci_lo <= st.median <= st.ci_hi
    assert report_data.stats([np.nan]).n == 0


def test_paper_table_sets_the_papers_numbers_beside_ours(tmp_path):
    c = {"resolution": "8", "seed": "0", "boundary": "open", "dx": "1.0", "ndf.theta_bins": "9",
         "ndf.phi_bins": "1", "target.name": "heightfield"}
    final = {**c, "strategy.name": "phi", "iterations": "5000", "step_size": "0.1", "schedule.name": "geometric",
             "schedule.t0": "1500.0", "schedule.gamma": "0.999"}
    runs = [("phi", {**final, "seed": str(s)}) for s in range(3)]
    uri = report_store.make_store(tmp_path, runs, artifacts=False)
    out = tmp_path / "r"
    report.build_report(uri, report_store.EXPERIMENT, out, bootstrap=0)
    md = (out / "report.md").read_text()
    assert "The seed paper's results beside ours" in md
    line = next(x for x in md.splitlines() if x.startswith("| paper_final"))
    assert "1454" in line and "0.65" in line and "| 3 |" in line


@pytest.mark.slow
def test_thousand_runs(tmp_path):
    import time

    uri = report_store.make_store(tmp_path, report_store.many(1000), artifacts=False)
    out = tmp_path / "r"
    t0 = time.perf_counter()
    report.build_report(uri, report_store.EXPERIMENT, out)
    elapsed = time.perf_counter() - t0
    print(f"report on 1000 runs: {elapsed:.1f} s")  # the benchmark reports it; no wall-clock assert
    md = (out / "report.md").read_text()
    assert len(md.splitlines()) <= report.MD_MAX_LINES
    assert "runs.csv" in md
    assert len(_read(out / "runs.csv")) == 1000
    html = (out / "report.html").read_text()
    assert html.count("<tr>") >= 1000


@pytest.mark.slow
def test_verify_says_a_real_sweep_is_identical(tmp_path, monkeypatch):
    root = str(Path(__file__).resolve().parent.parent)  # this checkout, not an installed one
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")])))
    s = Store(tmp_path)
    p = s.synthesize("seed=0,1", "iterations=200", multirun=True)
    assert p.returncode == 0, p.stderr
    out = tmp_path / "rep"
    p = s.run("pipelines.report", f"mlflow.tracking_uri={s.uri}", f"report.out={out}", "report.verify=2",
              "report.render=off", f"hydra.run.dir={tmp_path / 'rr'}")
    assert p.returncode == 0, p.stderr
    rows = _read(out / "verify.csv")
    assert [r["identical"] for r in rows] == ["True", "True"]
    assert all(float(r["seconds"]) > 0 for r in rows)
    md = (out / "report.md").read_text()
    assert "Reproducible: 2 of 2" in "\n".join(md.splitlines()[:4])
    assert "Reproducible: 2 of 2" in (out / "report.html").read_text()


def test_compared_surfaces_share_colour_and_z_scale():
    rng = np.random.default_rng(0)
    a, b = rng.normal(0, 0.1, (16, 16)), rng.normal(0, 2.0, (16, 16))
    fig = plotting.plot_heightfield_3d(a, reference=b)
    axes3d = [ax for ax in fig.axes if ax.name == "3d"]
    assert len(axes3d) == 2 and axes3d[0].get_zlim() == axes3d[1].get_zlim()
    assert axes3d[0].get_zlim()[1] >= b.max() - 1e-12
    assert len(fig.axes) == 3  # one colour bar
    fig = plotting.plot_grid_3d([(a, "a"), (b, "b"), (a, "c")])
    axes3d = [ax for ax in fig.axes if ax.name == "3d"]
    assert len({ax.get_zlim() for ax in axes3d}) == 1
    plotting.plt.close("all")


def test_relief_is_true_aspect_or_a_stated_exaggeration():
    assert plotting._nice_exaggeration(64.0, 32.0) == 1.0
    assert plotting._nice_exaggeration(64.0, 1.0) == 20.0  # 0.2 * 64 / 1 = 12.8 -> 20
    fig = plotting.plot_heightfield_3d(np.random.default_rng(1).normal(0, 0.01, (32, 32)))
    assert any("vertical exaggeration x" in t.get_text() for t in fig.texts)
    plotting.plt.close("all")


def test_ndf_figure_has_a_residual_panel_and_a_caption_for_heavy_tails():
    import ndf2hf

    rng = np.random.default_rng(2)
    t = ndf2hf.measure_ndf(rng.normal(0, 3.0, (16, 16)), theta_bins=9)  # steep: area beyond 60 deg
    m = ndf2hf.measure_ndf(rng.normal(0, 0.3, (16, 16)), theta_bins=9)
    fig = plotting.plot_ndf(t, m, mse=1.0, caption="auto")
    assert len(fig.axes) == 2 and "target" in fig.axes[1].get_ylabel()
    assert any("cliffs" in x.get_text() for x in fig.texts)
    fig2 = plotting.plot_ndf(m, m, caption="auto")
    assert not any("cliffs" in x.get_text() for x in fig2.texts)
    png = plotting.to_png_bytes(fig)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    plotting.plt.close("all")


def test_many_sets_keep_report_md_short(tmp_path):
    runs = []
    for k in range(40):  # 40 sets of 2 runs: alpha differs, so nothing is comparable across them
        for seed in range(2):
            c = {**report_store._common("beckmann", 8, seed), "target.alpha": f"0.{k + 10}"}
            runs.append(("basic", {**c, **report_store._anneal("basic", 0.1 * (1 + seed % 2))}))
    uri = report_store.make_store(tmp_path, runs, artifacts=False)
    out = tmp_path / "r"
    report.build_report(uri, report_store.EXPERIMENT, out, bootstrap=0)
    md = (out / "report.md").read_text()
    assert len(md.splitlines()) <= report.MD_MAX_LINES
    assert "runs.csv" in md and "left out here" in md
    assert len({r["set"] for r in _read(out / "runs.csv")}) == 40
    html = (out / "report.html").read_text()
    assert html.count("<h2 id=\"set-") == 40


def test_verdict_names_environment_differences():
    from pipelines import report_verify as rv

    a = '{"python": "3.11.2", "cpu": "x", "packages": {"numpy": "2.1"}}'
    b = '{"python": "3.11.2", "cpu": "y", "packages": {"numpy": "2.2"}}'
    assert rv.env_diff(a, b) == {"cpu": ("x", "y"), "packages.numpy": ("2.1", "2.2")}
    assert rv.env_diff(a, None) == {} and rv.env_diff(a, a) == {}
    checks = [rv.Check("r1", True, 1.0, "", rv.env_diff(a, b)), rv.Check("r2", True, 1.0)]
    v = rv.verdict(checks, 2)
    assert v["status"] == "ok" and "2 of 2" in v["text"] and "environment" in v["text"] and "cpu" in v["text"]
    v = rv.verdict([rv.Check("r1", False, 1.0, "differs")], 1)
    assert v["status"] == "fail" and v["text"].startswith("NOT reproducible")
    argv = rv.rerun_argv("python -m pipelines.synthesize seed=1 'mlflow.tracking_uri=sqlite\\\\:////a/b.db' "
                         "progress=False", Path("/scratch"))
    assert argv[0] == sys.executable and "seed=1" in argv
    assert [a for a in argv if a.startswith("mlflow.tracking_uri=")] == ["mlflow.tracking_uri=sqlite:////scratch/x.db"]
    assert "hydra.run.dir=/scratch/run" in argv
