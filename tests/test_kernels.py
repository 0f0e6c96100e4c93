"""numba kernels against their plain NumPy / Python references."""

import math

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


@pytest.mark.parametrize("te,pe", [
    (np.linspace(0, 90, 10), np.array([0.0, 360.0])),
    (np.linspace(0, 90, 10), np.linspace(0, 360, 5)),  # the phi strategy's quadrants
    (np.linspace(0, 90, 19), np.linspace(0, 360, 37)),
    (np.array([0.0, 3.0, 20.0, 21.0, 45.0, 89.9, 90.0]), np.array([0.0, 10.0, 200.0, 360.0])),
    (np.array([0.0, 1e-12, 90.0]), np.array([0.0, 360.0])),  # edges too close to band: exact path
])
def test_threshold_bins_equal_atan_bins_at_every_edge(te, pe):
    """The move loop's bins (threshold counts, quadrant signs) are slope_bin's (atan, atan2) bit for
    bit, also on facets within a few ulps of a theta edge, on and next to the axes, and flat."""
    rng = np.random.default_rng(0)
    sx, sy = [], []
    for e in te[1:-1]:
        t = math.tan(math.radians(e))
        for k in range(-4, 5):
            m = t * (1.0 + k * 2.2e-16)
            for a in rng.uniform(0, 2 * np.pi, 6).tolist() + [0.0, np.pi / 2, np.pi, 1.5 * np.pi, np.pi / 4]:
                sx.append(m * math.cos(a))
                sy.append(m * math.sin(a))
            sx += [m, -m, 0.0, 0.0]
            sy += [0.0, 0.0, m, -m]
        # exactly tan(e) by the same formula as slope_bin, after rounding of theta
        sx.append(math.sqrt(t * t))
        sy.append(0.0)
    for m in (1e-300, 1e-20, 1e-9, 0.3, 1.0, 7.0):
        for d in (0.0, -0.0, 1e-12, -1e-12, 1e-9, 2e-9):
            sx += [m, -m, d * m, d * m, m, -m]
            sy += [d * m, d * m, m, -m, m * (1 + d), -m]
    sx += [0.0, -0.0, 0.0]
    sy += [0.0, 0.0, -0.0]
    sx += rng.normal(size=20000).tolist()
    sy += rng.normal(size=20000).tolist()
    sx, sy = np.array(sx), np.array(sy)
    quad = kernels.quadrant_phi(pe)
    got = np.empty(sx.size, dtype=np.int64)
    kernels.bin_slopes(sx, sy, te, pe, quad, *kernels.theta_tables(te), got)
    n_t, n_p = te.size - 1, pe.size - 1
    want = np.array([kernels.slope_bin(a, b, te, n_t, te[0], n_t / (te[-1] - te[0]), pe, n_p, n_p / 360.0)
                     for a, b in zip(sx, sy)])
    assert np.array_equal(got, want)


def test_incremental_loss_drift_over_ten_million_moves():
    """10^7 moves (off the resync grids): the bin areas stay within the kernel's own worst-case
    drift bound of a full recompute, 12 roundings of the total area A per move since L was last
    rebuilt (about 1e-9 A here; in practice far less), and the loss within 1e-9 of the exact one."""
    rng = np.random.default_rng(5)
    target = HeightfieldTarget(rng.random((8, 8)), boundary="periodic")
    n = 10**7
    ann = Annealer(target, np.zeros((8, 8)), strategy="basic", step_size=0.3, schedule=Constant(5.0),
                   iterations=n, boundary="periodic", theta_bins=9, seed=kernel_seed(rng))
    ann.run(n, n)
    st = ann.state
    assert ann.iteration == n and st.cnt[kernels.C_ACC] > n // 10
    f = facets(st.h, boundary="periodic")
    full = histogram(f.theta_m, f.phi_m, f.area, ann.theta_edges, ann.kphi_edges).ravel()
    L = np.zeros_like(st.L)
    np.add.at(L, ann.loss_group, full)
    a = L.sum()
    m = n % kernels.RESYNC_BINS  # moves since the last rebuild of L
    bound = (12 * m + L.size + f.area.size) * kernels.EPS * a
    err = np.max(np.abs(st.L - L))
    assert err <= bound, (err, bound)
    assert err <= 1e-12 * a  # what rounding does in practice
    exact = ann.exact_loss(st.h)
    assert abs(ann.current_loss - exact) <= 1e-9 * max(1.0, exact)


@pytest.mark.parametrize("phi_bins", [1, 4, 36])
def test_the_histogram_kernel_is_bit_for_bit_the_numpy_reference(phi_bins):
    """ndf2hf.ndf.histogram (numba) against histogram_reference (searchsorted + np.add.at):
    random facets, values exactly on every edge, the last edges, and theta beyond theta_max."""
    from ndf2hf.ndf import histogram, histogram_reference

    rng = np.random.default_rng(phi_bins)
    te = np.linspace(0.0, 60.0, 13)
    pe = np.linspace(0.0, 360.0, phi_bins + 1)
    n = 20000
    theta = rng.random(n) * 90.0
    phi = rng.random(n) * 360.0
    theta[:13], phi[:phi_bins + 1] = te, pe  # on the edges (the last theta edge is theta_max: counted in the last bin)
    theta[13:20] = [60.0, 75.0, 89.999, 90.0, 0.0, 30.0, 45.0]
    w = rng.random(n)
    got, want = histogram(theta, phi, w, te, pe), histogram_reference(theta, phi, w, te, pe)
    assert got.shape == (12, phi_bins) and np.array_equal(got, want)
    for bad in (np.nan, 90.5, -1e-12):
        t = theta.copy()
        t[n // 2] = bad
        with pytest.raises(ValueError, match="outside the bin edges"):
            histogram(t, phi, w, te, pe)
        with pytest.raises(ValueError, match="outside the bin edges"):
            histogram_reference(t, phi, w, te, pe)
    p = phi.copy()
    p[7] = 360.5
    with pytest.raises(ValueError, match="outside the bin edges"):
        histogram(theta, p, w, te, pe)
