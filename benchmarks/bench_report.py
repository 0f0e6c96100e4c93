"""How long the report takes on a large store: ``python benchmarks/bench_report.py [N] [KEEP_DIR]``.

Builds a synthetic store of N runs (default 1000; the mixed design of ``tests/report_store.py``:
two targets x two resolutions, basic / phi / projection, many seeds) through MlflowClient, then
times :func:`pipelines.report.build_report` on it and prints the time, the number of sets and
report.md's line count. The target: at most 60 s for 1000 runs, report.md at most 400 lines.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import report_store  # noqa: E402

from pipelines import report  # noqa: E402


def main(n: int = 1000, artifacts: bool = True, keep: str | None = None) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(keep) if keep else Path(tmp)
        t0 = time.perf_counter()
        uri = report_store.make_store(tmp / "store", report_store.many(n), artifacts=artifacts)
        print(f"store of {n} runs built in {time.perf_counter() - t0:.1f} s")
        t0 = time.perf_counter()
        files, runs = report.build_report(uri, report_store.EXPERIMENT, tmp / "out")
        elapsed = time.perf_counter() - t0
        md = (tmp / "out" / "report.md").read_text().splitlines()
        html = (tmp / "out" / "report.html").stat().st_size
        sets = len({r.set for r in runs})
        print(f"report on {len(runs)} runs in {sets} sets: {elapsed:.1f} s; report.md {len(md)} lines; "
              f"report.html {html / 1e6:.2f} MB; {len(files)} files")


if __name__ == "__main__":
    # python benchmarks/bench_report.py [N] [KEEP_DIR]: KEEP_DIR keeps the store and the report
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1000, keep=sys.argv[2] if len(sys.argv) > 2 else None)
