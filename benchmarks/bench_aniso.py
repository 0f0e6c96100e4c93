"""2-D NDFs below the i.i.d. floor: the projection's matching of anisotropic lobes, old vs new.

    python benchmarks/bench_aniso.py [--sizes 256 1024] [--draws 3]

Targets: anisotropic Beckmann (0.2, 0.5) and GGX (0.3, 0.6) with loss bins 9 theta x 8 phi, and
isotropic GGX 0.5 with 9 theta bins; periodic, dx = 1, ``rng=0``, every other option at its default. Methods: ``sectors``
(the old per-sector rank matching in stretched slope space, ``rank_match_stretched``) and ``sliced``
(the sliced optimal transport, :class:`ndf2hf.projection.SlicedStretchedMatcher`, today's default for
light-tailed lobes; GGX keeps ``sectors`` by default, ``sliced_gaussianised`` is the experimental
``HEAVY_TAILS = "gaussianised"``); isotropic GGX on 9 x 1 bins is matched by theta alone (``theta``,
unchanged).

The held-out relative error (:func:`ndf2hf.metrics.evaluate`, 4x finer bins: 36 x 32 or 36 x 1) is
measured from the heightfield. The i.i.d. level: N = the number of facets (2 n^2) slopes drawn i.i.d.
from the target's slope distribution (Beckmann: Gaussian, per-axis sd alpha / sqrt 2; GGX: stretched
radius sqrt(q / (1 - q)), uniform azimuth), histogrammed with their true areas sqrt(1 + s^2) at the
same held-out bins, averaged over ``--draws`` draws. ratio = i.i.d. level / held-out error (above 1:
below the i.i.d. floor). Seconds: the solver's own wall time (``wall_time_s``), one process, in
sequence; the machine is shared, so timings vary by up to 2x from run to run.
"""

from __future__ import annotations

import argparse

import numpy as np

import ndf2hf.projection as projection
from ndf2hf import synthesize
from ndf2hf.metrics import evaluate, heldout_edges
from ndf2hf.ndf import histogram, uniform_edges
from ndf2hf.projection import facet_angles
from ndf2hf.targets import BeckmannTarget, GGXTarget


def iid_slopes(target, n, rng):
    if isinstance(target, BeckmannTarget):
        return rng.normal(0.0, target.alpha_x / np.sqrt(2.0), n), rng.normal(0.0, target.alpha_y / np.sqrt(2.0), n)
    q = rng.random(n)
    r = np.sqrt(q / (1.0 - q))  # unit GGX in projected area: P(|u| <= r) = r^2 / (1 + r^2)
    a = rng.uniform(0.0, 2.0 * np.pi, n)
    return target.alpha_x * r * np.cos(a), target.alpha_y * r * np.sin(a)


def iid_level(target, n, theta_bins, phi_bins, draws, seed=12345):
    te, pe = uniform_edges(theta_bins, phi_bins)
    fte, fpe = heldout_edges(te, pe, 4)
    ft = target.ndf(fte, fpe).values
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(draws):
        sx, sy = iid_slopes(target, n, rng)
        th, ph = facet_angles(sx, sy)
        m = histogram(th, ph, np.sqrt(1.0 + sx * sx + sy * sy), fte, fpe)
        m /= m.sum()
        out.append(np.sum((m - ft) ** 2) / np.sum(ft ** 2))
    return float(np.mean(out))


CASES = [
    ("Beckmann (0.2, 0.5)", BeckmannTarget(0.2, alpha_y=0.5), 8, ("sectors", "sliced")),
    ("GGX (0.3, 0.6)", GGXTarget(0.3, alpha_y=0.6), 8, ("sectors", "sliced_gaussianised")),
    ("GGX 0.5", GGXTarget(0.5), 1, ("theta",)),
]


def run(target, size, phi_bins, method):
    saved = projection.STRETCHED_SLICES, projection.HEAVY_TAILS
    projection.STRETCHED_SLICES = 0 if method == "sectors" else saved[0]
    projection.HEAVY_TAILS = "gaussianised" if method == "sliced_gaussianised" else saved[1]
    try:
        r = synthesize(target, strategy="projection", resolution=size, boundary="periodic", theta_bins=9,
                       phi_bins=phi_bins, rng=0)
    finally:
        projection.STRETCHED_SLICES, projection.HEAVY_TAILS = saved
    assert r.info["matching"] == ("stretched" if method == "sectors" else method), r.info
    te, pe = uniform_edges(9, phi_bins)
    ev = evaluate(r.heightfield, target, theta_edges=te, phi_edges=pe, boundary="periodic")
    return ev["heldout_rel_error"], r.wall_time_s, r.n_iters


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 1024])
    ap.add_argument("--draws", type=int, default=3)
    args = ap.parse_args(argv)
    print("| target | size | method | iterations | held-out rel error | i.i.d. level | ratio (i.i.d. / error) | seconds |")
    print("|---|---|---|---|---|---|---|---|")
    for name, target, phi_bins, methods in CASES:
        for size in args.sizes:
            iid = iid_level(target, 2 * size * size, 9, phi_bins, args.draws)
            for method in methods:
                err, secs, its = run(target, size, phi_bins, method)
                print(f"| {name} ({9}x{phi_bins} loss bins) | {size} | {method} | {its} | {err:.3g} | {iid:.3g} | "
                      f"{iid / err:.2f} | {secs:.1f} |", flush=True)


if __name__ == "__main__":
    main()
