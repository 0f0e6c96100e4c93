"""Tests for ndf2hf.surfaces: generators, their parameter checks, and surface statistics."""

import math

import numpy as np
import pytest

from ndf2hf.geometry import facet_slopes
from ndf2hf.surfaces import (
    GENERATORS,
    autocorrelation_length,
    generate_heightfield,
    generator_params,
    height_rms,
)


@pytest.mark.parametrize("kind", sorted(GENERATORS))
@pytest.mark.parametrize("resolution, shape", [(8, (8, 8)), ((6, 10), (6, 10))])
def test_shape_and_dtype(kind, resolution, shape):
    h = generate_heightfield(kind, resolution, rng=0)
    assert h.shape == shape
    assert h.dtype == np.float64
    assert np.all(np.isfinite(h))


@pytest.mark.parametrize("kind", ["uniform", "gaussian"])
def test_determinism_per_seed(kind):
    a = generate_heightfield(kind, 32, rng=7)
    b = generate_heightfield(kind, 32, rng=7)
    c = generate_heightfield(kind, 32, rng=8)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    # A Generator is used as given (not re-seeded): two draws from it differ.
    g = np.random.default_rng(7)
    first = generate_heightfield(kind, 32, rng=g)
    np.testing.assert_array_equal(first, a)
    assert not np.allclose(generate_heightfield(kind, 32, rng=g), a)


def test_uniform_range():
    h = generate_heightfield("uniform", 64, rng=1, amplitude=2.5)
    assert h.min() >= 0.0 and h.max() < 2.5
    # roughly uniform: mean 1.25, variance 2.5^2 / 12
    assert abs(h.mean() - 1.25) < 0.05
    assert abs(h.var() - 2.5**2 / 12) < 0.05


@pytest.mark.parametrize("alpha, alpha_y", [(0.4, None), (0.6, 0.2), (0.1, 1.0)])
@pytest.mark.parametrize("dx", [1.0, 0.5])
def test_gaussian_slope_std_per_axis(alpha, alpha_y, dx):
    h = generate_heightfield("gaussian", (64, 96), rng=3, alpha=alpha, alpha_y=alpha_y, dx=dx)
    sx, sy = facet_slopes(h, boundary="periodic", dx=dx)
    ay = alpha if alpha_y is None else alpha_y
    assert np.std(sx) == pytest.approx(alpha / math.sqrt(2), rel=1e-9)
    assert np.std(sy) == pytest.approx(ay / math.sqrt(2), rel=1e-9)
    assert abs(h.mean()) < 1e-12 * max(1.0, height_rms(h))


def test_gaussian_is_gaussian():
    # Slopes of a Gaussian field are Gaussian: excess kurtosis near 0 (uniform noise would be -1.2).
    h = generate_heightfield("gaussian", 128, rng=5, alpha=0.5)
    sx, _ = facet_slopes(h, boundary="periodic")
    z = (sx - sx.mean()) / sx.std()
    assert abs(np.mean(z**4) - 3.0) < 0.15


def test_sinusoid_formula_and_periodicity():
    h = generate_heightfield("sinusoid", (12, 16), amplitude=2.0, wavelength=8.0, wavelength_y=6.0)
    y, x = np.mgrid[0:12, 0:16]
    np.testing.assert_allclose(h, 2.0 * np.sin(2 * np.pi * x / 8.0) * np.sin(2 * np.pi * y / 6.0), atol=1e-15)
    big = generate_heightfield("sinusoid", (24, 32), amplitude=2.0, wavelength=8.0, wavelength_y=6.0)
    np.testing.assert_allclose(big, np.tile(h, (2, 2)), atol=1e-12)
    # egg-crate RMS over whole periods is amplitude / 2
    assert height_rms(h) == pytest.approx(1.0, rel=1e-12)


def test_unknown_kind_lists_choices():
    with pytest.raises(ValueError, match="gaussian.*sinusoid.*uniform"):
        generate_heightfield("fractal", 8)


