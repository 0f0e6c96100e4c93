"""A synthesis run's whole life in a sqlite store, through the run recorder: the write-ahead
journal (pipelines.sqlite_journal, what new stores get) against sqlite's rollback journal (what
MLflow makes), and the job's Hydra files copied into the run's folder against ``log_artifact``
per file, alternately in one process.

    python benchmarks/bench_store.py [--runs 20]

A run here: ``RunRecorder.start`` (the tags and ~60 params of a job), one ``RunRecorder.log``
(612 curve points, 12 metrics, 2 tags), the three Hydra files (``config.yaml``, ``hydra.yaml``,
``overrides.yaml``) and the end (FINISHED). Prints milliseconds per run (minimum, median) for each
journal, and for the Hydra files alone by each path.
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
    ap.add_argument("--runs", type=int, default=20)
    a = ap.parse_args()

    import numpy as np

    from pipelines import sqlite_journal, tracking
    from pipelines.recorder import RunRecorder

    from ndf2hf.result import History

    history = History(iteration=np.arange(0, 5000, 25), mse=np.linspace(1, 0, 200), best_mse=np.linspace(1, 0, 200),
                      temperature=np.linspace(1, 0, 200), acceptance_rate=np.full(200, 0.4))
    metrics = {f"summary_{j}": 1.0 for j in range(12)}
    params = {f"group.key_{i}": str(i) for i in range(60)}
    tags = {f"tag_{i}": "x" * 20 for i in range(12)}
    with tempfile.TemporaryDirectory(prefix="ndf2hf-store-") as d:
        d = Path(d)
        hydra = d / ".hydra"
        hydra.mkdir()
        for name, size in (("config.yaml", 2_000), ("hydra.yaml", 6_000), ("overrides.yaml", 60)):
            (hydra / name).write_text("x" * size + "\n")
        stores = {}
        for journal in ("rollback", "WAL"):
            db = d / journal / "store.db"
            real = sqlite_journal.new_store
            sqlite_journal.new_store = real if journal == "WAL" else (lambda db: False)
            try:
                uri = f"sqlite:///{db}"
                stores[journal] = (uri, tracking.ensure_store(uri, "bench"), tracking.client(uri))
            finally:
                sqlite_journal.new_store = real
            assert sqlite_journal.journal_mode(db) == ("wal" if journal == "WAL" else "delete")
        runs: dict[str, list[float]] = {k: [] for k in stores}
        files: dict[str, list[float]] = {"copied in": [], "log_artifact": []}
        for r in range(2 * a.runs):
            journal = ("rollback", "WAL")[r % 2]
            uri, exp, c = stores[journal]
            t = time.perf_counter()
            rec = RunRecorder.start(uri, exp, run_name=f"r{r}", tags=tags, params=params, local_dir=d / "out" / str(r),
                                    client=c)
            with rec:
                rec.log(metrics=metrics, tags={"stop_status": "max_iterations", "stop_message": "done"},
                        history=history, keys=("mse", "temperature", "acceptance_rate"))
                t1 = time.perf_counter()
                if r % 4 < 2:
                    rec.log_files(sorted(hydra.iterdir()), artifact_path="hydra")
                    files["copied in"].append(time.perf_counter() - t1)
                else:
                    for p in sorted(hydra.iterdir()):
                        c.log_artifact(rec.run_id, str(p), artifact_path="hydra")
                    files["log_artifact"].append(time.perf_counter() - t1)
            runs[journal].append(time.perf_counter() - t)
    print(f"| a run's life in the recorder ({a.runs} runs each) | min (ms) | median (ms) |")
    print("|---|---:|---:|")
    for k, ts in runs.items():
        print(f"| {k} journal | {1e3 * min(ts):.1f} | {1e3 * statistics.median(ts):.1f} |")
    for k, ts in files.items():
        print(f"| the 3 Hydra files, {k} | {1e3 * min(ts):.1f} | {1e3 * statistics.median(ts):.1f} |")
    print(f"\nrollback / WAL, medians: {statistics.median(runs['rollback']) / statistics.median(runs['WAL']):.2f}x; "
          f"log_artifact / copy: {statistics.median(files['log_artifact']) / statistics.median(files['copied in']):.1f}x")


if __name__ == "__main__":
    main()
