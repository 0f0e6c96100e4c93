"""The annealer's API: determinism, stopping rules, callbacks, resume, errors."""

import dataclasses

import numpy as np
import pytest

import ndf2hf
import ndf2hf.annealing
from ndf2hf import anneal, measure_ndf, mse
from ndf2hf.annealing import point_sectors
from ndf2hf.schedules import Constant, Geometric, Linear, Logarithmic


@pytest.fixture(scope="module")
def target():
    return measure_ndf(np.random.default_rng(2024).random((8, 8)), theta_bins=9)


class _HF:
    def __init__(self, h):
        self.h = h

    def ndf(self, te, pe):
        return measure_ndf(self.h, theta_edges=te, phi_edges=pe)


@pytest.mark.parametrize("strategy", ["basic", "theta", "phi"])
def test_same_seed_same_heightfield_bit_for_bit(strategy):
    tgt = _HF(np.random.default_rng(1).random((8, 8)))
    kw = dict(strategy=strategy, iterations=20_000, step_size=0.1, schedule=Geometric(10.0, 0.999))
    a = anneal(tgt, rng=5, **kw)
    b = anneal(tgt, rng=np.random.default_rng(5), **kw)
    c = anneal(tgt, rng=6, **kw)
    assert np.array_equal(a.heightfield, b.heightfield) and a.loss == b.loss
    assert np.array_equal(a.history.mse, b.history.mse)
    assert not np.array_equal(a.heightfield, c.heightfield)


def test_chunking_does_not_change_the_result(target, monkeypatch):
    kw = dict(strategy="theta", iterations=200_000, step_size=0.05, schedule=Geometric(5.0, 0.99995), rng=3)
    a = anneal(target, **kw)
    monkeypatch.setattr(ndf2hf.annealing, "CHUNK_SECONDS", 1e-5)
    seen = []
    b = anneal(target, callback=lambda s: seen.append(s.iteration), **kw)
    assert len(seen) > 3  # really cut into more chunks
    assert np.array_equal(a.heightfield, b.heightfield)
    assert np.array_equal(a.history.iteration, b.history.iteration)


class _MoveClock:
    """A clock for ``ndf2hf.annealing`` that advances only while the kernel moves, at ``rate``
    moves per second: a time budget's end is then a number of moves, the same on every machine."""

    def __init__(self, monkeypatch, rate: float):
        self.now, self.rate = 0.0, rate
        monkeypatch.setattr(ndf2hf.annealing, "time", self)
        run = ndf2hf.annealing.Annealer.run

        def timed_run(ann, n_steps, record_every):
            before = ann.iteration
            out = run(ann, n_steps, record_every)
            self.now += (ann.iteration - before) / self.rate
            return out

        monkeypatch.setattr(ndf2hf.annealing.Annealer, "run", timed_run)

    def perf_counter(self) -> float:
        return self.now


@pytest.mark.parametrize("budget", [0.13, 1.3, 2.05])
def test_a_time_budget_ends_where_it_is_used_up_not_a_chunk_later(target, monkeypatch, budget):
    # 10^9 moves record every 500,000 moves, 0.5 s at this rate: chunks in whole records
    # used to run up to 0.5 s past the budget
    clock = _MoveClock(monkeypatch, rate=1e6)
    r = anneal(target, strategy="basic", iterations=10**9, step_size=0.1, time_budget_s=budget, rng=0)
    assert r.status == "time_budget"
    assert budget * 1e6 <= r.n_iters <= budget * 1e6 + ndf2hf.annealing.MIN_BUDGET_CHUNK
    assert r.wall_time_s == clock.now == pytest.approx(r.n_iters / 1e6, rel=1e-12)
    assert r.history.iteration[-1] == r.n_iters  # the curve ends on the final state
    assert np.all(np.diff(r.history.iteration) > 0)


def test_next_chunk_aims_at_the_chunk_time_in_whole_records_and_stops_at_the_budget():
    from ndf2hf.annealing import CHUNK_SECONDS, MIN_BUDGET_CHUNK, next_chunk

    rng = np.random.default_rng(0)
    for _ in range(2000):
        n = int(rng.integers(1, 1 << 24))
        dt = float(rng.uniform(1e-6, 2.0))
        rec = int(rng.integers(1, 1 << 20))
        free = next_chunk(n, dt, rec, elapsed=0.0, time_budget_s=None)
        assert (free % rec == 0 or free == 1 << 26) and rec <= free <= max(rec, 1 << 26)  # whole records, or the cap
        if free > rec:  # more than one record only where the chunk time allows it
            assert free <= n * CHUNK_SECONDS / dt + 1e-6
        elapsed = float(rng.uniform(0.0, 3.0))
        budget = float(rng.uniform(0.0, 3.0))
        timed = next_chunk(n, dt, rec, elapsed=elapsed, time_budget_s=budget)
        assert timed <= free
        if elapsed < budget:  # never past the budget at this rate, beyond the smallest chunk
            assert timed <= max(MIN_BUDGET_CHUNK, (budget - elapsed) * n / dt)
            assert timed >= min(free, MIN_BUDGET_CHUNK)
        else:
            assert timed == free  # used up: the loop stops before this chunk


