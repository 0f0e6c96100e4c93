"""A run's curves sent to a sqlite store: the bulk insert (pipelines.sql_metrics) against MLflow's
log_batch, alternately in one process, on one store.

    python benchmarks/bench_curves.py [--runs 10] [--points 200]

Each run gets what a synthesis job sends in its one ``RunRecorder.log``: three curves of
``--points`` points (mse, temperature, acceptance_rate), 12 summary metrics and 6 tags, through
``tracking.log_items``. Prints the milliseconds per run (minimum and median) of both paths and
their ratio; the stored rows are the same (``tests/test_sql_metrics.py``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--points", type=int, default=200)
    a = ap.parse_args()

    from mlflow.entities import Metric

    from pipelines import sql_metrics, tracking

    bulk = sql_metrics.insert_metrics
    with tempfile.TemporaryDirectory(prefix="ndf2hf-curves-") as d:
        c = tracking.client(f"sqlite:///{d}/store.db")
        exp = c.create_experiment("curves", artifact_location=Path(d, "art").as_uri())
        tags = tracking.tag_items({f"t{i}": "x" for i in range(6)})
        times: dict[str, list[float]] = {"bulk insert": [], "log_batch": []}
        for r in range(2 * a.runs):
            path = "bulk insert" if r % 2 == 0 else "log_batch"
            sql_metrics.insert_metrics = bulk if path == "bulk insert" else (lambda *args: False)
            ts = int(time.time() * 1000)
            items = [Metric(k, 0.5 * i, ts + i, 25 * i) for k in ("mse", "temperature", "acceptance_rate")
                     for i in range(a.points)] + [Metric(f"summary_{j}", 1.0, ts, 0) for j in range(12)]
            run_id = c.create_run(exp).info.run_id
            t = time.perf_counter()
            tracking.log_items(c, run_id, metrics=items, tags=tags)
            times[path].append(time.perf_counter() - t)
        sql_metrics.insert_metrics = bulk
    n = 3 * a.points + 12
    print(f"| path ({n} metrics and 6 tags per run, {a.runs} runs each) | min (ms) | median (ms) |")
    print("|---|---:|---:|")
    for path, ts in times.items():
        print(f"| {path} | {1e3 * min(ts):.1f} | {1e3 * statistics.median(ts):.1f} |")
    print(f"\nlog_batch / bulk insert, medians: {statistics.median(times['log_batch']) / statistics.median(times['bulk insert']):.2f}x")


if __name__ == "__main__":
    main()
