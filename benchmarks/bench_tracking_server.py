"""Write rate of an MLflow tracking server under N concurrent writers, each recording runs shaped like
one synthesis job's (params, a 3 x 200-point curve in one batch, summary metrics, tags, artifacts).

    python benchmarks/bench_tracking_server.py http://127.0.0.1:PORT [writers=16] [runs_per_writer=8]

Prints one JSON line: runs/s, metric points/s, requests/s and the per-run request count. Writer
processes are forked after ``import mlflow`` and released together by a barrier.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
os.environ["NO_PROXY"] = os.environ["no_proxy"] = "127.0.0.1,localhost"

from pipelines import tracking  # noqa: E402

tracking._mlflow()

N_PARAMS = 60          # a synthesis run logs about this many params
CURVE_POINTS = 200     # per curve (tracking.MAX_CURVE_POINTS), three curves
N_SUMMARY = 20
ARTIFACT_BYTES = (4096, 2048, 2048, 30000, 30000, 60000, 60000, 1000, 8000)  # ~ the 9 contract artifacts


def one_run(c, exp_id, k, i, folder):
    import numpy as np

    run_id = tracking.start_run(c, exp_id, run_name=f"bench {k}.{i}", tags={tracking.KIND_TAG: "synthesize"},
                                params={f"p{j}": str(j) for j in range(N_PARAMS)})
    hist = type("H", (), {})()
    hist.iteration = np.arange(CURVE_POINTS)
    hist.mse = hist.temperature = hist.acceptance_rate = np.linspace(1, 0, CURVE_POINTS)
    tracking.log_curves(c, run_id, hist, wall_time_s=1.0)
    tracking.log_metrics(c, run_id, {f"m{j}": j for j in range(N_SUMMARY)})
    tracking.set_tags(c, run_id, {"stop_status": "max_iterations"})
    for j, n in enumerate(ARTIFACT_BYTES):
        p = Path(folder) / f"a{j}.bin"
        p.write_bytes(os.urandom(n))
        c.log_artifact(run_id, str(p))
    tracking.end_run(c, run_id, "FINISHED")
    # 1 create + 1 params + 1 get (start) + 1 curve batch + 1 summary + 1 tags + artifacts + 1 end
    return 6 + len(ARTIFACT_BYTES) + 1


def writer(uri, exp_id, k, runs, barrier, out):
    c = tracking.client(uri)
    with tempfile.TemporaryDirectory() as d:
        barrier.wait(timeout=300)
        reqs = sum(one_run(c, exp_id, k, i, d) for i in range(runs))
    out.put(reqs)


def main():
    uri = sys.argv[1]
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 16
    runs = int(sys.argv[3]) if len(sys.argv) > 3 else 8
    exp_id = tracking.ensure_store(uri, f"bench-{int(time.time())}")
    ctx = mp.get_context("fork")
    barrier, out = ctx.Barrier(n + 1), ctx.Queue()
    procs = [ctx.Process(target=writer, args=(uri, exp_id, k, runs, barrier, out)) for k in range(n)]
    for p in procs:
        p.start()
    barrier.wait(timeout=300)
    t0 = time.monotonic()
    reqs = sum(out.get(timeout=1800) for _ in procs)
    dt = time.monotonic() - t0
    for p in procs:
        p.join()
    total = n * runs
    points = total * (3 * CURVE_POINTS + N_SUMMARY)
    print(json.dumps({"writers": n, "runs": total, "seconds": round(dt, 2), "runs_per_s": round(total / dt, 2),
                      "metric_points_per_s": round(points / dt), "requests_per_s": round(reqs / dt, 1),
                      "requests_per_run": reqs // total, "artifact_bytes_per_run": sum(ARTIFACT_BYTES)}))


if __name__ == "__main__":
    main()
