"""Three rows of ``bench_pipeline.py`` for two checkouts, alternating, several rounds (a noisy
machine moves single runs of either by more than the change between them).

    git worktree add --detach /tmp/before f7035d7
    python benchmarks/ab_pipeline.py steady|single|large --before /tmp/before [--rounds 3]
    python benchmarks/ab_pipeline.py parallel-long --rounds 6      # this checkout alone

- ``steady``: one more 8x8 ``experiment=paper_final`` job in a sequential sweep (a sweep of 22
  jobs minus one of 2, divided by 20);
- ``single``: one 8x8 run on an existing store, whole process (compare it with the
  import-and-open floor of ``bench_pipeline.py``), and when its run started (the start-up);
- ``large``: the 1024^2 GGX 0.5 projection with the default analysis, whole process;
- ``parallel-long`` / ``parallel-short`` / ``parallel-fixed``: ``hydra/launcher=parallel``
  against serial, whole command, for 16 annealing jobs with a 1.5 s budget / 8 short
  ``paper_final`` jobs (the parallel rows of ``bench_pipeline.py``) / 16 annealing jobs of equal
  work (6M moves each, no budget: there the wall ratio is the throughput ratio). Each round
  prints both walls and their ratio, and both job phases (the first job's start to the last
  job's end, from the runs' own times: the sweep without the start-up both launchers share) and
  theirs, and for the time-budgeted jobs the moves per job and the ratio of moves per second
  (whole command; the honest speed-up where a budget, not a move count, ends each job); the two
  run in turn first, round by round. ``parallel-long`` and ``parallel-fixed`` also measure the
  machine's ceiling once a round (``bench_pipeline.two_solves``: two bare solves of the same
  kind at once against one, in moves), which the moves-per-second ratio is read against.

Prints each round (wall and CPU seconds, children included, and the load average) and the
medians per checkout. "after" is this checkout.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from bench_pipeline import LAST_CPU, PARALLEL_ROWS, ROOT, job_phase, synth, two_solves

#: Per parallel round, ``(serial, parallel)``, each ``(job phase in seconds, moves)`` (:func:`job_phase`).
PHASES: list[tuple[tuple[float, float], tuple[float, float]]] = []
LARGE = ("target=ggx", "target.alpha=0.5", "strategy=projection", "resolution=1024", "boundary=periodic")


def parallel_row(what: str) -> tuple:
    """``(overrides, budget, jobs)`` of ``parallel-long``, ``parallel-short`` or ``parallel-fixed``."""
    return PARALLEL_ROWS[what.split("-", 1)[1]]


def one(what: str, rnd: int, tmp: Path, root: Path) -> tuple[float, float]:
    if what == "steady":
        seeds = [",".join(str(1000 * rnd + base + i) for i in range(n)) for base, n in ((100, 2), (200, 22))]
        a = synth(tmp, "experiment=paper_final", f"seed={seeds[0]}", multirun=True, root=root), LAST_CPU[0]
        b = synth(tmp, "experiment=paper_final", f"seed={seeds[1]}", multirun=True, root=root), LAST_CPU[0]
        return (b[0] - a[0]) / 20, (b[1] - a[1]) / 20
    if what.startswith("parallel"):
        ov, budget, jobs = parallel_row(what)
        seeds = [f"seed={','.join(str(10000 * rnd + base + i) for i in range(jobs))}" for base in (1000, 5000)]
        runs = {"serial": lambda: synth(tmp, *ov, budget, seeds[0], multirun=True, root=root),
                "parallel": lambda: synth(tmp, *ov, budget, seeds[1], "hydra/launcher=parallel", multirun=True,
                                          root=root)}
        walls = {k: runs[k]() for k in (("serial", "parallel") if rnd % 2 == 0 else ("parallel", "serial"))}
        seed_lists = [s.split("=", 1)[1].split(",") for s in seeds]
        PHASES.append(tuple(job_phase(tmp, ss) for ss in seed_lists))  # (serial, parallel): (seconds, moves)
        return walls["serial"], walls["parallel"]  # in turn first (a drifting machine favours neither)
    if what == "single":
        t0 = time.time()
        wall = synth(tmp, "experiment=paper_final", f"seed={5000 + rnd}", root=root)
        return wall, LAST_CPU[0], run_started(tmp) - t0
    return synth(tmp, *LARGE, f"seed={rnd}", root=root), LAST_CPU[0]


def run_started(tmp: Path) -> float:
    """When the newest run of ``tmp``'s store started (epoch seconds; read with sqlite3, so this
    process imports no MLflow)."""
    import sqlite3

    with sqlite3.connect(tmp / "store.db") as db:
        (ms,) = db.execute("SELECT max(start_time) FROM runs").fetchone()
    return ms / 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=["steady", "single", "large", "parallel-long", "parallel-short", "parallel-fixed"])
    ap.add_argument("--before", type=Path, help="the other checkout (e.g. a git worktree); without it, this checkout alone")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    roots = {"after": ROOT} if a.before is None else {"before": a.before.resolve(), "after": ROOT}
    res: dict[str, list] = {k: [] for k in roots}
    phases: dict[str, list[float]] = {k: [] for k in roots}
    throughput: dict[str, list[float]] = {k: [] for k in roots}
    ceiling: list[float] = []
    with tempfile.TemporaryDirectory(prefix="ndf2hf-ab-") as d:
        tmps = {k: Path(d) / k for k in roots}
        for k, root in roots.items():
            tmps[k].mkdir()
            synth(tmps[k], "experiment=paper_final", "seed=0", root=root)  # the store exists, kernels cached
        for rnd in range(a.rounds):
            if a.what in ("parallel-long", "parallel-fixed"):
                ceiling += two_solves(1)
                print(f"{a.what} round {rnd}: ceiling, two bare solves against one {ceiling[-1]:.2f}x (moves)",
                      flush=True)
            for k, root in roots.items():
                res[k].append(one(a.what, rnd, tmps[k], root))
                if a.what.startswith("parallel"):
                    s, p = res[k][-1]
                    (js, ms), (jp, mp) = PHASES[-1]
                    phases[k].append(js / jp)
                    moves = ""
                    if a.what == "parallel-long" and ms and mp:  # time-budgeted jobs: what each sweep got done per second
                        throughput[k].append((mp / p) / (ms / s))
                        n = parallel_row(a.what)[2]
                        moves = f"; moves per job {ms / n / 1e6:.2f} M and {mp / n / 1e6:.2f} M, " \
                                f"moves per second {throughput[k][-1]:.2f}x"
                    print(f"{a.what} round {rnd} {k}: serial {s:.2f} s, parallel {p:.2f} s, {s / p:.2f}x; "
                          f"job phases {js:.2f} s and {jp:.2f} s, {js / jp:.2f}x{moves}; load {os.getloadavg()[0]:.2f}",
                          flush=True)
                    continue
                start = f", its run started {res[k][-1][2]:.3f} s in" if len(res[k][-1]) > 2 else ""
                print(f"{a.what} round {rnd} {k}: wall {res[k][-1][0]:.3f} s, CPU {res[k][-1][1]:.3f} s{start}, "
                      f"load {os.getloadavg()[0]:.2f}", flush=True)
    for k in roots:
        if a.what.startswith("parallel"):
            x = [r[0] / r[1] for r in res[k]]
            print(f"{a.what} {k}: parallel against serial median {statistics.median(x):.2f}x "
                  f"(min {min(x):.2f}, max {max(x):.2f}); job phases {statistics.median(phases[k]):.2f}x "
                  f"(min {min(phases[k]):.2f}, max {max(phases[k]):.2f})"
                  + (f"; moves per second {statistics.median(throughput[k]):.2f}x (min {min(throughput[k]):.2f}, "
                     f"max {max(throughput[k]):.2f})" if throughput[k] else "")
                  + (f"; ceiling (two bare solves against one) {statistics.median(ceiling):.2f}x "
                     f"(min {min(ceiling):.2f}, max {max(ceiling):.2f})" if ceiling else ""))
            continue
        w, c = [r[0] for r in res[k]], [r[1] for r in res[k]]
        st = [r[2] for r in res[k] if len(r) > 2]
        print(f"{a.what} {k}: wall median {statistics.median(w):.3f} s (min {min(w):.3f}, max {max(w):.3f}); "
              f"CPU median {statistics.median(c):.3f} s"
              + (f"; the run started {statistics.median(st):.3f} s in (min {min(st):.3f}, max {max(st):.3f})" if st else ""))


if __name__ == "__main__":
    main()