def test_result_fields_and_loss_is_exact(target):
    r = anneal(target, strategy="theta", iterations=5000, step_size=0.1, schedule=Geometric(1500, 0.999), rng=0)
    assert isinstance(r, ndf2hf.SynthesisResult)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.loss = 0.0
    assert r.heightfield.shape == (8, 8) and r.heightfield.dtype == np.float64
    assert r.n_iters == 5000 and 0 < r.n_accepted <= 5000
    assert r.status == "max_iterations" and r.success
    assert np.isclose(r.loss, mse(measure_ndf(r.heightfield), target), rtol=0, atol=0)
    assert r.initial_loss > 1000  # flat start against a rough target, the paper's scale
    assert r.loss < r.initial_loss
    h = r.history
    assert h.iteration[0] == 0 and h.iteration[-1] == 5000
    assert np.all(np.diff(h.best_mse) <= 0) and np.all(np.diff(h.iteration) > 0)
    assert np.isclose(h.best_mse[-1], r.loss, rtol=1e-9)
    assert len(h) <= 2001
    assert np.all((h.acceptance_rate >= 0) & (h.acceptance_rate <= 1))


def test_stops_on_exact_match_and_tolerance():
    flat = measure_ndf(np.zeros((4, 4)))
    r = anneal(flat, iterations=1000, rng=0)
    assert r.status == "converged" and r.n_iters == 0 and r.loss == 0.0
    tgt = measure_ndf(np.random.default_rng(0).random((8, 8)))
    r = anneal(tgt, strategy="theta", iterations=10**7, step_size=0.1, schedule=Constant(1e-3),
               tolerance=5.0, rng=0)
    assert r.status == "converged" and r.loss <= 5.0 + 1e-9 and r.n_iters < 10**7


def test_callback_can_stop_and_sees_progress(target):
    states = []

    def cb(s):
        states.append(s)
        return s.iteration >= 16384

    r = anneal(target, iterations=10**6, callback=cb, rng=0)
    assert r.status == "callback" and r.n_iters == states[-1].iteration < 10**6
    assert states[-1].best_loss <= states[0].loss


def test_keyboard_interrupt_returns_best_so_far(target):
    def cb(s):
        raise KeyboardInterrupt

    r = anneal(target, strategy="theta", iterations=10**6, callback=cb, rng=0)
    assert r.status == "interrupted" and not r.success
    assert r.n_iters > 0 and r.loss < r.initial_loss


def test_resume_equals_uninterrupted(target):
    kw = dict(strategy="phi", iterations=100_000, step_size=0.1, schedule=Geometric(50, 0.9999))
    tgt = _HF(np.random.default_rng(2024).random((8, 8)))
    full = anneal(tgt, rng=11, **kw)
    part = anneal(tgt, rng=11, callback=lambda s: True, **kw)
    assert 0 < part.n_iters < 100_000
    rest = anneal(tgt, rng=999, resume=part.checkpoint.to_arrays(), **kw)  # rng ignored on resume
    assert rest.n_iters == 100_000
    assert np.array_equal(rest.heightfield, full.heightfield)


@pytest.mark.parametrize("sched", [Linear(10.0, 0.0), Logarithmic(1.0), Constant(0.5)])
def test_other_schedules_run(target, sched):
    r = anneal(target, strategy="theta", iterations=20_000, step_size=0.05, schedule=sched, rng=0)
    assert r.loss < r.initial_loss
    assert np.allclose(r.history.temperature, sched.temperature(r.history.iteration, 20_000))


def test_start_from_given_heightfield(target):
    h0 = np.random.default_rng(3).random((8, 8))
    r = anneal(target, x0=h0, iterations=0, rng=0)
    assert np.array_equal(r.heightfield, h0) and r.n_iters == 0
    assert np.isclose(r.initial_loss, mse(measure_ndf(h0), target))


def test_phi_sectors_follow_figure_2():
    sec = point_sectors((8, 8), 4).reshape(8, 8)
    # right of centre and above (larger y) is sector 0; upper left 1; lower left 2; lower right 3
    assert sec[7, 7] == 0 and sec[7, 0] == 1 and sec[0, 0] == 2 and sec[0, 7] == 3


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"strategy": "nope"}, "choose one of"),
        ({"step_size": 0.0}, "step_size"),
        ({"iterations": -1}, "iterations"),
        ({"tolerance": -1.0}, "tolerance"),
        ({"schedule": "warm"}, "unknown schedule"),
        ({"boundary": "wrap"}, "boundary"),
        ({"resolution": 1}, "at least 2"),
        ({"dx": 0.0}, "dx"),
        ({"rng": "seed"}, "rng"),
        ({"phi_sectors": 0}, "phi_sectors"),
    ],
)
def test_bad_arguments_raise_before_work(target, kwargs, match):
    with pytest.raises(ValueError, match=match):
        anneal(target, **kwargs)


