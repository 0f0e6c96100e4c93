"""Numba kernel of the NDF's area-weighted theta x phi histogram (:func:`ndf2hf.ndf.histogram`).

:func:`weighted_histogram` bins every facet as :func:`numpy.histogram` does (an edge value goes
to the bin above, the last edge to the last bin) by a binary search over the edges, and adds the
weights in the facets' order: the counts are bit for bit those of the NumPy reference
:func:`ndf2hf.ndf.histogram_reference` (``searchsorted`` and ``np.add.at``), which the tests
compare with. One pass instead of NumPy's four over 2M facets at 1024^2 (two searches, a
mask test, the scatter-add): about a tenth of the time.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, nogil=True, inline="always")
def _bin(x, edges):
    """The ``k`` with ``edges[k] <= x < edges[k + 1]``, for ``edges[0] <= x < edges[-1]``."""
    lo, hi = 0, edges.size - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if edges[mid] <= x:
            lo = mid
        else:
            hi = mid
    return lo


@njit(cache=True, nogil=True)
def weighted_histogram(theta, phi, weights, theta_edges, phi_edges, out):
    """Add ``weights[i]`` to ``out[bin of theta[i], bin of phi[i]]`` for every ``i`` in order
    (``out`` shape ``(T, P)``, zeros on entry); the index of the first value outside its edges
    (or NaN), else -1."""
    n_t, n_p = theta_edges.size - 1, phi_edges.size - 1
    t_lo, t_hi = theta_edges[0], theta_edges[n_t]
    p_lo, p_hi = phi_edges[0], phi_edges[n_p]
    for i in range(theta.size):
        t, p = theta[i], phi[i]
        if not (t >= t_lo and t <= t_hi and p >= p_lo and p <= p_hi):
            return i
        ti = n_t - 1 if t == t_hi else _bin(t, theta_edges)
        pi = n_p - 1 if p == p_hi else _bin(p, phi_edges)
        out[ti, pi] += weights[i]
    return -1
