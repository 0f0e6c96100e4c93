"""Slow, obvious references for the numba kernels, used by the tests.

- :class:`Xoshiro256`: xoshiro256** in plain Python integers.
- :func:`anneal_reference`: the annealer written as the paper describes it, re-measuring the whole
  NDF with NumPy after every move (no incremental state). Given the same seed state it must make
  the same decisions as :func:`ndf2hf.kernels.anneal_chunk` and so end on the same heightfield.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import facet_slopes, n_cells
from .metrics import mse
from .ndf import NDF, measure_ndf

MASK = (1 << 64) - 1


class Xoshiro256:
    """xoshiro256** (Blackman & Vigna) with the same state layout as the kernel's."""

    def __init__(self, state):
        self.s = [int(v) for v in np.asarray(state, dtype=np.uint64)]

    @staticmethod
    def _rotl(x, k):
        return ((x << k) | (x >> (64 - k))) & MASK

    def next(self) -> int:
        s = self.s
        result = (self._rotl((s[1] * 5) & MASK, 7) * 9) & MASK
        t = (s[1] << 17) & MASK
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = self._rotl(s[3], 45)
        return result

    def uniform(self) -> float:
        return float(self.next() >> 11) * (1.0 / 9007199254740992.0)

    def integer(self, n: int) -> int:
        return int(self.uniform() * n)


def triangles_around(y: int, x: int, shape, boundary: str):
    """``[(triangle index, (d s_x, d s_y) * dx), ...]`` around point ``(y, x)``, in kernel order."""
    ny, nx = shape
    ncy, ncx = n_cells(shape, boundary)
    roles = [
        (y, x, [(0, (-1.0, 0.0)), (1, (0.0, -1.0))]),
        (y, x - 1, [(0, (1.0, -1.0))]),
        (y - 1, x, [(1, (-1.0, 1.0))]),
        (y - 1, x - 1, [(0, (0.0, 1.0)), (1, (1.0, 0.0))]),
    ]
    out = []
    for cy, cx, tris in roles:
        if boundary == "periodic":
            cy %= ny
            cx %= nx
        elif not (0 <= cy < ncy and 0 <= cx < ncx):
            continue
        for k, d in tris:
            out.append((2 * (cy * ncx + cx) + k, d))
    return out


def anneal_reference(target: NDF, guide: NDF, h0, *, strategy: str, step: float, temperature,
                     n_steps: int, seed_state, boundary: str = "open", dx: float = 1.0,
                     point_sector=None):
    """Run ``n_steps`` moves with a full re-measurement per move.

    Args:
        target: loss NDF; guide: the NDF the strategy's difference array uses (theta marginal for
            ``theta``, theta x sectors for ``phi``).
        temperature: callable ``k -> T_k``.
        point_sector: shape ``(ny * nx,)`` sector of each point (``phi`` only).

    Returns:
        ``(h, best_h, best_loss, n_accepted)``.
    """
    rng = Xoshiro256(seed_state)
    h = np.array(h0, dtype=np.float64)
    ny, nx = h.shape

    def loss(hh):
        return mse(measure_ndf(hh, theta_edges=target.theta_edges, phi_edges=target.phi_edges,
                               boundary=boundary, dx=dx), target)

    cur = loss(h)
    best, best_h, n_acc = cur, h.copy(), 0
    tan2 = np.tan(np.radians(guide.theta_centers)) ** 2
    for k in range(n_steps):
        p = rng.integer(ny * nx)
        y, x = divmod(p, nx)
        tris = triangles_around(y, x, h.shape, boundary)
        if strategy == "basic" or not tris:
            delta = step * (2.0 * rng.uniform() - 1.0)
        else:
            measured = measure_ndf(h, theta_edges=guide.theta_edges, phi_edges=guide.phi_edges,
                                   boundary=boundary, dx=dx).values
            sec = int(point_sector[p]) if strategy == "phi" else 0
            tb = int(np.argmax(guide.values[:, sec] - measured[:, sec]))
            j = rng.integer(len(tris))
            tri, (dsx, dsy) = tris[j]
            sx, sy = facet_slopes(h, boundary=boundary, dx=dx)
            fsx, fsy = sx[tri], sy[tri]
            gdotc = fsx * dsx + fsy * dsy
            mag = step * rng.uniform()
            if gdotc == 0.0:
                delta = mag if rng.uniform() < 0.5 else -mag
            else:
                steepen = (fsx * fsx + fsy * fsy) < tan2[tb]
                delta = mag if (gdotc > 0.0) == steepen else -mag
        old = h[y, x]
        h[y, x] = old + delta
        new = loss(h)
        dl = new - cur
        accept = dl <= 0.0
        if not accept:
            t = temperature(k)
            if t > 0.0:
                accept = rng.uniform() < math.exp(-dl / t)
        if accept:
            cur = new
            n_acc += 1
            if cur < best:
                best, best_h = cur, h.copy()
        else:
            h[y, x] = old
    return h, best_h, best, n_acc
