"""The report's section on runs against measured surfaces: two real runs (projection on di-3.di,
spectral on sur-2.sur, which has missing points) from the shared instrument files; the section
and measured.csv exist only with measured runs, the areal parameters in measured.csv are the core
function's on the downloaded arrays, the figures are embedded, report.md keeps its budget."""

from __future__ import annotations

import base64
import csv
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import report_store  # noqa: E402
from pipeline_support import TOPOGRAPHY_DIR, Store  # noqa: E402

from pipelines import report, report_measured  # noqa: E402

pytest.importorskip("SurfaceTopography")

RUNS = (("di-3.di", "projection"), ("sur-2.sur", "spectral"))
SECTION = "Measured surfaces"


def _read(path: Path) -> list[dict]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    for name, _ in RUNS:
        if not (TOPOGRAPHY_DIR / name).exists():
            pytest.skip(f"shared topography {name} not available")
    store = Store(tmp_path_factory.mktemp("measured"))
    for name, strategy in RUNS:
        p = store.synthesize("target=measured", f"target.path={TOPOGRAPHY_DIR / name}", f"strategy={strategy}",
                             "resolution=32", "boundary=periodic", "ndf.theta_max=30", "analysis.render=off",
                             "analysis.masking=false")
        assert p.returncode == 0, p.stderr[-2000:]
    out = store.tmp / "report"
    files, runs = report.build_report(store.uri, "ndf2hf", out, bootstrap=0, render_mode="off")
    return {"store": store, "out": out, "files": files, "runs": runs, "rows": _read(out / "measured.csv")}


@pytest.mark.slow  # two real synthesis runs (subprocesses)
def test_section_and_csv_with_measured_runs(measured):
    out, rows = measured["out"], measured["rows"]
    assert out / "measured.csv" in measured["files"]
    assert [(r["file"], r["strategy"]) for r in rows] == list(RUNS)
    assert list(rows[0]) == report_measured.CSV_COLUMNS
    assert {r["unit"] for r in rows} == {"nm", "mm"}
    by_id = {r.run_id: r for r in measured["runs"]}
    for row in rows:
        run = by_id[row["run_id"]]
        for m in report_measured.METRICS:
            want = run.metric(m)
            assert (row[m] == "") if math.isnan(want) else float(row[m]) == pytest.approx(want, rel=1e-12)
    html = (out / "report.html").read_text(encoding="utf-8")
    md = (out / "report.md").read_text(encoding="utf-8")
    for doc in (html, md):
        assert SECTION in doc
        for row in rows:
            assert row["run_id"] in doc
        for p in ("Sq", "Ssk", "Sku", "Sdq", "Sdr", "Sal", "Str"):
            assert p in doc


@pytest.mark.slow  # two real synthesis runs (subprocesses)
def test_areal_parameters_equal_the_core_on_the_downloaded_arrays(measured, tmp_path):
    from ndf2hf.statistics import areal_parameters

    client = measured["store"].client()
    for row in measured["rows"]:
        run = client.get_run(row["run_id"])
        dx, dy = float(run.data.params["dx"]), float(run.data.params["dy"])
        d = tmp_path / row["run_id"]
        d.mkdir()
        tile = np.load(client.download_artifacts(row["run_id"], "heightfield.npy", str(d)))
        meas = np.load(client.download_artifacts(row["run_id"], "target_heightfield.npy", str(d)))
        if row["file"] == "sur-2.sur":
            assert np.isnan(meas).any()  # the missing points came through
        want = {"measurement": areal_parameters(meas, dx=dx, dy=dy, periodic=False),
                "tile": areal_parameters(tile, dx=dx, dy=dy, periodic=run.data.params["boundary"] == "periodic")}
        for side, params in want.items():
            for p, _ in report_measured.PARAMETERS:
                got = row[f"{side}_{p}"]
                if not math.isfinite(params[p]):
                    assert got == ""
                else:
                    assert float(got) == params[p], (side, p)  # repr round-trips exactly