def test_phi_strategy_needs_2d_target(target):
    with pytest.raises(ValueError, match="theta x phi"):
        anneal(target, strategy="phi")


@pytest.mark.parametrize("kw,match", [({"t0": 0.0}, "t0"), ({"gamma": 1.5}, "gamma"), ({"gamma": 0.0}, "gamma")])
def test_schedule_ranges(kw, match):
    with pytest.raises(ValueError, match=match):
        Geometric(**kw)


@pytest.mark.parametrize("mode", ["independent", "tempering"])
def test_parallel_chains_are_deterministic_and_return_the_best(mode):
    tgt = _HF(np.random.default_rng(1).random((8, 8)))
    kw = dict(strategy="basic", iterations=200_000, step_size=0.1, schedule=Geometric(1.0, 0.99995),
              chains=2, chain_mode=mode, swap_every=5000)
    a = anneal(tgt, rng=3, **kw)
    b = anneal(tgt, rng=3, **kw)
    assert np.array_equal(a.heightfield, b.heightfield)
    assert a.info["chain_best_mse"] == b.info["chain_best_mse"]
    assert a.loss == min(a.info["chain_best_mse"]) and a.info["chains"] == 2
    assert a.info["total_moves"] == 400_000 and a.n_iters == 200_000
    if mode == "tempering":
        assert a.info["swap_attempts"] > 0 and a.info["swaps_accepted"] == b.info["swaps_accepted"]


def test_independent_chain_zero_is_the_single_chain_run():
    tgt = _HF(np.random.default_rng(1).random((8, 8)))
    kw = dict(strategy="theta", iterations=50_000, step_size=0.1, schedule=Geometric(1.0, 0.9999))
    single = anneal(tgt, rng=8, **kw)
    multi = anneal(tgt, rng=8, chains=2, **kw)
    assert multi.info["chain_best_mse"][0] == single.loss


def test_chain_options_are_checked():
    with pytest.raises(ValueError, match="chain_mode"):
        anneal(measure_ndf(np.zeros((3, 3))), chains=2, chain_mode="swarm")
    with pytest.raises(ValueError, match="chains"):
        anneal(measure_ndf(np.zeros((3, 3))), chains=0)


def test_tuned_settings_beat_the_paper_final_settings_by_orders_of_magnitude():
    """The `tuned` preset's values (conf/experiment/tuned.yaml) against paper_final's, same budget."""
    tuned, paper = [], []
    for s in range(5):
        tgt = measure_ndf(np.random.default_rng(500 + s).random((8, 8)))
        tuned.append(anneal(tgt, strategy="basic", iterations=5000, step_size=0.2,
                            schedule=Geometric(0.1, 0.9975), rng=s))
        paper.append(anneal(_HF(np.random.default_rng(500 + s).random((8, 8))), strategy="phi",
                            iterations=5000, step_size=0.1, schedule=Geometric(1500.0, 0.999), rng=s))
    assert max(r.loss / r.initial_loss for r in tuned) < 1e-6
    assert min(r.loss / r.initial_loss for r in paper) > 1e-5


def test_exact_stop_waits_for_an_exact_match():
    """The incremental loss cancels terms of order 100^2 / bins, so near 0 it is off by ~1e-14 and
    can go negative: this run (128x128 periodic, GGX 0.5) used to stop after 690,826 moves on
    "loss -3.08e-14 <= tolerance 0" with a true best MSE of 2.85e-13. At tolerance 0 it now stops
    only on an exact match, and no loss it reports is negative."""
    from ndf2hf.targets import GGXTarget

    r = ndf2hf.synthesize(GGXTarget(0.5), strategy="basic", resolution=128, boundary="periodic",
                          iterations=750_000, step_size=0.5, schedule=Geometric(t0=1000, gamma=0.99), rng=0)
    assert r.status == "max_iterations" and r.n_iters == 750_000
    assert 0 < r.loss < 1e-9
    h = r.history
    assert np.all(h.mse >= 0) and np.all(h.best_mse >= 0)
    assert np.isclose(h.best_mse[-1], r.loss, rtol=1e-6)


def test_exact_stop_on_a_reachable_exact_match():
    """All facets in the first theta bin is an exact match of a flat target, which the annealer
    reaches from a rough start: it stops there, with a loss of exactly 0."""
    flat = measure_ndf(np.zeros((6, 6)))
    h0 = np.random.default_rng(0).random((6, 6)) * 0.3
    r = anneal(flat, x0=h0, strategy="basic", iterations=10**6, step_size=0.05,
               schedule=Geometric(10.0, 0.9999), tolerance=0.0, rng=0)
    assert r.initial_loss > 0
    assert r.status == "converged" and r.n_iters < 10**6 and r.loss == 0.0
    assert mse(measure_ndf(r.heightfield), flat) == 0.0
