"""Annealer throughput and the paper's final experiment, printed as Markdown tables.

    python benchmarks/bench_anneal.py [--quick] [--compare-only] [--repeats R] [--seconds S]

First the current kernel against the frozen kernel of 4ff2cc9 (before "Sweeps at the cost
floor"), interleaved on the 8x8 paper problem, as a ratio. Then iterations per second for each strategy at 8x8, 64x64 and 256x256, for a 1-D (9 theta bins) and a
2-D (18 x 36 bins) NDF, on one core (one process, one thread). The target is the NDF of a Gaussian
random surface (alpha 0.5) at the same resolution; the walk runs at a constant temperature of 1% of
the initial MSE, so moves are accepted at a realistic rate (shown). Then the paper's final
experiment (phi, 8x8, 5000 iterations, T0 1500, gamma 0.999, step 0.1) beside the paper's figures.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

# measure the checkout this file is in, not whichever ndf2hf the interpreter would import
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(1, str(Path(__file__).resolve().parent))

import numpy as np

from ndf2hf import anneal, measure_ndf
from ndf2hf.annealing import Annealer, kernel_seed
from ndf2hf.schedules import Constant, Geometric

PAPER_ITERS_PER_S = 1000 / 120.0  # "1000 iteration tests could sometimes take up to 2 minutes"


class _HF:
    def __init__(self, h):
        self.h = h

    def ndf(self, te, pe):
        return measure_ndf(self.h, theta_edges=te, phi_edges=pe)


def gaussian_surface(n, alpha=0.5, corr=3.0, seed=0):
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(n, n))
    k = np.fft.fftfreq(n)
    kk = k[:, None] ** 2 + k[None, :] ** 2
    h = np.real(np.fft.ifft2(np.fft.fft2(w) * np.exp(-kk * (np.pi * corr) ** 2)))
    s = np.std(np.diff(h, axis=1))
    return h * (alpha / np.sqrt(2) / s)


def _bench_annealer(strategy, n, bins):
    tgt = _HF(gaussian_surface(n))
    probe = Annealer(tgt, np.zeros((n, n)), strategy=strategy, theta_bins=bins[0], phi_bins=bins[1],
                     iterations=1, seed=kernel_seed(np.random.default_rng(0)))
    t_const = 0.01 * probe.current_loss
    return Annealer(tgt, np.zeros((n, n)), strategy=strategy, step_size=0.5 if n == 8 else 0.2,
                    schedule=Constant(t_const), theta_bins=bins[0], phi_bins=bins[1],
                    iterations=10**9, seed=kernel_seed(np.random.default_rng(1)))


BEFORE = "4ff2cc9"


def _kernels_before():
    """``ndf2hf/kernels.py`` as of :data:`BEFORE`, loaded from git into this process (the
    comparison needs the old kernel beside the new one, not a copy of it in the tree)."""
    import importlib.util
    import subprocess
    import sys
    import tempfile

    name = "ndf2hf._kernels_before"
    if name in sys.modules:
        return sys.modules[name]
    root = Path(__file__).resolve().parent.parent
    src = subprocess.check_output(["git", "-C", str(root), "show", f"{BEFORE}:ndf2hf/kernels.py"])
    path = Path(tempfile.gettempdir()) / f"ndf2hf_kernels_{BEFORE}.py"
    path.write_bytes(src)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _run_before(ann, n_steps, record_every):
    """``ann.run`` through the kernel as of commit 4ff2cc9 (read from git: :func:`_kernels_before`)."""
    kb = _kernels_before()
    STRATEGY_CODES, anneal_chunk = kb.STRATEGY_CODES, kb.anneal_chunk

    st = ann.state
    n_rec = n_steps // record_every + 2
    rec = [np.zeros(n_rec, dtype=np.int64)] + [np.zeros(n_rec) for _ in range(3)] + [np.zeros(n_rec, dtype=np.int64)]
    st.cnt[3] = 0
    anneal_chunk(
        st.h, ann.periodic, ann.dx, ann.theta_edges, ann.kphi_edges,
        st.tri_kbin, st.tri_area, ann.loss_group, st.L, ann.tl, ann.guide_group, st.G, ann.tg,
        ann.target.theta_bins, ann.n_sectors, ann.point_sector, ann.guide_tan2, ann.guide_is_loss,
        st.acc, st.cnt, ann.t2, ann.scale,
        STRATEGY_CODES[ann.strategy], ann.step_size, ann.schedule.code, ann.sched_p,
        ann.tolerance, int(n_steps), int(record_every),
        rec[0], rec[1], rec[2], rec[3], rec[4], st.best_h, st.journal, st.rng,
    )


def rate(strategy, n, bins, seconds, before=False, clock=time.perf_counter):
    """Moves per second (and acceptance) of the current kernel, or of the frozen one."""
    ann = _bench_annealer(strategy, n, bins)
    run = (lambda k: _run_before(ann, k, k)) if before else (lambda k: ann.run(k, k))
    run(20000)  # warm up (and compile)
    steps, t0 = 0, clock()
    chunk = 200_000
    while clock() - t0 < seconds:
        run(chunk)
        steps += chunk
    dt = clock() - t0
    acc = ann.state.cnt[1] / ann.iteration
    return steps / dt, acc


def compare(seconds, repeats):
    """Old (4ff2cc9) against current kernel, interleaved, best of ``repeats``, in CPU time of this
    (single-threaded) process: both see the same machine load, and CPU time does not count the
    time other processes hold the core, so the ratio holds on a shared machine."""
    print(f"Kernel before ({BEFORE}, read from git) and now, moves per CPU second, "
          f"best of {repeats} interleaved runs of {seconds:g} s:\n")
    print("| strategy | resolution | NDF bins | before (moves/s) | now (moves/s) | now / before |")
    print("|---|---|---|---:|---:|---:|")
    for bins in ((9, 1), (18, 36)):
        for strategy in ("basic", "theta", "phi"):
            old = new = 0.0
            for _ in range(repeats):
                old = max(old, rate(strategy, 8, bins, seconds, before=True, clock=time.process_time)[0])
                new = max(new, rate(strategy, 8, bins, seconds, clock=time.process_time)[0])
            print(f"| {strategy} | 8x8 | {bins[0]}x{bins[1]} | {old:,.0f} | {new:,.0f} | {new / old:.2f} |", flush=True)
    print()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter timings")
    ap.add_argument("--seconds", type=float, default=None)
    ap.add_argument("--compare-only", action="store_true",
                    help="only the before/now table on the 8x8 paper problem")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved repeats of the before/now table")
    args = ap.parse_args()
    seconds = args.seconds or (0.3 if args.quick else 1.5)
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, one core\n")
    compare(seconds, args.repeats)
    if args.compare_only:
        return
    print("| strategy | resolution | NDF bins | iterations/s | acceptance | x paper (8 it/s) |")
    print("|---|---|---|---:|---:|---:|")
    for bins in ((9, 1), (18, 36)):
        for n in (8, 64, 256):
            for strategy in ("basic", "theta", "phi"):
                r, acc = rate(strategy, n, bins, seconds)
                print(f"| {strategy} | {n}x{n} | {bins[0]}x{bins[1]} | {r:,.0f} | {acc:.2f} | {r / PAPER_ITERS_PER_S:,.0f} |",
                      flush=True)

    print("\nThe paper's final experiment (phi, 8x8 open, 9 theta bins, 5000 iterations, T0 1500, "
          "gamma 0.999, step 0.1), 5 seeds, target = NDF of a uniform random 8x8 heightfield:\n")
    print("| run | wall time (s) | initial MSE | best MSE | best / initial |")
    print("|---|---:|---:|---:|---:|")
    print("| paper (reported) | ~600 (5000 it at ~8 it/s) | 1454 | 0.65 | 4.5e-4 |")
    target_h = np.random.default_rng(2024).random((8, 8))
    for seed in range(5):
        r = anneal(_HF(target_h), strategy="phi", iterations=5000, step_size=0.1,
                   schedule=Geometric(1500.0, 0.999), rng=seed)
        print(f"| ndf2hf seed {seed} | {r.wall_time_s:.4f} | {r.initial_loss:.1f} | {r.loss:.3g} | {r.loss / r.initial_loss:.2e} |")

    print("\nPast the paper on its own problem: the same 8x8 targets, more moves, a temperature scaled to "
          "the moves (basic, T0 0.1 cooled geometrically to 1e-9, step 0.2), 10 random targets:\n")
    print("| moves | wall time per run (s, max) | best / initial (max) | best / initial (median) |")
    print("|---:|---:|---:|---:|")
    targets = [measure_ndf(np.random.default_rng(100 + s).random((8, 8))) for s in range(10)]
    for n in (5000, 100_000, 1_000_000):
        rs = [anneal(t, strategy="basic", iterations=n, step_size=0.2,
                     schedule=Geometric(0.1, (1e-9 / 0.1) ** (1.0 / n)), rng=i) for i, t in enumerate(targets)]
        ratios = [r.loss / r.initial_loss for r in rs]
        print(f"| {n:,} | {max(r.wall_time_s for r in rs):.3f} | {max(ratios):.2e} | {np.median(ratios):.2e} |")


if __name__ == "__main__":
    main()