@pytest.mark.slow  # two real synthesis runs (subprocesses)
def test_figures_are_embedded(measured):
    out = measured["out"]
    html = (out / "report.html").read_text(encoding="utf-8")
    md = (out / "report.md").read_text(encoding="utf-8")
    names = sorted(p.name for p in out.glob("measured_*.png"))
    assert names == [f"measured_{i + 1:02d}.png" for i in range(len(RUNS))]
    for name in names:
        png = (out / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        assert base64.b64encode(png).decode("ascii") in html
        assert f"]({name})" in md
        assert out / name in measured["files"]
    assert len(md.splitlines()) <= report.MD_MAX_LINES


def test_no_section_without_measured_runs(tmp_path):
    uri = report_store.make_store(tmp_path, report_store.designs(1)[:3])
    out = tmp_path / "r"
    files, _ = report.build_report(uri, report_store.EXPERIMENT, out, bootstrap=0, render_mode="off")
    assert not (out / "measured.csv").exists() and out / "measured.csv" not in files
    assert not list(out.glob("measured_*.png"))
    for name in ("report.html", "report.md"):
        assert SECTION not in (out / name).read_text(encoding="utf-8")


def _fake_measured_runs(uri: str, source: Path, pairs) -> None:
    """Measured runs made through MlflowClient, their artifacts those of a real run (``source``)."""
    from mlflow import MlflowClient
    from mlflow.entities import Metric, Param

    c = MlflowClient(tracking_uri=uri)
    exp_id = c.get_experiment_by_name(report_store.EXPERIMENT).experiment_id
    for k, (path, strategy) in enumerate(pairs):
        params = {"target.name": "measured", "target.path": path, "target.detrend": "plane", "resolution": "32",
                  "boundary": "periodic", "dx": "39.0625", "dy": "39.0625", "ndf.theta_bins": "9",
                  "ndf.phi_bins": "1", "strategy.name": strategy, "seed": "0"}
        run = c.create_run(exp_id, tags={"strategy": strategy, "target": "measured", "ndf2hf.kind": "synthesize",
                                         "unit": "nm"})
        metrics = {"best_mse": 0.1 + k, "heldout_rel_error": 0.01, "psd_log_rmse": 0.2,
                   "autocorrelation_length": 200.0, "target_autocorrelation_length": 800.0}
        c.log_batch(run.info.run_id, metrics=[Metric(m, v, 0, 0) for m, v in metrics.items()],
                    params=[Param(a, b) for a, b in params.items()])
        for name in report_measured.ARTIFACTS:
            c.log_artifact(run.info.run_id, str(source / name))
        c.set_terminated(run.info.run_id, "FINISHED")


@pytest.mark.slow  # two real synthesis runs (subprocesses)
def test_many_sets_and_measured_runs_keep_report_md_short(measured, tmp_path):
    runs = []
    for k in range(40):  # 40 sets of 2 runs, as test_report's budget test
        for seed in range(2):
            c = {**report_store._common("beckmann", 8, seed), "target.alpha": f"0.{k + 10}"}
            runs.append(("basic", {**c, **report_store._anneal("basic", 0.1 * (1 + seed % 2))}))
    uri = report_store.make_store(tmp_path, runs, artifacts=False)
    src = tmp_path / "src"
    src.mkdir()
    client = measured["store"].client()
    rid = measured["rows"][0]["run_id"]  # di-3.di
    for name in report_measured.ARTIFACTS:
        client.download_artifacts(rid, name, str(src))
    pairs = [(f"/data/file{i}.di", s) for i in range(3) for s in ("projection", "spectral")]
    _fake_measured_runs(uri, src, pairs)
    out = tmp_path / "r"
    report.build_report(uri, report_store.EXPERIMENT, out, bootstrap=0, render_mode="off")
    md = (out / "report.md").read_text(encoding="utf-8")
    assert len(md.splitlines()) <= report.MD_MAX_LINES
    assert SECTION in md and "(truncated" not in md
    n = report_measured.MAX_RUNS
    assert len(_read(out / "measured.csv")) == n
    assert f"{len(pairs) - n} more (file, strategy) pairs" in md
    assert all(f"](measured_{i + 1:02d}.png)" in md for i in range(n))
