"""Annealer throughput and the paper's final experiment, printed as Markdown tables.

    python benchmarks/bench_anneal.py [--quick]

Iterations per second for each strategy at 8x8, 64x64 and 256x256, for a 1-D (9 theta bins) and a
2-D (18 x 36 bins) NDF, on one core (one process, one thread). The target is the NDF of a Gaussian
random surface (alpha 0.5) at the same resolution; the walk runs at a constant temperature of 1% of
the initial MSE, so moves are accepted at a realistic rate (shown). Then the paper's final
experiment (phi, 8x8, 5000 iterations, T0 1500, gamma 0.999, step 0.1) beside the paper's figures.
"""

from __future__ import annotations

import argparse
import platform
import time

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


def rate(strategy, n, bins, seconds):
    tgt = _HF(gaussian_surface(n))
    probe = Annealer(tgt, np.zeros((n, n)), strategy=strategy, theta_bins=bins[0], phi_bins=bins[1],
                     iterations=1, seed=kernel_seed(np.random.default_rng(0)))
    t_const = 0.01 * probe.current_loss
    ann = Annealer(tgt, np.zeros((n, n)), strategy=strategy, step_size=0.5 if n == 8 else 0.2,
                   schedule=Constant(t_const), theta_bins=bins[0], phi_bins=bins[1],
                   iterations=10**9, seed=kernel_seed(np.random.default_rng(1)))
    ann.run(20000, 20000)  # warm up (and compile)
    steps, t0 = 0, time.perf_counter()
    chunk = 200_000
    while time.perf_counter() - t0 < seconds:
        ann.run(chunk, chunk)
        steps += chunk
    dt = time.perf_counter() - t0
    acc = ann.state.cnt[1] / ann.iteration
    return steps / dt, acc


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter timings")
    ap.add_argument("--seconds", type=float, default=None)
    args = ap.parse_args()
    seconds = args.seconds or (0.3 if args.quick else 1.5)
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, one core\n")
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
