"""numba kernels against their plain NumPy / Python references."""

import numpy as np
import pytest

from ndf2hf import kernels, measure_ndf
from ndf2hf.annealing import Annealer, _guide_ndf, kernel_seed
from ndf2hf.geometry import facets
from ndf2hf.ndf import histogram
from ndf2hf.reference import Xoshiro256, anneal_reference
from ndf2hf.schedules import SCHEDULES, Constant, Geometric


class HeightfieldTarget:
    """Minimal target object (independent of ndf2hf.targets)."""

    def __init__(self, h, boundary="open", dx=1.0):
        self.h, self.boundary, self.dx = h, boundary, dx

    def ndf(self, te, pe):
        return measure_ndf(self.h, theta_edges=te, phi_edges=pe, boundary=self.boundary, dx=self.dx)


def test_xoshiro_matches_reference():
    s = np.array([1, 2, 3, 0xDEADBEEFCAFEBABE], dtype=np.uint64)
    ref = Xoshiro256(s)
    out = np.empty(1000)
    kernels.rng_fill(s, out)
    assert out.tolist() == [ref.uniform() for _ in range(1000)]
    assert np.all((out >= 0) & (out < 1)) and 0.45 < out.mean() < 0.55
    assert [int(v) for v in s] == ref.s  # the state advanced identically


@pytest.mark.parametrize("boundary", ["open", "periodic"])
@pytest.mark.parametrize("bins", [(9, 1), (18, 36), (7, 5)])
def test_measure_hist_matches_numpy(boundary, bins):
    rng = np.random.default_rng(1)
    h = rng.normal(size=(13, 10)) * 2
    te = np.linspace(0, 90, bins[0] + 1)
    pe = np.linspace(0, 360, bins[1] + 1)
    f = facets(h, boundary=boundary, dx=0.7)
    ref = histogram(f.theta_m, f.phi_m, f.area, te, pe)
    got = kernels.measure_hist(h, boundary == "periodic", 0.7, te, pe)
    assert np.allclose(got, ref, rtol=0, atol=1e-12)


def test_measure_hist_nonuniform_edges():
    rng = np.random.default_rng(2)
    h = rng.normal(size=(10, 10))
    te = np.array([0.0, 3.0, 20.0, 21.0, 45.0, 90.0])
    pe = np.array([0.0, 10.0, 200.0, 360.0])
    f = facets(h)
    assert np.allclose(kernels.measure_hist(h, False, 1.0, te, pe), histogram(f.theta_m, f.phi_m, f.area, te, pe))


@pytest.mark.parametrize("name", sorted(SCHEDULES))
def test_temperature_kernel_matches_schedule(name):
    sched = {"geometric": Geometric(10.0, 0.999), "constant": Constant(3.0)}.get(name) or SCHEDULES[name](t0=7.0)
    ks = np.array([0, 1, 10, 999, 5000])
    p = sched.kernel_params(5000)
    got = np.array([kernels.temperature(sched.code, p, int(k)) for k in ks])
    assert np.allclose(got, sched.temperature(ks, 5000), rtol=1e-14)


@pytest.mark.parametrize("strategy", ["basic", "theta", "phi"])
@pytest.mark.parametrize("boundary", ["open", "periodic"])
def test_incremental_state_equals_full_recompute(strategy, boundary):
    """After 10^5 moves every loss and guide bin, and the loss itself, equal a full recompute."""
    rng = np.random.default_rng(3)
    target = HeightfieldTarget(rng.random((8, 8)), boundary=boundary, dx=0.9)
    ann = Annealer(target, np.zeros((9, 7)), strategy=strategy, step_size=0.3,
                   schedule=Constant(5.0), iterations=100_000, boundary=boundary, dx=0.9,
                   theta_bins=9, phi_bins=3, seed=kernel_seed(rng))
    ann.run(100_000 - 17, 1000)  # end off the resync grid so drift would show
    st = ann.state
    assert ann.iteration == 100_000 - 17
    assert st.cnt[kernels.C_ACC] > 1000
    f = facets(st.h, boundary=boundary, dx=0.9)
    full = histogram(f.theta_m, f.phi_m, f.area, ann.theta_edges, ann.kphi_edges).ravel()
    L = np.zeros_like(st.L)
    np.add.at(L, ann.loss_group, full)
    G = np.zeros_like(st.G)
    np.add.at(G, ann.guide_group, full)
    assert np.allclose(st.L, L, rtol=0, atol=1e-9)
    if strategy != "basic" and not ann.guide_is_loss:
        assert np.allclose(st.G, G, rtol=0, atol=1e-9)
    if ann.guide_is_loss:  # the guide is read from L, which must then be the guide's grouping too
        assert np.array_equal(ann.guide_group, ann.loss_group)
    assert np.allclose(st.tri_area, f.area, rtol=0, atol=1e-12)
    assert np.isclose(ann.current_loss, ann.exact_loss(st.h), rtol=1e-9, atol=1e-9)
    # the best heightfield is a real state whose loss is the tracked best
    assert np.isclose(ann.best_loss, ann.exact_loss(st.best_h), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("strategy", ["basic", "theta", "phi"])
@pytest.mark.parametrize("boundary,shape,dx", [("open", (6, 5), 1.0), ("periodic", (5, 6), 0.8)])
def test_kernel_annealer_equals_full_recompute_reference(strategy, boundary, shape, dx):
    """Same seed, same decisions: the O(1) kernel ends on the reference's heightfield bit for bit."""
    rng = np.random.default_rng(4)
    target = HeightfieldTarget(rng.random((6, 6)), boundary=boundary, dx=dx)
    seed = kernel_seed(rng)
    sched = Geometric(20.0, 0.995)
    n = 1500
    ann = Annealer(target, np.zeros(shape), strategy=strategy, step_size=0.4, schedule=sched,
                   iterations=n, boundary=boundary, dx=dx, theta_bins=9, phi_bins=1, phi_sectors=4,
                   seed=seed.copy())
    ann.run(n, 100)
    guide = _guide_ndf(target, ann.target, strategy, 4)
    h, best_h, best, n_acc = anneal_reference(
        ann.target, guide, np.zeros(shape), strategy=strategy, step=0.4,
        temperature=lambda k: float(sched.temperature(k, n)), n_steps=n, seed_state=seed,
        boundary=boundary, dx=dx, point_sector=ann.point_sector)
    assert n_acc == ann.state.cnt[kernels.C_ACC]
    assert np.array_equal(h, ann.state.h)
    assert np.array_equal(best_h, ann.state.best_h)
    assert np.isclose(best, ann.best_loss, rtol=1e-9)
