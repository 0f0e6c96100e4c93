"""Every solver side by side on analytic targets at 64..1024 points per side, as a Markdown table.

    python benchmarks/bench_solvers.py [--sizes 64 256 512 1024] [--moves 5000000]

Targets: isotropic GGX alpha 0.5 (loss on 9 theta bins) and anisotropic Beckmann (0.2, 0.5)
(loss on 9 x 8 theta x phi bins, so the anisotropy counts). Periodic heightfields, dx = 1.
Annealers start flat and make ``--moves`` moves (geometric schedule from T0 = 0.01, cooling by 1e4,
step 0.05); ``projection`` iterates to a stall; ``hybrid`` adds a guarded greedy polish of up to
``--moves`` moves. Metrics (ndf2hf.metrics.evaluate): binned MSE (contract units), held-out
relative error at 4x finer bins (sum of squared differences over the sum of squared target values)
and the theta 1-Wasserstein distance in degrees. Runs are sequential, one process.
"""

from __future__ import annotations

import argparse
import time

from ndf2hf import synthesize
from ndf2hf.metrics import evaluate
from ndf2hf.ndf import uniform_edges
from ndf2hf.schedules import Geometric
from ndf2hf.targets import BeckmannTarget, GGXTarget

TARGETS = {
    "GGX 0.5": (GGXTarget(0.5), 1),
    "Beckmann (0.2, 0.5)": (BeckmannTarget(0.2, alpha_y=0.5), 8),
}


def run(name, n, strategy, moves):
    tgt, pb = TARGETS[name]
    te, pe = uniform_edges(9, pb)
    kw = dict(resolution=n, boundary="periodic", theta_bins=9, phi_bins=pb, rng=0)
    if strategy in ("basic", "theta", "phi"):
        kw.update(iterations=moves, step_size=0.05, schedule=Geometric(0.01, (1e-4) ** (1.0 / moves)))
    elif strategy == "projection":
        kw.update(projection_iters=60)
    else:
        kw.update(iterations=moves, projection_iters=60)
    t0 = time.perf_counter()
    r = synthesize(tgt, strategy=strategy, **kw)
    wall = time.perf_counter() - t0
    ev = evaluate(r.heightfield, tgt, theta_edges=te, phi_edges=pe, boundary="periodic")
    return wall, r, ev


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 256, 512, 1024])
    ap.add_argument("--moves", type=int, default=5_000_000)
    ap.add_argument("--strategies", nargs="+", default=["basic", "theta", "phi", "projection", "hybrid"])
    args = ap.parse_args()
    print("| target | size | strategy | wall (s) | iterations | binned MSE | held-out rel. error | W1 theta (deg) |")
    print("|---|---:|---|---:|---:|---:|---:|---:|")
    for name in TARGETS:
        for n in args.sizes:
            for s in args.strategies:
                wall, r, ev = run(name, n, s, args.moves)
                print(f"| {name} | {n} | {s} | {wall:.2f} | {r.n_iters:,} | {ev['mse']:.3g} | "
                      f"{ev['heldout_rel_error']:.3g} | {ev['wasserstein_theta_deg']:.3g} |", flush=True)


if __name__ == "__main__":
    main()
