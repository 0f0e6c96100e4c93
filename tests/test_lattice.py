"""Height-quantised output (ndf2hf.lattice): lattice detection, the sweep kernel against its NumPy
reference, periodic lattice tiles, and the measured NDF of a coarsely quantised shared file."""

from __future__ import annotations

import os

import numpy as np
import pytest

from ndf2hf import lattice as L
from ndf2hf.geometry import facet_slopes
from ndf2hf.metrics import evaluate
from ndf2hf.ndf import uniform_edges
from ndf2hf.spectral import spectral
from ndf2hf.targets import MeasuredTarget

from pipeline_support import TOPOGRAPHY_DIR

DATA = str(TOPOGRAPHY_DIR)
Q = 0.25


def _quantised_target(shape=(40, 48), tilt=(0.013, -0.021), rng=0, dx=0.5, dy=0.5):
    """A random walk surface stored in steps of Q, plus a plane (removed again by the target)."""
    g = np.random.default_rng(rng)
    k = np.cumsum(np.cumsum(g.integers(-2, 3, shape), axis=0), axis=1) // 3
    y, x = np.mgrid[0:shape[0], 0:shape[1]]
    return MeasuredTarget(Q * k + tilt[0] * x + tilt[1] * y, dx=dx, dy=dy)


def test_lattice_of_finds_the_quantum_and_the_offsets():
    t = _quantised_target()
    lat = L.lattice_of(t)
    assert lat is not None and lat.q == pytest.approx(Q, rel=1e-9)
    # every target edge difference is q (integer + offset)
    ex = t.facets.s_x * t.dx / lat.q - lat.o_x
    ey = t.facets.s_y * t.dy / lat.q - lat.o_y
    assert np.abs(ex - np.rint(ex)).max() < 1e-6 and np.abs(ey - np.rint(ey)).max() < 1e-6
    assert lat.counts.sum() == t.facets.s_x.size == lat.n_facets
    # heights that are not on a lattice have none
    h = np.random.default_rng(1).normal(size=(30, 30))
    assert L.lattice_of(MeasuredTarget(h, dx=1.0)) is None


def test_quantised_tile_is_periodic_on_the_lattice():
    t = _quantised_target()
    lat = L.lattice_of(t)
    h = np.random.default_rng(2).normal(scale=2.0, size=(32, 24))
    k, hq = L.quantise(h, lat)
    assert np.abs(hq - h).max() <= 0.5 * lat.q + 1e-9 + lat.q * (abs(lat.o_x) * 24 + abs(lat.o_y) * 32)
    ox, oy, wx, wy = L.tile_offsets(lat, k.shape)
    assert abs(ox - lat.o_x) <= 0.5 / 24 and abs(oy - lat.o_y) <= 0.5 / 32
    # every periodic facet (wrapping ones included) has lattice slopes (a + ox) q, (c + oy) q
    sx, sy = facet_slopes(hq, boundary="periodic", dx=1.0)
    a, c = sx / lat.q - ox, sy / lat.q - oy
    assert np.abs(a - np.rint(a)).max() < 1e-6 and np.abs(c - np.rint(c)).max() < 1e-6


def test_sweep_kernel_matches_numpy_reference():
    t = _quantised_target()
    lat = L.lattice_of(t)
    rng = np.random.default_rng(3)
    k0 = np.cumsum(rng.integers(-2, 3, (10, 12)), axis=1)
    for sectors in (1, 4):
        cls, target, sector = L.pair_classes(lat, k0.shape, min_count=0.0, sectors=sectors, dx=t.dx, dy=t.dy)
        end = L.class_ends(sector)
        order = rng.permutation(k0.size).astype(np.int64)
        k1, k2 = k0.copy(), k0.copy()
        _, _, wx, wy = L.tile_offsets(lat, k0.shape)
        dev = L.deviation(L.lattice_counts(k1, lat, cls, target.size), target, end)
        before = L.lattice_loss(k1, lat, cls, target, end)
        moves, change = L.lattice_sweep(k1, np.int64(wx), np.int64(wy), cls, end, dev, np.int64(lat.a_min),
                                        np.int64(lat.c_min), np.int64(lat.counts.shape[0]),
                                        np.int64(lat.counts.shape[1]), order, np.empty(0), 0.0,
                                        np.zeros(order.size))
        moves_ref = L.lattice_sweep_reference(k2, lat, cls, target, end, order)
        np.testing.assert_array_equal(k1, k2)
        assert moves == moves_ref > 0
        after = L.lattice_loss(k1, lat, cls, target, end)
        assert after < before and change == pytest.approx(after - before, rel=1e-9)
        # the kernel's running deviation is the recomputed one
        np.testing.assert_allclose(dev, L.deviation(L.lattice_counts(k1, lat, cls, target.size), target, end),
                                   atol=1e-9)


def _kernel_args(lat, k, cls, end, dev):
    _, _, wx, wy = L.tile_offsets(lat, k.shape)
    return (np.int64(wx), np.int64(wy), cls, end, dev, np.int64(lat.a_min), np.int64(lat.c_min),
            np.int64(lat.counts.shape[0]), np.int64(lat.counts.shape[1]))


