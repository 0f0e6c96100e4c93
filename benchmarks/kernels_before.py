"""Frozen copy of ndf2hf/kernels.py at 4ff2cc9 (before "Sweeps at the cost floor"), timed by
bench_anneal.py beside the current kernel so one run gives an old-vs-new ratio on the same machine
load. Not used by the library."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ndf2hf.geometry import RAD2DEG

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
    s0 = s[0]
    s1 = s[1]
    s2 = s[2]
    s3 = s[3]
    result = _rotl(s1 * U64(5), 7) * U64(9)
    t = s1 << U64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    s[0] = s0
    s[1] = s1
    s[2] = s2
    s[3] = s3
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


@njit(cache=True, nogil=True)
def anneal_chunk(
    h, periodic, dx, theta_edges, phi_edges,
    tri_kbin, tri_area, loss_group, L, tl, guide_group, G, tg,
    n_guide_theta, n_sectors, point_sector, guide_tan2, guide_is_loss,
    acc, cnt, t2, scale,
    strategy, step, sched_code, sched_p, tol, n_steps, record_every,
    rec_iter, rec_cur, rec_best, rec_temp, rec_acc,
    best_h, journal, rng,
):
    """Make up to ``n_steps`` annealing moves. Returns 1 if the best loss reached ``tol``, else 0.

    State arrays are updated in place: ``h``, the triangle cache, ``L``/``G`` (loss / guide bin
    areas; with ``guide_is_loss`` the guide reads ``L`` and ``G`` is only refreshed at resyncs), ``acc`` (area, S1, S2, current loss, best loss), ``cnt`` (iteration, accepted,
    journal length, records written), ``best_h``, ``journal`` and ``rng``. A record (iteration,
    current and best loss, temperature, accepted count) is written every ``record_every`` global
    iterations.
    """
    ny, nx = h.shape
    n_theta = theta_edges.size - 1
    n_phi = phi_edges.size - 1
    t_lo = theta_edges[0]
    t_inv_w = n_theta / (theta_edges[-1] - theta_edges[0])
    p_inv_w = n_phi / 360.0
    area_scale = 0.5 * dx * dx
    n_points = ny * nx
    jcap = journal.size

    t_ids = np.empty(6, dtype=np.int64)
    t_cy = np.empty(6, dtype=np.int64)
    t_cx = np.empty(6, dtype=np.int64)
    t_k = np.empty(6, dtype=np.int64)
    t_dsx = np.empty(6)
    t_dsy = np.empty(6)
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

    for _ in range(n_steps):
        p = rng_int(rng, n_points)
        y = p // nx
        x = p - y * nx
        n = _gather(y, x, ny, nx, periodic, t_ids, t_cy, t_cx, t_k, t_dsx, t_dsy)

        # ---- propose a height change
        if strategy == 0 or n == 0:
            delta = step * (2.0 * rng_uniform(rng) - 1.0)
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
            j = rng_int(rng, n)
            fsx, fsy = tri_slopes(h, t_cy[j], t_cx[j], t_k[j], periodic, dx)
            gdotc = fsx * t_dsx[j] + fsy * t_dsy[j]
            mag = step * rng_uniform(rng)
            if gdotc == 0.0:
                delta = mag if rng_uniform(rng) < 0.5 else -mag
            else:
                steepen = (fsx * fsx + fsy * fsy) < guide_tan2[tb]
                up = (gdotc > 0.0) == steepen
                delta = mag if up else -mag

        old_h = h[y, x]
        h[y, x] = old_h + delta

        # ---- incremental update of loss bins, remembering what to restore
        s1_old = s1
        s2_old = s2
        a_old = a_tot
        ns = 0
        for j in range(n):
            sx, sy = tri_slopes(h, t_cy[j], t_cx[j], t_k[j], periodic, dx)
            kb = slope_bin(sx, sy, theta_edges, n_theta, t_lo, t_inv_w, phi_edges, n_phi, p_inv_w)
            ar = area_scale * math.sqrt(1.0 + sx * sx + sy * sy)
            new_kb[j] = kb
            new_area[j] = ar
            ti = t_ids[j]
            g0 = loss_group[tri_kbin[ti]]
            g1 = loss_group[kb]
            a0 = tri_area[ti]
            saved_g[ns] = g0
            saved_v[ns] = L[g0]
            ns += 1
            v = L[g0]
            nv = v - a0
            s2 += nv * nv - v * v
            s1 -= a0 * tl[g0]
            L[g0] = nv
            saved_g[ns] = g1
            saved_v[ns] = L[g1]
            ns += 1
            v = L[g1]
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
                accept = rng_uniform(rng) < math.exp(-dl / temp)
        if accept:
            for j in range(n):
                ti = t_ids[j]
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
                best = cur
                if jlen <= jcap:
                    for q in range(jlen):
                        py = journal[q] // nx
                        px = journal[q] - py * nx
                        best_h[py, px] = h[py, px]
                else:
                    best_h[:, :] = h
                jlen = 0
        else:
            h[y, x] = old_h
            for q in range(ns - 1, -1, -1):
                L[saved_g[q]] = saved_v[q]
            s1 = s1_old
            s2 = s2_old
            a_tot = a_old
        it += 1

        # ---- periodic resync at fixed global iterations (chunking-independent)
        if it % RESYNC_BINS == 0:
            rebuild_bins(tri_kbin, tri_area, loss_group, L, guide_group, G)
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
            rec_cur[rpos] = cur
            rec_best[rpos] = best
            rec_temp[rpos] = temperature(sched_code, sched_p, it)
            rec_acc[rpos] = n_acc
            rpos += 1
        if best <= tol:
            status = 1
            break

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

