"""Numba kernels of the sliced optimal transport of :class:`ndf2hf.projection.SlicedStretchedMatcher`.

One 1-D transport step along direction ``(c, s)`` of the points ``u`` (shape ``(N, 2)``, rows are
points) onto quantiles ``q`` (shape ``(N,)``, non-decreasing):

1. :func:`slice_keys`: per point the projection ``p = c u_x + s u_y`` as an order-preserving
   ``int64`` (IEEE bit pattern), its low ``bits`` bits replaced by the point's index, so one plain
   integer sort orders the points by ``p`` and carries the permutation along;
2. (``numpy`` sorts the keys);
3. :func:`slice_move`: the point of rank ``i`` moves along ``(c, s)`` by ``q[i] - p``.

The reference is :func:`slice_step_reference` (``argsort``), which the tests compare with.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def slice_keys(u, c, s, bits, pbuf, keys):
    """``keys`` (``int64``, the same memory as ``pbuf`` viewed as ``int64``) for direction ``(c, s)``."""
    low = np.int64(bits)
    for j in range(u.shape[0]):
        p = c * u[j, 0] + s * u[j, 1]
        pbuf[j] = p + 0.0  # -0.0 -> 0.0
        k = keys[j]
        if k < 0:
            k = k ^ np.int64(0x7FFFFFFFFFFFFFFF)  # negative doubles: reverse their order
        keys[j] = ((k >> low) << low) | np.int64(j)


@njit(cache=True)
def slice_move(u, c, s, keys, bits, q):
    mask = (np.int64(1) << np.int64(bits)) - np.int64(1)
    for i in range(keys.shape[0]):
        j = keys[i] & mask
        d = q[i] - (c * u[j, 0] + s * u[j, 1])
        u[j, 0] += c * d
        u[j, 1] += s * d


def slice_step(u: np.ndarray, c: float, s: float, q: np.ndarray) -> None:
    """One 1-D transport step of ``u`` (``(N, 2)`` float64, C order; changed in place) along ``(c, s)``."""
    n = u.shape[0]
    bits = max(1, int(n - 1).bit_length())
    pbuf = np.empty(n)
    keys = pbuf.view(np.int64)
    slice_keys(u, c, s, bits, pbuf, keys)
    keys.sort()
    slice_move(u, c, s, keys, bits, q)


def slice_step_reference(u: np.ndarray, c: float, s: float, q: np.ndarray) -> None:
    """:func:`slice_step` in plain NumPy (exact ``argsort`` ranks)."""
    p = c * u[:, 0] + s * u[:, 1]
    o = np.argsort(p, kind="stable")
    d = np.empty(p.size)
    d[o] = q - p[o]
    u[:, 0] += c * d
    u[:, 1] += s * d
