"""The same seed gives the same heightfield, bit for bit, across refactors.

Each case is a small run of one strategy through :func:`ndf2hf.synthesize`; its heightfield's
SHA-256 is stored here. A change that alters the moves on purpose updates the hash in the same
commit and says why in its message.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

import ndf2hf
from ndf2hf.schedules import Geometric
from ndf2hf.surfaces import uniform_heightfield
from ndf2hf.targets import GGXTarget, HeightfieldTarget


def _paper_target():
    return HeightfieldTarget(uniform_heightfield(8, rng=2024))


def _case(name):
    if name in ("basic", "theta", "phi"):
        return ndf2hf.synthesize(_paper_target(), strategy=name, resolution=8, iterations=5000,
                                 step_size=0.1, schedule=Geometric(t0=1500, gamma=0.999), rng=7)
    if name == "chains":
        return ndf2hf.synthesize(_paper_target(), strategy="basic", resolution=8, iterations=3000,
                                 step_size=0.1, schedule=Geometric(t0=1000, gamma=0.999),
                                 chains=2, chain_mode="tempering", swap_every=500, rng=11)
    if name == "projection":
        return ndf2hf.synthesize(GGXTarget(0.5), strategy="projection", resolution=32,
                                 boundary="periodic", projection_iters=10, rng=7)
    if name == "hybrid":
        return ndf2hf.synthesize(GGXTarget(0.5), strategy="hybrid", resolution=32, boundary="periodic",
                                 projection_iters=3, iterations=50000, theta_bins=18, rng=7)
    if name == "spectral":
        return ndf2hf.synthesize(GGXTarget(0.5), strategy="spectral", resolution=32, boundary="periodic",
                                 alternations=5, rng=7)
    if name == "anisotropic":
        from ndf2hf.targets import BeckmannTarget

        return ndf2hf.synthesize(BeckmannTarget(0.2, alpha_y=0.5), strategy="projection", resolution=32,
                                 boundary="periodic", projection_iters=10, theta_bins=9, phi_bins=4, rng=7)
    raise KeyError(name)


def digest(h) -> str:
    h = np.ascontiguousarray(np.asarray(h, dtype=np.float64))
    return hashlib.sha256(h.tobytes()).hexdigest()[:16]


GOLDEN = {
    "basic": "182ce95b88074d37",
    "theta": "286e3681724c68e4",
    "phi": "da18c37d1b7d1a8e",
    "chains": "f5a199feb2c647b3",
    "projection": "8c63250860c09376",
    "hybrid": "854ddae65f1c077e",
    "anisotropic": "e671ae575c828941",
    "spectral": "b7ae48e984a3ec4e",
}


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_same_seed_same_heightfield_as_stored(name):
    r = _case(name)
    assert digest(r.heightfield) == GOLDEN[name], (
        f"{name}: the heightfield for a fixed seed changed; if the moves changed on purpose, update "
        "GOLDEN in the same commit and say why")


def test_golden_covers_every_solver():
    assert set(ndf2hf.SOLVERS) <= set(GOLDEN)


if __name__ == "__main__":  # python tests/test_golden.py prints the current hashes
    for n in ("basic", "theta", "phi", "chains", "projection", "hybrid", "anisotropic", "spectral"):
        print(f'    "{n}": "{digest(_case(n).heightfield)}",')


@pytest.mark.parametrize("name", ["projection", "chains", "spectral"])
def test_the_thread_count_does_not_change_the_result(name):
    from ndf2hf import threads

    threads.set_max_threads(1)
    try:
        assert digest(_case(name).heightfield) == GOLDEN[name]
    finally:
        threads.set_max_threads(None)
