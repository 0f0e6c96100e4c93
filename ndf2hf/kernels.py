"""All hot loops, as numba kernels. Each has a plain NumPy/Python reference that the tests use:

=====================  ==============================================================
kernel                 reference
=====================  ==============================================================
``rng_*`` (xoshiro)    :class:`ndf2hf.reference.Xoshiro256`
``measure_hist``       :func:`ndf2hf.ndf.histogram` of :func:`ndf2hf.geometry.facets`
``init_state``         the same, grouped into loss / guide bins
``anneal_chunk``       :func:`ndf2hf.reference.anneal_reference` (full recompute per move)
``temperature``        :meth:`ndf2hf.schedules.Schedule.temperature`
``bin_slopes``         :func:`slope_bin` (``atan``/``atan2``), bit for bit
``direct_mse``         :func:`ndf2hf.metrics.mse`
=====================  ==============================================================

Kernels run a bounded number of moves and return, so Python can log curves, show progress,
honour a time budget and Ctrl-C between chunks. Every state they touch is passed in explicitly
(including the random generator's 256-bit state), so a run is reproducible bit for bit and can be
checkpointed and resumed.

Incremental loss: with ``L_g`` the area in loss bin ``g``, ``A = sum L_g`` and target relative
frequencies ``t_g``, ``mse = scale * (S2 / A^2 - 2 S1 / A + T2)`` where ``S2 = sum L_g^2``,
``S1 = sum L_g t_g``, ``T2 = sum t_g^2`` and ``scale = 100^2 / n_bins``. A move touches six
triangles, so it changes at most 12 ``L_g`` and the loss is updated in O(1). A rejected move
restores the saved values exactly; ``S1``, ``S2``, ``A`` are recomputed from ``L`` every
:data:`RESYNC_SUMS` iterations and ``L`` from the per-triangle cache every :data:`RESYNC_BINS`
iterations, at fixed global iteration counts, so rounding does not drift and chunking does not
change the result.

Per move, the six triangles come from per-point tables (:func:`point_tables`) and their bins from
comparisons instead of ``atan``/``atan2``: theta by counting ``tan^2`` thresholds of the edges
(:func:`theta_tables`), phi by quadrant signs when the phi bins are the four quadrants
(:func:`quadrant_phi`, the phi strategy's sectors), each with a guard band around every edge
inside which the exact path of :func:`slope_bin` decides, so the bins, and so the moves, are the
same bit for bit (:func:`bin_slopes` runs the move loop's code for the tests).

Near the tolerance the incremental loss is not exact (it cancels terms of order ``scale``, and
near 0 can even go negative), so a new best there is measured from the bin areas
(:func:`direct_mse`), and when that could be within the tolerance, from bin areas rebuilt from the
triangle cache; :meth:`ndf2hf.annealing.Annealer.confirm_converged` checks a stop against the
exact loss of the best heightfield.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .geometry import RAD2DEG

U64 = np.uint64
INV_2_53 = 1.0 / 9007199254740992.0

RESYNC_SUMS = 4096
RESYNC_BINS = 1 << 20

STRATEGY_CODES = {"basic": 0, "theta": 1, "phi": 2}

# cnt[] slots
C_ITER, C_ACC, C_JOURNAL, C_REC = 0, 1, 2, 3
# acc[] slots
A_AREA, A_S1, A_S2, A_CUR, A_BEST = 0, 1, 2, 3, 4


# --------------------------------------------------------------------------------------------
# random numbers: xoshiro256** (Blackman & Vigna), state = uint64[4]
# --------------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _rotl(x, k):
    return (x << U64(k)) | (x >> U64(64 - k))


@njit(cache=True, inline="always")
def rng_next(s):
    """The next 64-bit output of the generator state ``s`` (advanced in place): :func:`_xo_next`."""
    result, s[0], s[1], s[2], s[3] = _xo_next(s[0], s[1], s[2], s[3])
    return result


@njit(cache=True, inline="always")
def rng_uniform(s):
    """Uniform double in [0, 1) with 53 random bits."""
    return float(rng_next(s) >> U64(11)) * INV_2_53


@njit(cache=True, inline="always")
def rng_int(s, n):
    """Integer in [0, n), n < 2**53."""
    return int(rng_uniform(s) * n)


@njit(cache=True)
def rng_fill(s, out):
    """Fill ``out`` with uniforms (for testing the generator against its reference)."""
    for i in range(out.size):
        out[i] = rng_uniform(s)


# --------------------------------------------------------------------------------------------
# geometry
# --------------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def find_bin(edges, x, n, lo, inv_w):
    """Bin of ``x`` among ``n`` bins with :func:`numpy.histogram`'s edge rules.

    The uniform guess ``(x - lo) * inv_w`` is corrected against the real edges, so any edges work
    (in O(1) when they are uniform)."""
    i = int((x - lo) * inv_w)
    if i < 0:
        i = 0
    if i > n - 1:
        i = n - 1
    while i > 0 and x < edges[i]:
        i -= 1
    while i < n - 1 and x >= edges[i + 1]:
        i += 1
    return i


@njit(cache=True, inline="always")
def tri_slopes(h, cy, cx, k, periodic, dx):
    """Slopes ``(s_x, s_y)`` of triangle ``k`` (0: T1, 1: T2) of cell ``(cy, cx)``."""
    ny, nx = h.shape
    y1 = cy + 1
    x1 = cx + 1
    if periodic:
        if y1 == ny:
            y1 = 0
        if x1 == nx:
            x1 = 0
    h00 = h[cy, cx]
    if k == 0:
        h10 = h[cy, x1]
        return (h10 - h00) / dx, (h[y1, x1] - h10) / dx
    h01 = h[y1, cx]
    return (h[y1, x1] - h01) / dx, (h01 - h00) / dx


@njit(cache=True, inline="always")
def slope_bin(sx, sy, theta_edges, n_theta, t_lo, t_inv_w, phi_edges, n_phi, p_inv_w):
    """Kernel bin ``t * n_phi + p`` of a facet with slopes ``(sx, sy)``."""
    s2 = sx * sx + sy * sy
    theta = math.atan(math.sqrt(s2)) * RAD2DEG
    tb = find_bin(theta_edges, theta, n_theta, t_lo, t_inv_w)
    if n_phi == 1:
        return tb
    if s2 == 0.0:
        phi = 0.0
    else:
        phi = math.atan2(-sy, -sx) * RAD2DEG
        if phi < 0.0:
            phi += 360.0
        if phi >= 360.0:
            phi = 0.0
    return tb * n_phi + find_bin(phi_edges, phi, n_phi, 0.0, p_inv_w)


@njit(cache=True)
def facet_bins(h, periodic, dx, theta_edges, phi_edges, tri_kbin, tri_area):
    """Kernel bin (``t * P + p``) and true area of every triangle, into ``tri_kbin``/``tri_area``."""
    ny, nx = h.shape
    n_theta = theta_edges.size - 1
    n_phi = phi_edges.size - 1
    t_lo = theta_edges[0]
    t_inv_w = n_theta / (theta_edges[-1] - theta_edges[0])
    p_inv_w = n_phi / 360.0
    ncy = ny if periodic else ny - 1
    ncx = nx if periodic else nx - 1
    area_scale = 0.5 * dx * dx
    for cy in range(ncy):
        for cx in range(ncx):
            for k in range(2):
                t = 2 * (cy * ncx + cx) + k
                sx, sy = tri_slopes(h, cy, cx, k, periodic, dx)
                tri_kbin[t] = slope_bin(sx, sy, theta_edges, n_theta, t_lo, t_inv_w, phi_edges,
                                        n_phi, p_inv_w)
                tri_area[t] = area_scale * math.sqrt(1.0 + sx * sx + sy * sy)


@njit(cache=True)
def measure_hist(h, periodic, dx, theta_edges, phi_edges):
    """Area histogram over theta x phi bins, shape ``(T, P)`` (not normalised)."""
    ny, nx = h.shape
    n_tri = 2 * (ny * nx if periodic else (ny - 1) * (nx - 1))
    kb = np.empty(n_tri, dtype=np.int64)
    area = np.empty(n_tri)
    facet_bins(h, periodic, dx, theta_edges, phi_edges, kb, area)
    n_theta = theta_edges.size - 1
    n_phi = phi_edges.size - 1
    out = np.zeros(n_theta * n_phi)
    for t in range(n_tri):
        out[kb[t]] += area[t]
    return out.reshape((n_theta, n_phi))


# --------------------------------------------------------------------------------------------
# annealing state
# --------------------------------------------------------------------------------------------
@njit(cache=True)
def init_state(h, periodic, dx, theta_edges, phi_edges, tri_kbin, tri_area, loss_group, L, tl,
               guide_group, G, acc):
    """Fill the per-triangle cache, the loss and guide bin areas and the loss sums from ``h``."""
    facet_bins(h, periodic, dx, theta_edges, phi_edges, tri_kbin, tri_area)
    rebuild_bins(tri_kbin, tri_area, loss_group, L, guide_group, G)
    resync_sums(L, tl, acc)


@njit(cache=True)
def rebuild_bins(tri_kbin, tri_area, loss_group, L, guide_group, G):
    L[:] = 0.0
    G[:] = 0.0
    for t in range(tri_kbin.size):
        kb = tri_kbin[t]
        L[loss_group[kb]] += tri_area[t]
        G[guide_group[kb]] += tri_area[t]


@njit(cache=True)
def resync_sums(L, tl, acc):
    a = 0.0
    s1 = 0.0
    s2 = 0.0
    for g in range(L.size):
        a += L[g]
        s1 += L[g] * tl[g]
        s2 += L[g] * L[g]
    acc[A_AREA] = a
    acc[A_S1] = s1
    acc[A_S2] = s2


@njit(cache=True, inline="always")
def loss_from_sums(a, s1, s2, t2, scale):
    return scale * (s2 / (a * a) - 2.0 * s1 / a + t2)


@njit(cache=True, inline="always")
def temperature(code, p, k):
    """``T_k`` of schedule ``code`` with parameters ``p`` (see :mod:`ndf2hf.schedules`)."""
    if code == 0:
        return p[0] * math.pow(p[1], float(k))
    if code == 1:
        t = p[0] + (p[1] - p[0]) * (float(k) / p[2])
        return t if t > 0.0 else 0.0
    if code == 2:
        return p[0] * 0.6931471805599453 / math.log(float(k) + 2.0)
    return p[0]


@njit(cache=True)
def direct_mse(L, tl, scale):
    """The loss straight from the bin areas, ``scale * sum_g (L_g / A - t_g)^2``, as
    :func:`ndf2hf.metrics.mse` computes it: no cancellation, so accurate down to 0 (unlike
    :func:`loss_from_sums`, whose rounding is ``scale`` times a few ulps)."""
    a = 0.0
    for g in range(L.size):
        a += L[g]
    s = 0.0
    for g in range(L.size):
        d = 100.0 * (L[g] / a - tl[g])
        s += d * d
    return s / L.size


# --------------------------------------------------------------------------------------------
# per-point tables (what _gather computes, once per point instead of once per move)
# --------------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _gather(y, x, ny, nx, periodic, t_ids, t_cy, t_cx, t_k, t_dsx, t_dsy):
    """The up to six triangles around point ``(y, x)`` and d(slope)/d(height) (times dx)."""
    ncx = nx if periodic else nx - 1
    ncy = ny if periodic else ny - 1
    n = 0
    for c in range(4):
        if c == 0:
            cy = y
            cx = x
        elif c == 1:
            cy = y
            cx = x - 1
        elif c == 2:
            cy = y - 1
            cx = x
        else:
            cy = y - 1
            cx = x - 1
        if periodic:
            if cy < 0:
                cy += ny
            if cx < 0:
                cx += nx
        elif cy < 0 or cx < 0 or cy >= ncy or cx >= ncx:
            continue
        base = 2 * (cy * ncx + cx)
        if c == 0:  # p00 of T1 and T2
            t_ids[n] = base
            t_cy[n] = cy
            t_cx[n] = cx
            t_k[n] = 0
            t_dsx[n] = -1.0
            t_dsy[n] = 0.0
            n += 1
            t_ids[n] = base + 1
            t_cy[n] = cy
            t_cx[n] = cx
            t_k[n] = 1
            t_dsx[n] = 0.0
            t_dsy[n] = -1.0
            n += 1
        elif c == 1:  # p10 of T1
            t_ids[n] = base
            t_cy[n] = cy
            t_cx[n] = cx
            t_k[n] = 0
            t_dsx[n] = 1.0
            t_dsy[n] = -1.0
            n += 1
        elif c == 2:  # p01 of T2
            t_ids[n] = base + 1
            t_cy[n] = cy
            t_cx[n] = cx
            t_k[n] = 1
            t_dsx[n] = -1.0
            t_dsy[n] = 1.0
            n += 1
        else:  # p11 of T1 and T2
            t_ids[n] = base
            t_cy[n] = cy
            t_cx[n] = cx
            t_k[n] = 0
            t_dsx[n] = 0.0
            t_dsy[n] = 1.0
            n += 1
            t_ids[n] = base + 1
            t_cy[n] = cy
            t_cx[n] = cx
            t_k[n] = 1
            t_dsx[n] = 1.0
            t_dsy[n] = 0.0
            n += 1
    return n


@njit(cache=True)
def point_tables(ny, nx, periodic):
    """Per-point and per-triangle index tables for :func:`anneal_chunk`.

    Returns ``(pt_n, pt_tri, pt_ds, tri_v)``: point ``p = y * nx + x`` has ``pt_n[p]`` triangles
    ``pt_tri[p, :pt_n[p]]`` (in :func:`_gather`'s order, which the moves depend on) with
    d(slope)/d(height) times dx ``pt_ds[p, j] = (d s_x, d s_y)``; triangle ``t`` has slopes
    ``((hf[v1] - hf[v0]) / dx, (hf[v3] - hf[v2]) / dx)`` with ``(v0, v1, v2, v3) = tri_v[t]``
    and ``hf`` the flat heightfield: exactly the operations of :func:`tri_slopes`."""
    ncy = ny if periodic else ny - 1
    ncx = nx if periodic else nx - 1
    n_pts = ny * nx
    pt_n = np.zeros(n_pts, dtype=np.int64)
    pt_tri = np.zeros((n_pts, 6), dtype=np.int64)
    pt_ds = np.zeros((n_pts, 6, 2))
    t_ids = np.empty(6, dtype=np.int64)
    t_cy = np.empty(6, dtype=np.int64)
    t_cx = np.empty(6, dtype=np.int64)
    t_k = np.empty(6, dtype=np.int64)
    t_dsx = np.empty(6)
    t_dsy = np.empty(6)
    for y in range(ny):
        for x in range(nx):
            p = y * nx + x
            n = _gather(y, x, ny, nx, periodic, t_ids, t_cy, t_cx, t_k, t_dsx, t_dsy)
            pt_n[p] = n
            for j in range(n):
                pt_tri[p, j] = t_ids[j]
                pt_ds[p, j, 0] = t_dsx[j]
                pt_ds[p, j, 1] = t_dsy[j]
    tri_v = np.zeros((2 * ncy * ncx, 4), dtype=np.int64)
    for cy in range(ncy):
        for cx in range(ncx):
            y1 = cy + 1
            x1 = cx + 1
            if periodic:
                if y1 == ny:
                    y1 = 0
                if x1 == nx:
                    x1 = 0
            i00 = cy * nx + cx
            i10 = cy * nx + x1
            i01 = y1 * nx + cx
            i11 = y1 * nx + x1
            t = 2 * (cy * ncx + cx)
            # T1: s_x = (h10 - h00) / dx, s_y = (h11 - h10) / dx
            tri_v[t, 0] = i00
            tri_v[t, 1] = i10
            tri_v[t, 2] = i10
            tri_v[t, 3] = i11
            # T2: s_x = (h11 - h01) / dx, s_y = (h01 - h00) / dx
            tri_v[t + 1, 0] = i01
            tri_v[t + 1, 1] = i11
            tri_v[t + 1, 2] = i00
            tri_v[t + 1, 3] = i01
    return pt_n, pt_tri, pt_ds, tri_v


# --------------------------------------------------------------------------------------------
# phi bins of 4 quadrants without atan2: sign tests against the sector boundary directions
# --------------------------------------------------------------------------------------------
#: A facet direction ``(u, v) = (-s_x, -s_y)`` is tested by signs only if ``min(|u|, |v|) >
#: QUAD_BAND * max(|u|, |v|)``, i.e. at least ``QUAD_BAND`` radians (5.7e-8 degrees) from both
#: axes; closer (and flat facets) take the exact ``atan2`` path. The rounding of that path is
#: below 1e-13 degrees, so both give the same quadrant wherever the sign test is used.
QUAD_BAND = 1e-9


def quadrant_phi(phi_edges: np.ndarray) -> bool:
    """Whether the phi bins are the four quadrants (0, 90, 180, 270, 360 degrees): then
    :func:`phi_bin` finds a facet's phi bin by sign tests instead of ``atan2``."""
    return bool(np.array_equal(np.asarray(phi_edges, dtype=np.float64), [0.0, 90.0, 180.0, 270.0, 360.0]))


@njit(cache=True, inline="always")
def phi_bin(sx, sy, s2, phi_edges, n_phi, p_inv_w, quad):
    """Phi bin of a facet, bit for bit :func:`slope_bin`'s; with ``quad`` (see :func:`quadrant_phi`)
    the bin of a facet clear of the axes is its quadrant, from the signs of ``(-s_x, -s_y)``."""
    u = -sx
    v = -sy
    au = abs(u)
    av = abs(v)
    lo = au if au < av else av
    hi = av if au < av else au
    if quad and s2 > 0.0 and lo > QUAD_BAND * hi:  # s2 can underflow to 0: phi is 0 then
        lower = v < 0.0
        return (2 if lower else 0) + (1 if (u < 0.0) != lower else 0)
    if s2 == 0.0:
        phi = 0.0
    else:
        phi = math.atan2(v, u) * RAD2DEG
        if phi < 0.0:
            phi += 360.0
        if phi >= 360.0:
            phi = 0.0
    return find_bin(phi_edges, phi, n_phi, 0.0, p_inv_w)



#: Half-width of the guard band around each theta edge, relative, in theta.
THETA_BAND = 1e-9


def theta_tables(theta_edges: np.ndarray):
    """``(t_thr, t_slo, t_shi)`` for the theta bin by a threshold count (see :func:`anneal_chunk`).

    Theta bin ``b`` is the number of interior edges at or below the facet's theta (the edge rule of
    :func:`find_bin`), so also the number of ``t_thr = tan^2(edge)`` at or below its ``s^2 = s_x^2 +
    s_y^2``, except within rounding of an edge. Each edge gets a guard band (``THETA_BAND`` of
    theta, mapped to ``s^2``); a facet counted into bin ``b`` keeps it only if ``t_slo[b] < s^2 <
    t_shi[b]`` (clear of both neighbouring bands) and takes the exact ``atan`` path otherwise. The
    bands are some 1e6 times wider than the rounding of either path, so the bins are bit for bit
    :func:`slope_bin`'s. Edges too close for their bands send every facet to the exact path."""
    te = np.asarray(theta_edges, dtype=np.float64)
    n_t = te.size - 1
    e = te[1:-1]
    r = np.radians(e)
    t_thr = np.tan(r) ** 2
    lo = np.tan(r * (1.0 - THETA_BAND)) ** 2
    hi = np.tan(r * (1.0 + THETA_BAND)) ** 2
    ok = (np.all(e > 0.0) and np.all(e * (1.0 + 1e-6) < 90.0) and np.all(lo < t_thr) and np.all(t_thr < hi)
          and np.all(hi[:-1] < lo[1:]))
    if not ok:
        return np.ascontiguousarray(t_thr), np.full(n_t, np.inf), np.full(n_t, -np.inf)
    return np.ascontiguousarray(t_thr), np.concatenate([[-1.0], hi]), np.concatenate([lo, [np.inf]])


@njit(cache=True)
def bin_slopes(sx, sy, theta_edges, phi_edges, quad, t_thr, t_slo, t_shi, out):
    """Kernel bins of facets with slopes ``(sx[i], sy[i])`` into ``out``, by the code of
    :func:`anneal_chunk`'s move loop (for the tests: it must equal :func:`slope_bin`)."""
    n_theta = theta_edges.size - 1
    n_phi = phi_edges.size - 1
    t_lo = theta_edges[0]
    t_inv_w = n_theta / (theta_edges[-1] - theta_edges[0])
    p_inv_w = n_phi / 360.0
    n_thr = t_thr.size
    for k in range(sx.size):
        s2f = sx[k] * sx[k] + sy[k] * sy[k]
        tb = 0
        for i in range(n_thr):
            tb += s2f >= t_thr[i]
        if not (s2f > 0.0 and t_slo[tb] < s2f and s2f < t_shi[tb]):
            tb = find_bin(theta_edges, math.atan(math.sqrt(s2f)) * RAD2DEG, n_theta, t_lo, t_inv_w)
        if n_phi == 1:
            out[k] = tb
        else:
            out[k] = tb * n_phi + phi_bin(sx[k], sy[k], s2f, phi_edges, n_phi, p_inv_w, quad)


# --------------------------------------------------------------------------------------------
# the annealer
# --------------------------------------------------------------------------------------------
#: Below ``tolerance + LOSS_NEAR * scale`` the incremental loss is not trusted for the best loss
#: and the stop: :func:`loss_from_sums` cancels terms of order ``scale``, so its rounding (and the
#: drift of ``S1``, ``S2`` between resyncs, at most about 1e-11 * scale) can take it below the
#: true loss, even below 0. There the best loss is :func:`direct_mse` of the bin areas.
LOSS_NEAR = 1e-10
EPS = 2.220446049250313e-16


@njit(cache=True, inline="always")
def _xo_next(s0, s1, s2, s3):
    """:func:`rng_next` on a state held in local variables."""
    result = _rotl(s1 * U64(5), 7) * U64(9)
    t = s1 << U64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    return result, s0, s1, s2, s3


@njit(cache=True, inline="always")
def _u01(r):
    return float(r >> U64(11)) * INV_2_53


@njit(cache=True, nogil=True, error_model="numpy")
def anneal_chunk(
    h, periodic, dx, theta_edges, phi_edges,
    tri_kbin, tri_area, loss_group, L, tl, guide_group, G, tg,
    n_guide_theta, n_sectors, point_sector, guide_tan2, guide_is_loss,
    acc, cnt, t2, scale,
    strategy, step, sched_code, sched_p, tol, n_steps, record_every,
    rec_iter, rec_cur, rec_best, rec_temp, rec_acc,
    best_h, journal, rng,
    pt_n, pt_tri, pt_ds, tri_v, quad, t_thr, t_slo, t_shi,
):
    """Make up to ``n_steps`` annealing moves. Returns 1 if the best loss reached ``tol``, else 0.

    State arrays are updated in place: ``h``, the triangle cache, ``L``/``G`` (loss / guide bin
    areas; with ``guide_is_loss`` the guide reads ``L`` and ``G`` is only refreshed at resyncs),
    ``acc`` (area, S1, S2, current loss, best loss), ``cnt`` (iteration, accepted, journal length,
    records written), ``best_h``, ``journal`` and ``rng``. A record (iteration, current and best
    loss, temperature, accepted count) is written every ``record_every`` global iterations.
    ``pt_*``/``tri_v`` come from :func:`point_tables`; ``quad`` is :func:`quadrant_phi` of ``phi_edges``.

    Near the tolerance (``loss <= tol + LOSS_NEAR * scale``) a new best is measured by
    :func:`direct_mse`; when that, widened by a bound on the drift of ``L`` since it was last
    rebuilt, could be within ``tol``, ``L`` is rebuilt from the triangle cache and measured again,
    and the run stops only if that exact value is within ``tol``.
    """
    ny, nx = h.shape
    hf = h.reshape(ny * nx)
    n_theta = theta_edges.size - 1
    n_phi = phi_edges.size - 1
    t_lo = theta_edges[0]
    t_inv_w = n_theta / (theta_edges[-1] - theta_edges[0])
    p_inv_w = n_phi / 360.0
    area_scale = 0.5 * dx * dx
    n_points = ny * nx
    jcap = journal.size
    n_loss = L.size
    n_tri = tri_kbin.size
    n_thr = t_thr.size
    near = tol + LOSS_NEAR * scale
    sq_tol = math.sqrt(tol)
    sq_scale = math.sqrt(scale)

    new_kb = np.empty(6, dtype=np.int64)
    new_area = np.empty(6)
    saved_g = np.empty(12, dtype=np.int64)
    saved_v = np.empty(12)

    a_tot = acc[A_AREA]
    s1 = acc[A_S1]
    s2 = acc[A_S2]
    cur = acc[A_CUR]
    best = acc[A_BEST]
    it = cnt[C_ITER]
    n_acc = cnt[C_ACC]
    jlen = cnt[C_JOURNAL]
    rpos = cnt[C_REC]
    status = 0
    if best <= tol:
        return 1
    next_rec = (it // record_every + 1) * record_every
    last_rebuild = (it // RESYNC_BINS) * RESYNC_BINS  # at or before the last rebuild of L
    q0 = rng[0]
    q1 = rng[1]
    q2 = rng[2]
    q3 = rng[3]

    for _ in range(n_steps):
        r, q0, q1, q2, q3 = _xo_next(q0, q1, q2, q3)
        p = int(_u01(r) * n_points)
        n = pt_n[p]

        # ---- propose a height change
        if strategy == 0 or n == 0:
            r, q0, q1, q2, q3 = _xo_next(q0, q1, q2, q3)
            delta = step * (2.0 * _u01(r) - 1.0)
        else:
            sec = point_sector[p] if strategy == 2 else 0
            tb = 0
            best_d = -1e300
            for t in range(n_guide_theta):  # first argmax, written without branches
                gi = t * n_sectors + sec
                # (target - measured) * total area; the guide bins are the loss bins when the
                # loss is over theta alone (theta strategy), and L then stands for G
                d = tg[gi] * a_tot - (L[gi] if guide_is_loss else G[gi])
                better = d > best_d
                tb = t if better else tb
                best_d = d if better else best_d
            r, q0, q1, q2, q3 = _xo_next(q0, q1, q2, q3)
            j = int(_u01(r) * n)
            ti = pt_tri[p, j]
            fsx = (hf[tri_v[ti, 1]] - hf[tri_v[ti, 0]]) / dx
            fsy = (hf[tri_v[ti, 3]] - hf[tri_v[ti, 2]]) / dx
            gdotc = fsx * pt_ds[p, j, 0] + fsy * pt_ds[p, j, 1]
            r, q0, q1, q2, q3 = _xo_next(q0, q1, q2, q3)
            mag = step * _u01(r)
            if gdotc == 0.0:
                r, q0, q1, q2, q3 = _xo_next(q0, q1, q2, q3)
                delta = mag if _u01(r) < 0.5 else -mag
            else:
                steepen = (fsx * fsx + fsy * fsy) < guide_tan2[tb]
                up = (gdotc > 0.0) == steepen
                delta = mag if up else -mag

        old_h = hf[p]
        hf[p] = old_h + delta

        # ---- incremental update of loss bins, remembering what to restore
        s1_old = s1
        s2_old = s2
        a_old = a_tot
        ns = 0
        for j in range(n):
            ti = pt_tri[p, j]
            sx = (hf[tri_v[ti, 1]] - hf[tri_v[ti, 0]]) / dx
            sy = (hf[tri_v[ti, 3]] - hf[tri_v[ti, 2]]) / dx
            # theta bin by threshold count (see theta_tables), phi by quadrant (see phi_bin):
            # the same code as bin_slopes (tested against slope_bin), written out here because
            # handing the tables to a helper costs more than the atan it saves
            s2f = sx * sx + sy * sy
            tb = 0
            for i in range(n_thr):
                tb += s2f >= t_thr[i]
            if not (s2f > 0.0 and t_slo[tb] < s2f and s2f < t_shi[tb]):
                tb = find_bin(theta_edges, math.atan(math.sqrt(s2f)) * RAD2DEG, n_theta, t_lo, t_inv_w)
            if n_phi == 1:
                kb = tb
            else:
                kb = tb * n_phi + phi_bin(sx, sy, s2f, phi_edges, n_phi, p_inv_w, quad)
            ar = area_scale * math.sqrt(1.0 + sx * sx + sy * sy)
            new_kb[j] = kb
            new_area[j] = ar
            g0 = loss_group[tri_kbin[ti]]
            g1 = loss_group[kb]
            a0 = tri_area[ti]
            v = L[g0]
            saved_g[ns] = g0
            saved_v[ns] = v
            ns += 1
            nv = v - a0
            s2 += nv * nv - v * v
            s1 -= a0 * tl[g0]
            L[g0] = nv
            v = L[g1]
            saved_g[ns] = g1
            saved_v[ns] = v
            ns += 1
            nv = v + ar
            s2 += nv * nv - v * v
            s1 += ar * tl[g1]
            L[g1] = nv
            a_tot += ar - a0
        new = loss_from_sums(a_tot, s1, s2, t2, scale)

        # ---- Metropolis
        dl = new - cur
        accept = dl <= 0.0
        if not accept:
            temp = temperature(sched_code, sched_p, it)
            if temp > 0.0:
                r, q0, q1, q2, q3 = _xo_next(q0, q1, q2, q3)
                accept = _u01(r) < math.exp(-dl / temp)
        if accept:
            for j in range(n):
                ti = pt_tri[p, j]
                if strategy != 0 and not guide_is_loss:
                    G[guide_group[tri_kbin[ti]]] -= tri_area[ti]
                    G[guide_group[new_kb[j]]] += new_area[j]
                tri_kbin[ti] = new_kb[j]
                tri_area[ti] = new_area[j]
            cur = new
            n_acc += 1
            if jlen < jcap:
                journal[jlen] = p
            jlen += 1
            if cur < best:
                cand = cur
                if cur <= near:  # the incremental loss is not to be trusted here: measure
                    cand = direct_mse(L, tl, scale)
                    # |sqrt(cand) - sqrt(exact)| <= sqrt(scale) * |error of L / A|_2, and L / A
                    # is off by at most 12 roundings (eps / 2 of A each) per move since L was
                    # rebuilt, the n_tri of a rebuild, and the few of direct_mse itself
                    drift = sq_scale * EPS * (12.0 * (it + 1 - last_rebuild) + n_tri + 4.0 * n_loss + 4.0)
                    if math.sqrt(cand) <= sq_tol + drift:  # could be within tol: rebuild exactly
                        rebuild_bins(tri_kbin, tri_area, loss_group, L, guide_group, G)
                        last_rebuild = it + 1
                        acc[A_AREA] = a_tot
                        resync_sums(L, tl, acc)
                        a_tot = acc[A_AREA]
                        s1 = acc[A_S1]
                        s2 = acc[A_S2]
                        cur = loss_from_sums(a_tot, s1, s2, t2, scale)
                        cand = direct_mse(L, tl, scale)
                if cand < best:
                    best = cand
                    if jlen <= jcap:
                        for q in range(jlen):
                            qp = journal[q]
                            py = qp // nx
                            px = qp - py * nx
                            best_h[py, px] = hf[qp]
                    else:
                        best_h[:, :] = h
                    jlen = 0
        else:
            hf[p] = old_h
            for q in range(ns - 1, -1, -1):
                L[saved_g[q]] = saved_v[q]
            s1 = s1_old
            s2 = s2_old
            a_tot = a_old
        it += 1

        # ---- periodic resync at fixed global iterations (chunking-independent)
        if it % RESYNC_BINS == 0:
            rebuild_bins(tri_kbin, tri_area, loss_group, L, guide_group, G)
            last_rebuild = it
        if it % RESYNC_SUMS == 0:
            acc[A_AREA] = a_tot
            resync_sums(L, tl, acc)
            a_tot = acc[A_AREA]
            s1 = acc[A_S1]
            s2 = acc[A_S2]
            cur = loss_from_sums(a_tot, s1, s2, t2, scale)
        if it == next_rec and rpos < rec_iter.size:
            next_rec += record_every
            rec_iter[rpos] = it
            rec_cur[rpos] = cur if cur > near else direct_mse(L, tl, scale)
            rec_best[rpos] = best
            rec_temp[rpos] = temperature(sched_code, sched_p, it)
            rec_acc[rpos] = n_acc
            rpos += 1
        if best <= tol:
            status = 1
            break

    rng[0] = q0
    rng[1] = q1
    rng[2] = q2
    rng[3] = q3
    acc[A_AREA] = a_tot
    acc[A_S1] = s1
    acc[A_S2] = s2
    acc[A_CUR] = cur
    acc[A_BEST] = best
    cnt[C_ITER] = it
    cnt[C_ACC] = n_acc
    cnt[C_JOURNAL] = jlen
    cnt[C_REC] = rpos
    return status