def test_annealed_sweep_kernel_matches_numpy_reference():
    """At a temperature the kernel makes the same Metropolis decisions as the plain-NumPy reference
    (whole loss recomputed per trial) for the same uniforms; its costs are the reference's best
    changes; at T = 0 it is the greedy sweep; at a huge T every point moves."""
    t = _quantised_target()
    lat = L.lattice_of(t)
    rng = np.random.default_rng(4)
    k0 = np.cumsum(rng.integers(-2, 3, (10, 12)), axis=1)
    cls, target, sector = L.pair_classes(lat, k0.shape, min_count=0.0, sectors=1, dx=t.dx, dy=t.dy)
    end = L.class_ends(sector)
    for temp in (0.0, 3.0, 30.0, 1e12):
        order = rng.permutation(k0.size).astype(np.int64)
        u = rng.random(k0.size)
        k1, k2 = k0.copy(), k0.copy()
        dev = L.deviation(L.lattice_counts(k1, lat, cls, target.size), target, end)
        costs = np.zeros(k0.size)
        moves, change = L.lattice_sweep(k1, *_kernel_args(lat, k1, cls, end, dev), order, u, temp, costs)
        moves_ref = L.lattice_sweep_reference(k2, lat, cls, target, end, order, u, temp)
        np.testing.assert_array_equal(k1, k2)
        assert moves == moves_ref
        np.testing.assert_allclose(dev, L.deviation(L.lattice_counts(k1, lat, cls, target.size), target, end),
                                   atol=1e-9)
        if temp == 0.0:
            k3 = k0.copy()
            dev3 = L.deviation(L.lattice_counts(k3, lat, cls, target.size), target, end)
            L.lattice_sweep(k3, *_kernel_args(lat, k3, cls, end, dev3), order, np.empty(0), 0.0, np.zeros(k0.size))
            np.testing.assert_array_equal(k1, k3)
        if temp == 1e12:
            assert moves == k0.size
    # costs: the best trial change at each point, from the state the sweep found there
    k1 = k0.copy()
    dev = L.deviation(L.lattice_counts(k1, lat, cls, target.size), target, end)
    order = np.arange(k0.size, dtype=np.int64)[::7]
    costs = np.zeros(order.size)
    L.lattice_sweep(k1, *_kernel_args(lat, k1, cls, end, dev), order, np.ones(order.size), 0.0, costs)
    k2 = k0.copy()
    for j, idx in enumerate(order):
        y, x = divmod(int(idx), k0.shape[1])
        base = L.lattice_loss(k2, lat, cls, target, end)
        d = []
        for s in (1, -1):
            k2[y, x] += s
            d.append(L.lattice_loss(k2, lat, cls, target, end) - base)
            k2[y, x] -= s
        assert costs[j] == pytest.approx(min(d), abs=1e-6)
        if min(d) < -1e-9:
            k2[y, x] += 1 if d[0] <= d[1] else -1
    np.testing.assert_array_equal(k1, k2)


def test_anneal_temperatures_scale_with_the_move_costs():
    costs = np.array([-5.0, 0.0, 2.0, 4.0, 6.0])
    assert L.anneal_temperatures(costs, 1, 10, 16.0, 0.05) == pytest.approx(16.0 * 4.0)
    assert L.anneal_temperatures(costs, 9, 10, 16.0, 0.05) == pytest.approx(0.05 * 4.0)
    assert L.anneal_temperatures(10 * costs, 5, 10, 16.0, 0.05) == pytest.approx(
        10 * L.anneal_temperatures(costs, 5, 10, 16.0, 0.05))
    assert L.anneal_temperatures(np.array([-1.0, 0.0]), 3, 10, 16.0, 0.05) == 0.0


def test_annealed_lattice_match_is_deterministic_and_ends_greedy():
    """Same seed, same field; the result is a greedy local minimum (a further greedy sweep moves
    nothing); no annealing is the greedy match of before."""
    t = _quantised_target(shape=(48, 48))
    lat = L.lattice_of(t)
    h = np.random.default_rng(5).normal(scale=1.0, size=(24, 24))
    k0, _ = L.quantise(h, lat)
    kw = dict(sweeps=50, min_count=0.0, dx=t.dx, dy=t.dy)
    a, ma = L.lattice_match(k0, lat, rng=np.random.default_rng(7), anneal_sweeps=20, **kw)
    b, mb = L.lattice_match(k0, lat, rng=np.random.default_rng(7), anneal_sweeps=20, **kw)
    np.testing.assert_array_equal(a, b)
    assert ma == mb > 0
    c, _ = L.lattice_match(a, lat, rng=np.random.default_rng(8), anneal_sweeps=0, sweeps=1, min_count=0.0,
                           dx=t.dx, dy=t.dy)
    np.testing.assert_array_equal(a, c)
    g1, _ = L.lattice_match(k0, lat, rng=np.random.default_rng(7), anneal_sweeps=0, **kw)
    g2, _ = L.lattice_match(k0, lat, rng=np.random.default_rng(7), **kw)  # the default: none
    np.testing.assert_array_equal(g1, g2)


