"""The same seed gives the same heightfield, bit for bit, across refactors.

Each case is a small run of one strategy through :func:`ndf2hf.synthesize`; its heightfield's
SHA-256 is stored here. A change that alters the moves on purpose updates the hash in the same
commit and says why in its message.

Bit for bit holds on one machine and one set of libraries. The strategies that go through FFTs
and NumPy's transcendental functions (projection, hybrid, anisotropic, spectral) give other last
bits on another machine or library build (NumPy picks its SIMD code for ``exp``, ``sin``,
``arctan2``... at run time). On 2026-12-22 the commit whose CI had passed gave other hashes for
those four than the ones recorded before, on an AMD EPYC without AVX-512 with NumPy 2.4.6 and
SciPy 1.17.1 (NumPy 2.4.5 or SciPy 1.17.0 in their place gave the same new bits); the annealers'
four were the same, and numba was ruled out (its generic CPU target and the pure-Python kernels
give the same bits). Which of the machine and the library builds made the difference is not
known: the earlier machines' CPU was not recorded.
So the hashes are kept per recorded machine (:data:`GOLDEN_SETS`): a run must reproduce one
recorded set whole, every case of it. On a machine of a new kind ``python tests/test_golden.py``
prints its set, to be added with that machine named.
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


#: The hashes of each recorded kind of machine (see the module docstring); the annealers' four agree.
GOLDEN_SETS = {
    "the machines of 2026-12-15 to 2026-12-21 (CPU not recorded)": {
        "basic": "182ce95b88074d37",
        "theta": "286e3681724c68e4",
        "phi": "da18c37d1b7d1a8e",
        "chains": "f5a199feb2c647b3",
        "projection": "8c63250860c09376",
        "hybrid": "854ddae65f1c077e",
        "anisotropic": "e671ae575c828941",
        "spectral": "b7ae48e984a3ec4e",
    },
    "AMD EPYC (znver3), AVX2 without AVX-512, NumPy 2.4.6, SciPy 1.17.1 (2026-12-22)": {
        "basic": "182ce95b88074d37",
        "theta": "286e3681724c68e4",
        "phi": "da18c37d1b7d1a8e",
        "chains": "f5a199feb2c647b3",
        "projection": "c076af980023fcb1",
        "hybrid": "48e1822178565308",
        "anisotropic": "7efe729e1cc09ddc",
        "spectral": "fe96c8bb891ee2c9",
    },
}
GOLDEN = next(iter(GOLDEN_SETS.values()))  # the cases (every set has the same)
CASES = sorted(GOLDEN)


def _machine() -> str:
    import platform

    from numpy._core._multiarray_umath import __cpu_features__

    simd = [k for k in ("AVX512_SKX", "AVX512F", "AVX2", "FMA3") if __cpu_features__.get(k)]
    return f"{platform.processor() or platform.machine()}, NumPy {np.__version__}, SIMD {simd}"


@pytest.fixture(scope="module")
def hashes() -> dict[str, str]:
    return {n: digest(_case(n).heightfield) for n in CASES}


def test_every_case_reproduces_one_recorded_machine_whole(hashes):
    matched = [label for label, golden in GOLDEN_SETS.items() if golden == hashes]
    assert matched, (
        f"the heightfields for fixed seeds match no recorded set whole ({_machine()}): "
        + "; ".join(f"{label}: differs in {sorted(n for n in CASES if golden[n] != hashes[n])}"
                    for label, golden in GOLDEN_SETS.items())
        + ". If the moves changed on purpose, update every set in the same commit and say why; "
        "on a new kind of machine, add its set (python tests/test_golden.py)")


def test_golden_sets_cover_the_same_cases():
    assert all(set(g) == set(GOLDEN) for g in GOLDEN_SETS.values())


@pytest.mark.parametrize("name", CASES)
def test_same_seed_same_heightfield_as_stored(name, hashes):
    assert hashes[name] in {g[name] for g in GOLDEN_SETS.values()}, (
        f"{name}: the heightfield for a fixed seed changed ({_machine()}); if the moves changed on purpose, "
        "update GOLDEN_SETS in the same commit and say why")
    assert digest(_case(name).heightfield) == hashes[name]  # and again, in the same process


def test_golden_covers_every_solver():
    assert set(ndf2hf.SOLVERS) <= set(GOLDEN)


if __name__ == "__main__":  # python tests/test_golden.py prints this machine's set
    print(f"    # {_machine()}")
    for n in ("basic", "theta", "phi", "chains", "projection", "hybrid", "anisotropic", "spectral"):
        print(f'        "{n}": "{digest(_case(n).heightfield)}",')


@pytest.mark.parametrize("name", ["projection", "chains", "spectral"])
def test_the_thread_count_does_not_change_the_result(name, hashes):
    from ndf2hf import threads

    threads.set_max_threads(1)
    try:
        assert digest(_case(name).heightfield) == hashes[name]
    finally:
        threads.set_max_threads(None)
