"""Measured targets: projection and spectral on the shared instrument files, as a Markdown table.

    python benchmarks/bench_measured.py [--dir ../shared/data/topography] [--resolution 256]
                                        [--iterations 60] [--quantile 0.99] [--phi-bins 1] [--native]
                                        [--files NAME ...] [--strategies projection spectral]

For every file: the measured target (plane detrended), loss on 9 theta bins over [0, theta_max]
with theta_max the ``--quantile`` of the measured facets' theta_m (rounded up to 0.1 degree), a
periodic ``--resolution`` square tile at the measurement's spacing, ``projection`` (iterations
without a stall stop) and ``spectral`` (same number of alternations). Columns: held-out relative
NDF error at 4x finer bins (ndf2hf.metrics.evaluate), psd_log_rmse (radially averaged PSD, log10,
over the common band; the measurement Tukey-windowed as the logged metric, which weighs it evenly as
its NDF does, and Hann-windowed as it was logged before), autocorrelation length of the tile (periodic) against the measurement's
(zero-padded, missing-point aware) as a relative error, and the solver's own seconds. Sequential,
one process.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import os
import time

from ndf2hf.metrics import evaluate
from ndf2hf.ndf import uniform_edges
from ndf2hf.projection import project
import numpy as np

from ndf2hf.spectral import spectral, spectrum_acl, target_psd
from ndf2hf.statistics import autocorrelation_length, detrend, psd_log_rmse
from ndf2hf.targets import MeasuredTarget
from pipelines.paths import topography_dir

FILES = ["di-3.di", "top-1.top", "sur-2.sur", "plu-1.plu"]
#: Ring counts for the PSD cross-check column (the worst of them): not the metric's 30.
CROSS_CHECK_RINGS = (17, 23, 45)


def run(target, strategy, n, iterations, te, pe):
    kw = dict(resolution=n, boundary="periodic", theta_edges=te, phi_edges=pe, rng=0)
    if strategy == "projection":
        r = project(target, projection_iters=iterations, rtol=0, patience=iterations + 1, **kw)
    else:
        r = spectral(target, alternations=iterations, **kw)
    h = r.heightfield
    ev = evaluate(h, target, theta_edges=te, phi_edges=pe, boundary="periodic", dx=target.dx, dy=target.dy)
    psd_t = psd_log_rmse(h, target.heightfield, target.dx, target.dy, periodic=True, target_periodic=False)
    # the same metric on ring sets the solver does not match (spectral's ring_match uses the 30 rings)
    psd_x = max(psd_log_rmse(h, target.heightfield, target.dx, target.dy, periodic=True, target_periodic=False,
                             n_rings=n) for n in CROSS_CHECK_RINGS)
    psd = psd_log_rmse(h, target.heightfield, target.dx, target.dy, periodic=True, target_periodic=False,
                       window="hann")
    la = autocorrelation_length(h, dx=target.dx, dy=target.dy, periodic=True)
    lt = autocorrelation_length(target.heightfield, dx=target.dx, dy=target.dy, periodic=False)
    return ev["heldout_rel_error"], psd, psd_t, psd_x, la / lt - 1.0, r.wall_time_s


def limits(target, n: int) -> str:
    """What an ``n x n`` periodic tile at the measurement's spacing can hold: the longest
    autocorrelation length of any such tile (all power at ``|k| = 1``), that of a tile with exactly
    the solver's (unscaled) target spectrum, and that of the measurement's own ``n x n`` crops
    (plane removed, zero-padded; half-overlapping, crops with missing points skipped), each as a
    relative error against the measurement's autocorrelation length."""
    lt = autocorrelation_length(target.heightfield, dx=target.dx, dy=target.dy, periodic=False)
    y, x = np.mgrid[0:n, 0:n]
    longest = autocorrelation_length(np.cos(2 * np.pi * x / n) + np.cos(2 * np.pi * y / n + 0.3), dx=target.dx,
                                     dy=target.dy, periodic=True)
    c, _ = target_psd(target, (n, n), dx=target.dx, dy=target.dy)
    own = spectrum_acl(c, target.dx, target.dy)
    ny, nx = target.shape
    crops = []
    for y0 in range(0, ny - n + 1, max(1, n // 2)):
        for x0 in range(0, nx - n + 1, max(1, n // 2)):
            tile = target.heightfield[y0:y0 + n, x0:x0 + n]
            if not np.isnan(tile).any():
                crops.append(autocorrelation_length(detrend(tile, "plane"), dx=target.dx, dy=target.dy,
                                                    periodic=False) / lt - 1.0)
    crop = (f"{np.median(crops):+.0%} ({min(crops):+.0%}..{max(crops):+.0%}, {len(crops)})" if crops and
            (ny, nx) != (n, n) else "(the file itself)")
    return (f"{lt / target.dx:.1f} | {longest / target.dx:.1f} ({longest / lt - 1:+.0%}) | "
            f"{own / lt - 1:+.1%} | {crop}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", default=str(topography_dir()))
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--iterations", type=int, default=60)
    ap.add_argument("--quantile", type=float, default=0.99)
    ap.add_argument("--phi-bins", type=int, default=1)
    ap.add_argument("--files", nargs="*", default=FILES, help="which of the shared files (default: all four)")
    ap.add_argument("--strategies", nargs="*", default=["projection", "spectral"],
                    choices=["projection", "spectral"])
    ap.add_argument("--limits", action="store_true",
                    help="print what a --resolution tile can hold (autocorrelation lengths) instead of solving")
    ap.add_argument("--native", action="store_true",
                    help="synthesize at each measurement's own size (ny, nx) instead of --resolution")
    a = ap.parse_args(argv)
    if a.limits:
        n = a.resolution
        print(f"autocorrelation length that a periodic {n} x {n} tile at the measurement's spacing can hold\n")
        print("| file | measurement ACL (cells) | longest in any tile (cells, error) | tile with the target spectrum "
              "(unscaled) | the measurement's own crops: median (range, n) |")
        print("|---|---|---|---|---|")
        for name in a.files:
            path = os.path.join(a.dir, name)
            if os.path.exists(path):
                print(f"| {name} | {limits(MeasuredTarget.from_file(path), n)} |", flush=True)
        return
    print(f"resolution {'native' if a.native else a.resolution} periodic, {a.iterations} iterations, 9 x {a.phi_bins} bins over "
          f"[0, theta_max], theta_max = {a.quantile} quantile of the measured theta_m\n")
    print("| file | size (nx x ny) -> tile | pixel | theta_max | strategy | NDF held-out | PSD log-RMSE (Hann) | "
          "PSD log-RMSE (Tukey, logged) | same, worst at 17/23/45 rings | ACF length error | seconds |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in a.files:
        path = os.path.join(a.dir, name)
        if not os.path.exists(path):
            continue
        t = MeasuredTarget.from_file(path)
        tmax = t.theta_quantile(a.quantile)
        te, pe = uniform_edges(9, a.phi_bins, theta_max=tmax)
        for strategy in a.strategies:
            res = t.shape if a.native else a.resolution
            held, psd, psd_t, psd_x, acf, sec = run(t, strategy, res, a.iterations, te, pe)
            out = f"{res[1]} x {res[0]}" if a.native else f"{res} x {res}"
            print(f"| {name} | {t.shape[1]} x {t.shape[0]} -> {out} | {t.dx:.4g} {t.unit} | {tmax:g} | {strategy} | "
                  f"{held:.2e} | {psd:.3f} | {psd_t:.3f} | {psd_x:.3f} | {acf:+.1%} | {sec:.1f} |", flush=True)


if __name__ == "__main__":
    main()