@pytest.mark.parametrize(
    "kind, params, name",
    [
        ("uniform", {"amplitude": 0.0}, "amplitude"),
        ("uniform", {"amplitude": -1.0}, "amplitude"),
        ("uniform", {"amplitude": float("nan")}, "amplitude"),
        ("uniform", {"amplitude": "big"}, "amplitude"),
        ("gaussian", {"alpha": 0.0}, "alpha"),
        ("gaussian", {"alpha": float("inf")}, "alpha"),
        ("gaussian", {"alpha_y": -0.1}, "alpha_y"),
        ("gaussian", {"correlation_length": 0.0}, "correlation_length"),
        ("gaussian", {"dx": -1.0}, "dx"),
        ("gaussian", {"alpha": True}, "alpha"),
        ("sinusoid", {"wavelength": 0}, "wavelength"),
        ("sinusoid", {"wavelength_y": -2.0}, "wavelength_y"),
        ("sinusoid", {"amplitude": -3}, "amplitude"),
        ("uniform", {"amplitdue": 1.0}, "amplitdue"),
        ("gaussian", {"sigma": 1.0}, "sigma"),
    ],
)
def test_bad_params_name_the_parameter(kind, params, name):
    with pytest.raises(ValueError, match=name):
        generate_heightfield(kind, 8, rng=0, **params)


@pytest.mark.parametrize("resolution", [1, 0, 2.5, (3,), (4, 1), "8", True, (2, 3, 4)])
def test_bad_resolution(resolution):
    with pytest.raises(ValueError, match="resolution"):
        generate_heightfield("uniform", resolution, rng=0)


def test_too_long_correlation_length():
    with pytest.raises(ValueError, match="correlation_length"):
        generate_heightfield("gaussian", 8, rng=0, correlation_length=1e4)


def test_generator_params():
    assert generator_params("gaussian") == {
        "alpha": 0.5,
        "alpha_y": None,
        "correlation_length": 4.0,
        "dx": 1.0,
    }
    assert set(generator_params("uniform")) == {"amplitude"}
    with pytest.raises(ValueError, match="uniform"):
        generator_params("nope")


def test_autocorrelation_length_grows_with_correlation_length():
    lengths = [1.0, 2.0, 4.0, 8.0]
    measured = [
        autocorrelation_length(generate_heightfield("gaussian", 128, rng=11, correlation_length=ell))
        for ell in lengths
    ]
    assert all(b > a for a, b in zip(measured, measured[1:]))
    # Gaussian autocorrelation exp(-r^2 / l^2) falls to 1/e at r = l (sampling error ~10% at l=8)
    for ell, m in zip(lengths, measured):
        assert m == pytest.approx(ell, rel=0.2)


def test_autocorrelation_length_units_and_degenerate_cases():
    h = generate_heightfield("gaussian", 64, rng=2, correlation_length=3.0)
    assert autocorrelation_length(h, dx=0.5) == pytest.approx(0.5 * autocorrelation_length(h))
    assert math.isnan(autocorrelation_length(np.full((8, 8), 3.0)))
    # white noise: correlation drops below 1/e before lag 1
    w = np.random.default_rng(0).standard_normal((64, 64))
    assert 0.0 < autocorrelation_length(w) < 1.0


def test_height_rms():
    assert height_rms(np.full((4, 5), 2.0)) == 0.0
    h = np.array([[0.0, 2.0], [0.0, 2.0]])
    assert height_rms(h) == pytest.approx(1.0)


def test_slope_variances_separable_equal_the_direct_sums():
    """gaussian_heightfield's bisection uses the filter's separability (two matrix-vector
    products); against the plain 2-D sums of the filtered power (Parseval)."""
    from ndf2hf.surfaces import _slope_variances

    rng = np.random.default_rng(4)
    ny, nx = 24, 40
    power = np.abs(np.fft.fft2(rng.standard_normal((ny, nx)))) ** 2
    kx = 2.0 * np.pi * np.fft.fftfreq(nx)
    ky = 2.0 * np.pi * np.fft.fftfreq(ny)
    gx, gy = 4.0 * np.sin(0.5 * kx) ** 2, 4.0 * np.sin(0.5 * ky) ** 2
    for lx, ly in ((4.0, 4.0), (2.5, 7.0), (11.0, 1.5)):
        f2 = np.exp(-0.25 * (kx[None, :] ** 2 * lx**2 + ky[:, None] ** 2 * ly**2))
        want_x = float(np.sum(power * f2 * gx[None, :]))
        want_y = float(np.sum(power * f2 * gy[:, None]))
        got_x, got_y = _slope_variances(power, gx, gy, kx * kx, ky * ky, lx, ly)
        assert got_x == pytest.approx(want_x, rel=1e-12)
        assert got_y == pytest.approx(want_y, rel=1e-12)
