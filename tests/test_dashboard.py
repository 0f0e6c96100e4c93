"""The MLflow dashboard in a real browser: ``mlflow server --workers 1`` on a free 127.0.0.1 port
against a small synthetic store (tests/report_store.py), driven by playwright through Debian's
headless Chromium (``/usr/bin/chromium``; playwright's own browser download is not used). It opens
the runs table, a run page and the compare view, checks that they show our runs, params and
metrics, and keeps a screenshot of each under the test's tmp dir (``screens/``).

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

import report_store  # noqa: E402
from server_support import HOST, free_port, stop, wait_until_up  # noqa: E402

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run"]

pytestmark = pytest.mark.slow


@pytest.fixture
def dashboard(tmp_path):
    if not Path(CHROMIUM).is_file():
        pytest.skip("Chromium is not installed (apt-get install chromium)")
    pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install playwright)")
    runs = [d for d in report_store.designs(1) if d[1]["target.name"] == "beckmann" and d[1]["resolution"] == "8"]
    uri = report_store.make_store(tmp_path / "store", runs)
    port = free_port()
    log = tmp_path / "server.log"
    env = {**os.environ, "MLFLOW_DISABLE_TELEMETRY": "true", "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    env["NO_PROXY"] = env["no_proxy"] = f"{HOST},localhost"
    cmd = [sys.executable, "-m", "mlflow", "server", "--host", HOST, "--port", str(port), "--workers", "1",
           "--backend-store-uri", uri]
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        url = f"http://{HOST}:{port}"
        wait_until_up(url, proc, log, 90)
        from mlflow import MlflowClient

        c = MlflowClient(tracking_uri=uri)
        exp = c.get_experiment_by_name(report_store.EXPERIMENT)
        yield url, exp.experiment_id, c.search_runs([exp.experiment_id]), tmp_path / "screens"
    finally:
        stop(proc)
    assert proc.poll() is not None


def test_runs_table_run_page_and_compare_view(dashboard):
    from playwright.sync_api import sync_playwright

    url, exp_id, runs, screens = dashboard
    screens.mkdir()
    ids = [r.info.run_id for r in runs]
    names = [r.info.run_name for r in runs]
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.set_default_timeout(60_000)
            # the runs table of the experiment
            page.goto(f"{url}/#/experiments/{exp_id}/runs")
            page.get_by_text(names[0], exact=True).first.wait_for()
            page.screenshot(path=str(screens / "runs_table.png"), full_page=True)
            body = page.inner_text("body")
            assert sum(n in body for n in names) >= min(3, len(names))
            # one run's page: its params and metrics
            page.goto(f"{url}/#/experiments/{exp_id}/runs/{ids[0]}")
            page.get_by_text("best_mse").first.wait_for()
            page.get_by_text(names[0]).first.wait_for()
            page.screenshot(path=str(screens / "run_page.png"), full_page=True)
            body = page.inner_text("body")
            assert ids[0] in body or names[0] in body
            # the compare view of two runs
            page.goto(f"{url}/#/compare-runs?runs={json.dumps(ids[:2])}&experiments={json.dumps([exp_id])}")
            page.get_by_text(names[1]).first.wait_for()
            page.screenshot(path=str(screens / "compare.png"), full_page=True)
            body = page.inner_text("body")
            assert names[0] in body and names[1] in body
        finally:
            browser.close()
    for name in ("runs_table.png", "run_page.png", "compare.png"):
        assert (screens / name).stat().st_size > 10_000
