"""Losses and metrics comparing a heightfield's NDF with a target.

- :func:`mse`: the contract's loss, the mean over bins of the squared difference of relative
  frequencies in percent (the seed paper's scale).
- :func:`evaluate`: ``mse`` plus metrics that binning cannot be gamed on: the same comparison at a
  finer, held-out binning (``heldout_mse``, ``heldout_rel_error``) and the area-weighted
  1-Wasserstein distance of ``theta_m`` in degrees (``wasserstein_theta_deg``).
"""

from __future__ import annotations

import numpy as np

from .geometry import facets
from .ndf import NDF, histogram, measure_ndf, uniform_edges

#: Theta resolution (degrees) of the target CDF used by :func:`wasserstein_theta`.
WASSERSTEIN_BIN_DEG = 0.05


def mse(measured: NDF, target: NDF) -> float:
    """Mean over all bins of ``(100 * (measured - target))**2`` (percent squared)."""
    if not measured.same_bins(target):
        raise ValueError(
            f"cannot compare NDFs with different bins: {measured.shape} and {target.shape}"
        )
    d = 100.0 * (measured.values - target.values)
    return float(np.mean(d * d))


def rel_error(measured: NDF, target: NDF) -> float:
    """Sum of squared bin differences over the sum of squared target values."""
    if not measured.same_bins(target):
        raise ValueError("cannot compare NDFs with different bins")
    d = measured.values - target.values
    return float(np.sum(d * d) / np.sum(target.values**2))


def heldout_edges(theta_edges: np.ndarray, phi_edges: np.ndarray, factor: int = 4):
    """Edges ``factor`` times finer in theta (and in phi when there is more than one phi bin),
    each new edge placed between the original ones, so no original edge is a held-out edge only."""
    factor = int(factor)
    if factor < 2:
        raise ValueError(f"heldout factor must be an integer >= 2, got {factor}")

    def refine(e):
        return np.concatenate(
            [np.linspace(a, b, factor, endpoint=False) for a, b in zip(e[:-1], e[1:])] + [e[-1:]]
        )

    return refine(np.asarray(theta_edges)), (refine(np.asarray(phi_edges)) if phi_edges.size > 2 else phi_edges)


def wasserstein_theta(h, target, *, boundary: str = "open", dx: float = 1.0,
                      bin_deg: float = WASSERSTEIN_BIN_DEG, dy: float | None = None, facets_of_h=None) -> float:
    """Area-weighted 1-Wasserstein distance (degrees) between the theta distribution of ``h``'s
    facets and the target's.

    Both are taken as histograms at ``bin_deg`` resolution (the target is usually known only
    binned); ``W1 = integral |F_h(theta) - F_t(theta)| d theta`` over [0, 90]. The binning adds an
    error of at most ``bin_deg``. ``facets_of_h``: ``h``'s facets if the caller has them.
    """
    te, pe = uniform_edges(int(round(90.0 / bin_deg)), 1)
    f = facets(h, boundary=boundary, dx=dx, dy=dy) if facets_of_h is None else facets_of_h
    m = histogram(f.theta_m, f.phi_m, f.area, te, pe).ravel()
    m = m / m.sum()
    t = _target_ndf(target, te, pe).values.ravel()
    return float(np.sum(np.abs(np.cumsum(m) - np.cumsum(t))[:-1] * np.diff(te)[:-1]))


def _target_ndf(target, theta_edges, phi_edges) -> NDF:
    if isinstance(target, NDF):
        if np.array_equal(target.theta_edges, theta_edges) and np.array_equal(target.phi_edges, phi_edges):
            return target
        return target.rebin(theta_edges, phi_edges)
    return target.ndf(theta_edges, phi_edges)


def evaluate(h, target, *, theta_edges, phi_edges, boundary: str = "open", dx: float = 1.0,
             heldout_factor: int = 4, dy: float | None = None, measured: NDF | None = None,
             target_ndf: NDF | None = None, facets_of_h=None) -> dict[str, float]:
    """All comparison metrics of heightfield ``h`` against ``target`` (an NDF or a target object).

    Returns a dict with ``mse`` (at the loss binning), ``rel_error``, ``heldout_mse`` and
    ``heldout_rel_error`` (at a ``heldout_factor`` times finer binning; NaN when the target cannot
    be evaluated there, e.g. a table at its own resolution) and ``wasserstein_theta_deg``.
    ``measured`` and ``target_ndf``, if given, are ``h``'s and the target's NDF at the loss bins
    (already computed by the caller: not measured again); ``facets_of_h``, ``h``'s facets
    (:func:`ndf2hf.geometry.facets`, same boundary and spacing), likewise.
    """
    f = facets(h, boundary=boundary, dx=dx, dy=dy) if facets_of_h is None else facets_of_h
    theta_edges = np.asarray(theta_edges, dtype=np.float64)
    phi_edges = np.asarray(phi_edges, dtype=np.float64)
    t = target_ndf if target_ndf is not None else _target_ndf(target, theta_edges, phi_edges)
    m = measured if measured is not None else measure_ndf(h, theta_edges=theta_edges, phi_edges=phi_edges,
                                                          boundary=boundary, dx=dx, dy=dy, facets_of_h=f)
    out = {"mse": mse(m, t), "rel_error": rel_error(m, t)}
    fte, fpe = heldout_edges(theta_edges, phi_edges, heldout_factor)
    try:
        ft = _target_ndf(target, fte, fpe)
    except ValueError:
        out["heldout_mse"] = out["heldout_rel_error"] = float("nan")
    else:
        fm = measure_ndf(h, theta_edges=fte, phi_edges=fpe, boundary=boundary, dx=dx, dy=dy, facets_of_h=f)
        out["heldout_mse"] = mse(fm, ft)
        out["heldout_rel_error"] = rel_error(fm, ft)
    try:
        out["wasserstein_theta_deg"] = wasserstein_theta(h, target, boundary=boundary, dx=dx, dy=dy, facets_of_h=f)
    except ValueError:
        out["wasserstein_theta_deg"] = float("nan")
    return out
