"""Masking analysis of one run: the previous path against the new one, printed as a Markdown table.

    python benchmarks/bench_masking.py [--sizes 64 256 1024] [--old-commit 4ff2cc9]

Surfaces: ``ndf2hf.synthesize(GGXTarget(0.5), strategy="projection", resolution=N,
boundary="periodic", rng=0)``. The analysis is the pipeline's: masking curves on theta 0..85 step 5 x
phi (0, 45, 90) against Smith's G1, plus masking by facet orientation at
``[(t, p) for t in (60, 75, 85) for p in (0, 90)]``, rays seeded with ``rng=0``.

Rows per size:

- ``old``: :mod:`ndf2hf.masking` as of ``--old-commit`` (loaded from git in this process): the
  global-max kernel, curves and orientation cast separately (the 6 orientation directions twice),
  ``min(2 N^2, 2^18)`` rays (the pipeline's ``masking_samples``), a random subset beyond that;
- ``new, global kernel``: :func:`ndf2hf.masking.masking_analysis` with ``curves="raycast"`` and
  ``method="global"`` (the shared cast and default sampling, the previous kernel), isolating the
  kernel's share;
- ``new``: :func:`ndf2hf.masking.masking_analysis` with ``curves="raycast"`` (every curve
  direction cast, max-pyramid kernel);
- ``exact curves``: :func:`ndf2hf.masking.masking_analysis` with its defaults, as a run calls it
  without G2: the curves from the exact identity, only the 6 orientation directions cast.

``g1_sampling_rmse`` is the RMS over the directions cast of the ray-cast G1 minus the exact G1 of
the surface's own facets (``smith_g1_heightfield``): the curve directions in the first three rows,
the orientation directions in the last. Seconds are wall time after a warm-up (numba
compilation excluded), on however many cores the machine gives the kernel's threads.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

import ndf2hf
from ndf2hf.masking import masking_analysis
from ndf2hf.targets import GGXTarget

THETA = np.arange(0.0, 85.0 + 1e-9, 5.0)
PHI = (0.0, 45.0, 90.0)
ORIENT = [(t, p) for t in (60.0, 75.0, 85.0) for p in (0.0, 90.0)]


def load_old(commit: str):
    """``ndf2hf/masking.py`` at ``commit`` as module ``ndf2hf._bench_old_masking`` (relative imports work)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    src = subprocess.check_output(["git", "-C", root, "show", f"{commit}:ndf2hf/masking.py"])
    d = tempfile.mkdtemp(prefix="bench_masking_")
    path = os.path.join(d, "_bench_old_masking.py")
    with open(path, "wb") as f:
        f.write(src)
    spec = importlib.util.spec_from_file_location("ndf2hf._bench_old_masking", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def old_path(old, h, target):
    n_samples = min(2 * h.size, 1 << 18)
    curves = old.masking_curves(h, target, theta_deg=THETA, phi_deg=PHI, n_samples=n_samples, rng=0)
    old.masking_by_orientation(h, ORIENT, n_samples=n_samples, rng=0)
    return n_samples, curves["sampling_rmse"]


def new_path(h, target, method, curves="raycast"):
    a = masking_analysis(h, target, theta_deg=THETA, phi_deg=PHI, orientation_directions=ORIENT, rng=0,
                         method=method, curves=curves)
    return a.n_rays, a.g1_sampling_rmse


def timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - t0, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 256, 1024])
    ap.add_argument("--old-commit", default="4ff2cc9")
    ap.add_argument("--skip-global", action="store_true", help="leave out the 'new, global kernel' rows")
    args = ap.parse_args()
    target = GGXTarget(0.5)
    old = load_old(args.old_commit)
    warm = np.random.default_rng(0).random((8, 8))
    old_path(old, warm, target)
    new_path(warm, target, "tiled")
    new_path(warm, target, "global")
    print(f"masking analysis, GGX 0.5 projection surfaces; {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores; old = {args.old_commit}\n")
    print("| size | path | seconds | n_rays | g1_sampling_rmse |")
    print("|---:|---|---:|---:|---:|")
    for n in args.sizes:
        r = ndf2hf.synthesize(target, strategy="projection", resolution=n, boundary="periodic", rng=0)
        h = r.heightfield
        rows = [("old (global max, re-cast)", lambda: old_path(old, h, target))]
        if not args.skip_global:
            rows.append(("new, global kernel", lambda: new_path(h, target, "global")))
        rows.append(("new", lambda: new_path(h, target, "tiled")))
        rows.append(("exact curves", lambda: new_path(h, target, "tiled", "exact")))
        for name, fn in rows:
            sec, (n_rays, rmse) = timed(fn)
            print(f"| {n} | {name} | {sec:.2f} | {n_rays:,} | {rmse:.2e} |", flush=True)


if __name__ == "__main__":
    main()