def test_pair_classes_runs_by_radius_within_sectors():
    lat = L.lattice_of(_quantised_target())
    cls, target, sector = L.pair_classes(lat, (16, 16), min_count=5.0, sectors=3)
    assert target.sum() == pytest.approx(2 * 16 * 16)
    assert cls[-1] == target.size - 1 and target[-1] == 0.0  # the overflow class
    assert np.all(np.diff(sector) >= 0)  # numbered sector by sector
    full = target[:-1]
    # every run but a sector's last has at least min_count
    last_of_sector = np.r_[sector[1:-1] != sector[:-2], True]
    assert np.all(full[~last_of_sector] >= 5.0 - 1e-9)


@pytest.mark.skipif(not os.path.exists(os.path.join(DATA, "plu-1.plu")), reason="shared data missing")
def test_spectral_puts_a_coarsely_quantised_measurement_on_its_lattice():
    """plu-1 stores heights in steps of 1/256 um (RMS edge difference 1.4 steps): its NDF at 4x finer
    bins is spiky (empty bins between lattice radii). Smooth output had a held-out error of 0.33.
    (At 128^2 the tile's offset, rounded to a multiple of 1/128 quantum, moves one lattice radius
    holding 5 % of the facets across a held-out bin edge: 6e-2. At 256^2 the rounding is 1/256.)"""
    t = MeasuredTarget.from_file(os.path.join(DATA, "plu-1.plu"))
    te, pe = uniform_edges(9, 1, theta_max=t.theta_quantile(0.99))
    r = spectral(t, resolution=256, boundary="periodic", theta_edges=te, phi_edges=pe, alternations=20, rng=0)
    assert r.info["lattice_quantum"] == pytest.approx(1 / 256, rel=1e-6) and r.info["lattice_moves"] > 0
    ev = evaluate(r.heightfield, t, theta_edges=te, phi_edges=pe, boundary="periodic", dx=t.dx, dy=t.dy)
    assert ev["heldout_rel_error"] <= 1e-4
    smooth = spectral(t, resolution=256, boundary="periodic", theta_edges=te, phi_edges=pe, alternations=20,
                      rng=0, lattice_max_levels=0)
    assert "lattice_quantum" not in smooth.info
    ev_s = evaluate(smooth.heightfield, t, theta_edges=te, phi_edges=pe, boundary="periodic", dx=t.dx, dy=t.dy)
    assert ev_s["heldout_rel_error"] > 100 * ev["heldout_rel_error"]


@pytest.mark.skipif(not os.path.exists(os.path.join(DATA, "di-3.di")), reason="shared data missing")
def test_projection_on_the_lattice_matches_the_measured_facets_at_finer_bins():
    """Issue 12, item 2: projection at 256^2 periodic, held-out (4x finer bins) <= 1e-5 on di-3
    (1.55e-5 smooth); plu-1's spiky NDF (0.22 smooth) comes down by more than 1000x."""
    from ndf2hf.projection import project

    for name, bound in (("di-3.di", 1e-5), ("plu-1.plu", None)):
        t = MeasuredTarget.from_file(os.path.join(DATA, name))
        te, pe = uniform_edges(9, 1, theta_max=t.theta_quantile(0.99))
        kw = dict(resolution=256, boundary="periodic", theta_edges=te, phi_edges=pe, projection_iters=60, rtol=0,
                  patience=61, rng=0)
        r = project(t, **kw)
        assert r.info["lattice_moves"] > 0
        ev = evaluate(r.heightfield, t, theta_edges=te, phi_edges=pe, boundary="periodic", dx=t.dx, dy=t.dy)
        if bound is not None:
            assert ev["heldout_rel_error"] <= bound
        else:
            smooth = project(t, lattice_max_levels=0, **kw)
            ev_s = evaluate(smooth.heightfield, t, theta_edges=te, phi_edges=pe, boundary="periodic", dx=t.dx,
                            dy=t.dy)
            assert ev_s["heldout_rel_error"] > 1000 * ev["heldout_rel_error"]


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists(os.path.join(DATA, "top-1.top")), reason="shared data missing")
def test_projection_on_top1_meets_the_heldout_goal():
    """Issue 12, item 2 on top-1 (14 quanta per RMS edge difference): the greedy lattice moves alone
    stopped at 2.5e-5 (a local minimum: the cumulative counts off by up to 97 facets in waves over
    the radii 3-13 quanta); annealed sweeps first reach <= 1e-5. About 10-20 s."""
    from ndf2hf.projection import project

    t = MeasuredTarget.from_file(os.path.join(DATA, "top-1.top"))
    te, pe = uniform_edges(9, 1, theta_max=t.theta_quantile(0.99))
    r = project(t, resolution=256, boundary="periodic", theta_edges=te, phi_edges=pe, projection_iters=60, rtol=0,
                patience=61, rng=0)
    ev = evaluate(r.heightfield, t, theta_edges=te, phi_edges=pe, boundary="periodic", dx=t.dx, dy=t.dy)
    assert ev["heldout_rel_error"] <= 1e-5
