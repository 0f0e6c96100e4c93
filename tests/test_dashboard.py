"""The MLflow dashboard in a real browser, on a real sweep: ``python -m pipelines.synthesize -m
strategy=basic,projection seed=0,1`` (four cheap 8x8 jobs on the paper's target and their sweep
parent) into a scratch sqlite store, ``mlflow ui --workers 1`` on a free 127.0.0.1 port, driven by
playwright through Debian's headless Chromium (``/usr/bin/chromium``; playwright's own browser
download is not used).

It opens the runs table with the sweep parent expanded into its jobs, the table sorted by
``best_mse``, a projection run's page and its charts, an annealing run's page, and the compare
view, and checks what a reader relies on: the jobs' names carry the swept keys, the parent's
aggregates have their own names (so sorting by ``best_mse`` orders the jobs and leaves the parent
apart), and projection runs have no ``temperature`` / ``acceptance_rate`` (annealing runs do). The
screenshots are kept under the test's tmp dir (``screens/``).

Skipped only when Chromium or playwright is absent. The server runs in its own session and is
stopped by its own pid (its process group), whatever the outcome.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from pipeline_support import ROOT, Store  # noqa: E402
from server_support import HOST, free_port, stop, wait_until_up  # noqa: E402

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run"]
SWEEP = ("strategy=basic,projection", "seed=0,1", "iterations=300", "analysis.masking=false",
         "analysis.render=off", "analysis.mesh=none")
#: The runs table's name cells and its expand button (MLflow 3.18's run name cell renderer).
NAME_LINKS = '[col-id="attributes.`Run Name`"] a'
EXPAND = "button[data-component-id*='runnamecellrenderer']"
ASSISTANT_CLOSE = "button[data-component-id='mlflow.assistant.chat_panel.close']"
NAME_RESIZE = '.ag-header-cell[col-id="attributes.`Run Name`"] .ag-header-cell-resize'

pytestmark = pytest.mark.slow


@pytest.fixture
def dashboard(tmp_path, monkeypatch):
    if not Path(CHROMIUM).is_file():
        pytest.skip("Chromium is not installed (apt-get install chromium)")
    pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install playwright)")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    store = Store(tmp_path)
    p = store.synthesize(*SWEEP, multirun=True)
    assert p.returncode == 0, p.stderr[-3000:]
    port = free_port()
    log = tmp_path / "ui.log"
    env = {**store.env(), "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    env["NO_PROXY"] = env["no_proxy"] = f"{HOST},localhost"
    cmd = [sys.executable, "-m", "mlflow", "ui", "--host", HOST, "--port", str(port), "--workers", "1",
           "--backend-store-uri", store.uri]
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        url = f"http://{HOST}:{port}"
        wait_until_up(url, proc, log, 90)
        exp = store.client().get_experiment_by_name("ndf2hf")
        yield url, exp.experiment_id, store.runs(), tmp_path / "screens"
    finally:
        stop(proc)
    assert proc.poll() is not None


def _tidy_table(page) -> None:
    """For the screenshots only: close the assistant panel, fit the name column to the names."""
    if page.locator(ASSISTANT_CLOSE).count():
        page.locator(ASSISTANT_CLOSE).first.click()
    if page.locator(NAME_RESIZE).count():
        page.locator(NAME_RESIZE).first.dblclick()


def _lines(page) -> set[str]:
    return {x.strip() for x in page.inner_text("body").splitlines()}


def test_real_sweep_in_the_runs_table_run_pages_and_compare_view(dashboard):
    from playwright.sync_api import sync_playwright

    url, exp_id, runs, screens = dashboard
    screens.mkdir()
    parents = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "sweep"]
    jobs = [r for r in runs if r.data.tags.get("ndf2hf.kind") == "synthesize"]
    assert len(parents) == 1 and len(jobs) == 4
    parent = parents[0]
    assert all(r.data.tags.get("mlflow.parentRunId") == parent.info.run_id for r in jobs)
    # the jobs' names carry the keys the sweep varies: strategy and seed
    for r in jobs:
        name = r.info.run_name
        assert name.startswith(r.data.tags["strategy"] + " ") and f"seed={r.data.params['seed']}" in name, name
    names = {r.info.run_name for r in jobs}
    assert len(names) == 4  # no two jobs look alike
    by_strategy = {s: [r for r in jobs if r.data.tags["strategy"] == s] for s in ("basic", "projection")}
    proj, basic = by_strategy["projection"][0], by_strategy["basic"][0]
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1920, "height": 1000})
            page.set_default_timeout(60_000)
            # the runs table: the sweep is one row; expanded, it shows its four jobs
            page.goto(f"{url}/#/experiments/{exp_id}/runs")
            page.get_by_text(parent.info.run_name, exact=True).first.wait_for()
            assert page.locator(NAME_LINKS).all_inner_texts() == [parent.info.run_name]
            page.locator(EXPAND).first.click()
            for n in names:
                page.get_by_text(n, exact=True).first.wait_for()
            shown = page.locator(NAME_LINKS).all_inner_texts()
            assert shown[0] == parent.info.run_name and set(shown[1:]) == names
            _tidy_table(page)
            page.screenshot(path=str(screens / "runs_table_sweep_expanded.png"), full_page=True)
            # sorted by best_mse: the jobs in the order of their best_mse, the parent (whose
            # aggregate is sweep_best_mse) apart at the end, not among them
            # (a fresh page: the table keeps its expanded state and sort in the browser's storage)
            page.close()
            page = browser.new_context(viewport={"width": 1920, "height": 1000}).new_page()
            page.set_default_timeout(60_000)
            page.goto(f"{url}/#/experiments/{exp_id}/runs?orderByKey=metrics.%60best_mse%60&orderByAsc=true")
            page.get_by_text("Sort: best_mse").first.wait_for()
            page.wait_for_function(f"document.querySelectorAll({json.dumps(NAME_LINKS)}).length == 5")
            shown = page.locator(NAME_LINKS).all_inner_texts()
            best = {r.info.run_name: r.data.metrics["best_mse"] for r in jobs}
            assert set(shown[:4]) == names and shown[4] == parent.info.run_name, shown
            assert [best[n] for n in shown[:4]] == sorted(best.values()), shown
            _tidy_table(page)
            page.screenshot(path=str(screens / "runs_table_sorted_by_best_mse.png"), full_page=True)
            # the parent's page: its aggregates under their own names, no best_mse
            page.goto(f"{url}/#/experiments/{exp_id}/runs/{parent.info.run_id}")
            page.get_by_text("sweep_best_mse", exact=True).first.wait_for()
            lines = _lines(page)
            assert {"sweep_best_mse", "sweep_n_jobs", "sweep_n_failed"} <= lines and "best_mse" not in lines
            # a projection run's page and charts: no annealing curves
            page.goto(f"{url}/#/experiments/{exp_id}/runs/{proj.info.run_id}")
            page.get_by_text("best_mse", exact=True).first.wait_for()
            page.get_by_text(proj.info.run_name).first.wait_for()
            lines = _lines(page)
            assert "iterations_done" in lines and not lines & {"temperature", "acceptance_rate"}
            page.screenshot(path=str(screens / "run_page_projection.png"), full_page=True)
            page.set_viewport_size({"width": 1920, "height": 3000})  # every chart in view (they render lazily)
            page.goto(f"{url}/#/experiments/{exp_id}/runs/{proj.info.run_id}/model-metrics")
            page.get_by_text("initial_mse", exact=True).first.wait_for()
            page.get_by_text("wall_time_s", exact=True).first.wait_for()  # the last chart
            page.screenshot(path=str(screens / "run_charts_projection.png"), full_page=True)
            lines = _lines(page)
            assert "mse" in lines and not lines & {"temperature", "acceptance_rate"}, sorted(lines)
            # ... which an annealing run has, on the same pages
            page.goto(f"{url}/#/experiments/{exp_id}/runs/{basic.info.run_id}/model-metrics")
            page.get_by_text("temperature", exact=True).first.wait_for()
            page.screenshot(path=str(screens / "run_charts_basic.png"), full_page=True)
            assert {"mse", "temperature", "acceptance_rate"} <= _lines(page), sorted(_lines(page))
            # the compare view of an annealing and a projection job
            page.set_viewport_size({"width": 1920, "height": 1400})
            ids = [basic.info.run_id, proj.info.run_id]
            page.goto(f"{url}/#/compare-runs?runs={json.dumps(ids)}&experiments={json.dumps([exp_id])}")
            page.get_by_text(proj.info.run_name).first.wait_for()
            page.get_by_text("best_mse").first.wait_for()
            page.screenshot(path=str(screens / "compare.png"), full_page=True)
            body = page.inner_text("body")
            assert basic.info.run_name in body and proj.info.run_name in body
        finally:
            browser.close()
    for name in ("runs_table_sweep_expanded.png", "runs_table_sorted_by_best_mse.png", "run_page_projection.png",
                 "run_charts_projection.png", "run_charts_basic.png", "compare.png"):
        assert (screens / name).stat().st_size > 10_000
