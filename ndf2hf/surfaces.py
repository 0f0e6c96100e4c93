"""Heightfield generators and simple surface statistics (pure NumPy).

Every generator returns a float64 array ``h[y, x]`` of shape ``(ny, nx)`` (rows are y, columns are
x, as in ``shared/CONTRACT.md``):

- ``uniform``: i.i.d. heights, uniform in ``[0, amplitude)``; the seed paper's random target surface.
- ``gaussian``: a periodic Gaussian random surface (white noise filtered in Fourier space, Gaussian
  autocorrelation), scaled so that the facet slopes of its *periodic* triangulation have standard
  deviation ``alpha / sqrt(2)`` along x and ``alpha_y / sqrt(2)`` along y. Its slopes are then
  Gaussian with those per-axis spreads, which is the Beckmann NDF with roughness
  ``(alpha, alpha_y)``.
- ``sinusoid``: an egg-crate ``amplitude * sin(2 pi x / wavelength) * sin(2 pi y / wavelength_y)``.

Use :func:`generate_heightfield` (or the functions in :data:`GENERATORS` directly).
"""

from __future__ import annotations

import inspect
import logging
import math
from numbers import Integral, Real

import numpy as np

logger = logging.getLogger(__name__)

__all__ = [
    "GENERATORS",
    "autocorrelation_length",
    "gaussian_heightfield",
    "generate_heightfield",
    "generator_params",
    "height_rms",
    "sinusoid_heightfield",
    "uniform_heightfield",
]


# --- validation helpers -------------------------------------------------------------------------
def _check_resolution(resolution) -> tuple[int, int]:
    """``resolution`` as ``(ny, nx)``: an int ``n`` (square) or a pair, each at least 2."""
    if isinstance(resolution, (Integral, np.integer)) and not isinstance(resolution, bool):
        shape = (int(resolution), int(resolution))
    else:
        try:
            items = tuple(resolution)
        except TypeError:
            raise ValueError(
                f"resolution must be an integer or a pair (ny, nx) of integers, got {resolution!r}"
            ) from None
        if len(items) != 2 or not all(
            isinstance(n, (Integral, np.integer)) and not isinstance(n, bool) for n in items
        ):
            raise ValueError(
                f"resolution must be an integer or a pair (ny, nx) of integers, got {resolution!r}"
            )
        shape = (int(items[0]), int(items[1]))
    if min(shape) < 2:
        raise ValueError(f"resolution must be at least 2 points per side, got {resolution!r}")
    return shape


def _check_positive(name: str, value) -> float:
    """``value`` as a float if it is a positive finite real number, else ``ValueError`` naming it."""
    if isinstance(value, bool) or not isinstance(value, (Real, np.floating, np.integer)):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


# --- generators ---------------------------------------------------------------------------------
def uniform_heightfield(resolution, *, rng=None, amplitude: float = 1.0) -> np.ndarray:
    """I.i.d. heights uniform in ``[0, amplitude)``: the seed paper's random target surface.

    Parameters
    ----------
    resolution : int or (int, int)
        ``n`` for an ``(n, n)`` field, or ``(ny, nx)``.
    rng : numpy.random.Generator, int or None
        Random source (passed through :func:`numpy.random.default_rng`).
    amplitude : float
        Upper bound of the heights (exclusive), positive.

    Returns
    -------
    numpy.ndarray
        Heights ``h[y, x]``, shape ``(ny, nx)``, float64.
    """
    shape = _check_resolution(resolution)
    amplitude = _check_positive("amplitude", amplitude)
    rng = np.random.default_rng(rng)
    return rng.random(shape) * amplitude


def _slope_variances(power, gx, gy, kx2, ky2, ell_x, ell_y):
    """Mean squared forward x- and y-differences of the field with filtered spectrum (Parseval),
    up to a common factor: ``sum(power * f2 * g)`` with the separable filter
    ``f2 = exp(-k_x^2 l_x^2 / 4) exp(-k_y^2 l_y^2 / 4)``, as two matrix-vector products.

    ``power`` shape ``(ny, nx)``; ``gx``, ``kx2`` shape ``(nx,)``; ``gy``, ``ky2`` shape ``(ny,)``.
    """
    fx = np.exp(-0.25 * kx2 * ell_x**2)
    fy = np.exp(-0.25 * ky2 * ell_y**2)
    return float(fy @ (power @ (fx * gx))), float((fy * gy) @ (power @ fx))


def gaussian_heightfield(
    resolution,
    *,
    rng=None,
    alpha: float = 0.5,
    alpha_y: float | None = None,
    correlation_length: float = 4.0,
    dx: float = 1.0,
) -> np.ndarray:
    """A periodic Gaussian random surface whose facet slopes follow Beckmann(``alpha``, ``alpha_y``).

    White noise is filtered in Fourier space with the amplitude filter
    ``exp(-(k_x^2 l_x^2 + k_y^2 l_y^2) / 8)`` (``k`` in radians per grid cell), i.e. the spectrum of
    the Gaussian autocorrelation ``exp(-(x^2 / l_x^2 + y^2 / l_y^2))``, and the mean is removed. The
    correlation lengths are ``l_x = correlation_length * exp(u)`` and
    ``l_y = correlation_length * exp(-u)``; ``u`` is solved for (bisection) so that, for *this*
    noise realisation, the ratio of the standard deviations of the periodic forward differences along
    x and y is exactly ``alpha / alpha_y``. Then the field is scaled so that the facet slopes of the
    periodic triangulation (:func:`ndf2hf.geometry.facet_slopes`, ``s_x = (h[y, x+1] - h[y, x]) / dx``
    and likewise ``s_y``) have standard deviation exactly ``alpha / sqrt(2)`` along x and
    ``alpha_y / sqrt(2)`` along y. Isotropic (``alpha_y`` None or equal to ``alpha``), ``u`` is only
    the tiny correction that removes the sampling difference between the two axes.

    The slopes are linear functions of Gaussian heights, hence Gaussian, with per-axis spread
    ``alpha / sqrt(2)``: the Beckmann NDF of roughness ``(alpha, alpha_y)``. (Within one triangle,
    ``s_x`` and ``s_y`` are very slightly correlated, by about ``-0.03`` at ``correlation_length=4``
    and less for longer lengths.)

    Parameters
    ----------
    resolution : int or (int, int)
        ``n`` for an ``(n, n)`` field, or ``(ny, nx)``.
    rng : numpy.random.Generator, int or None
        Random source (passed through :func:`numpy.random.default_rng`).
    alpha : float
        Beckmann roughness along x (columns), positive.
    alpha_y : float or None
        Beckmann roughness along y (rows), positive; defaults to ``alpha``.
    correlation_length : float
        Geometric mean of ``l_x`` and ``l_y``, in grid cells, positive.
    dx : float
        Grid spacing used to turn height differences into slopes, positive.

    Returns
    -------
    numpy.ndarray
        Heights ``h[y, x]``, shape ``(ny, nx)``, float64, mean zero, periodic.

    Raises
    ------
    ValueError
        A parameter is not positive and finite, or ``correlation_length`` is too long (or the
        anisotropy too extreme) for the resolution.
    """
    shape = _check_resolution(resolution)
    alpha = _check_positive("alpha", alpha)
    alpha_y = alpha if alpha_y is None else _check_positive("alpha_y", alpha_y)
    ell = _check_positive("correlation_length", correlation_length)
    dx = _check_positive("dx", dx)
    rng = np.random.default_rng(rng)

    ny, nx = shape
    import scipy.fft

    from .threads import max_threads

    noise = scipy.fft.fft2(rng.standard_normal(shape), workers=max_threads())
    noise[0, 0] = 0.0  # zero mean
    kx = 2.0 * np.pi * np.fft.fftfreq(nx)
    ky = 2.0 * np.pi * np.fft.fftfreq(ny)
    kx2, ky2 = kx * kx, ky * ky
    gx = 4.0 * np.sin(0.5 * kx) ** 2  # |exp(i k_x) - 1|^2: forward difference along x
    gy = 4.0 * np.sin(0.5 * ky) ** 2
    power = np.abs(noise) ** 2

    target = math.log(alpha / alpha_y)

    def log_ratio(u: float) -> float:
        vx, vy = _slope_variances(power, gx, gy, kx2, ky2, ell * math.exp(u), ell * math.exp(-u))
        if not (vx > 0 and vy > 0):
            return math.nan
        return 0.5 * math.log(vx / vy) - target

    # log_ratio decreases with u (a longer l_x smooths x); bracket the root, then bisect.
    lo, hi = -1.0, 1.0
    f_lo, f_hi = log_ratio(lo), log_ratio(hi)
    for _ in range(8):
        if f_lo >= 0 >= f_hi:
            break
        if not (math.isfinite(f_lo) and math.isfinite(f_hi)):
            break
        if f_lo < 0:
            lo -= 1.0
            f_lo = log_ratio(lo)
        if f_hi > 0:
            hi += 1.0
            f_hi = log_ratio(hi)
    if not (math.isfinite(f_lo) and math.isfinite(f_hi) and f_lo >= 0 >= f_hi):
        raise ValueError(
            f"cannot make a gaussian heightfield of shape {shape} with correlation_length={ell:g} "
            f"and alpha/alpha_y={alpha / alpha_y:g}: the correlation_length is too long for the "
            "resolution or the anisotropy too extreme"
        )
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        f_mid = log_ratio(mid)
        if not math.isfinite(f_mid):
            raise ValueError(
                f"cannot make a gaussian heightfield of shape {shape}: correlation_length={ell:g} "
                "is too long for the resolution"
            )
        if f_mid >= 0:
            lo = mid
        else:
            hi = mid
    u = 0.5 * (lo + hi)
    ell_x, ell_y = ell * math.exp(u), ell * math.exp(-u)
    filt = np.exp(-0.125 * (kx2[None, :] * ell_x**2 + ky2[:, None] * ell_y**2))
    h = scipy.fft.ifft2(noise * filt, workers=max_threads()).real

    sx = (np.roll(h, -1, axis=1) - h) / dx
    sy = (np.roll(h, -1, axis=0) - h) / dx
    std_x = float(np.sqrt(np.mean(sx * sx)))  # periodic forward differences have mean exactly 0
    std_y = float(np.sqrt(np.mean(sy * sy)))
    if not (std_x > 0 and std_y > 0):
        raise ValueError(
            f"cannot make a gaussian heightfield of shape {shape}: correlation_length={ell:g} "
            "is too long for the resolution"
        )
    scale = (alpha / math.sqrt(2.0)) / std_x
    logger.debug(
        "gaussian heightfield %s: l_x=%.4g l_y=%.4g, y slope std error %.2e",
        shape, ell_x, ell_y, std_y * scale / (alpha_y / math.sqrt(2.0)) - 1.0,
    )
    return h * scale


def sinusoid_heightfield(
    resolution,
    *,
    rng=None,
    amplitude: float = 1.0,
    wavelength: float = 8.0,
    wavelength_y: float | None = None,
) -> np.ndarray:
    """An egg-crate surface ``h[y, x] = amplitude * sin(2 pi x / wavelength) * sin(2 pi y / wavelength_y)``.

    ``x`` and ``y`` are the column and row indices (grid cells), so the field tiles periodically
    when ``wavelength`` divides ``nx`` and ``wavelength_y`` divides ``ny``. It is deterministic;
    ``rng`` is accepted (and ignored) for a uniform generator interface.

    Parameters
    ----------
    resolution : int or (int, int)
        ``n`` for an ``(n, n)`` field, or ``(ny, nx)``.
    rng : ignored
    amplitude : float
        Peak height, positive.
    wavelength : float
        Period along x in grid cells, positive.
    wavelength_y : float or None
        Period along y in grid cells, positive; defaults to ``wavelength``.

    Returns
    -------
    numpy.ndarray
        Heights ``h[y, x]``, shape ``(ny, nx)``, float64, in ``[-amplitude, amplitude]``.
    """
    shape = _check_resolution(resolution)
    amplitude = _check_positive("amplitude", amplitude)
    wavelength = _check_positive("wavelength", wavelength)
    wavelength_y = wavelength if wavelength_y is None else _check_positive("wavelength_y", wavelength_y)
    ny, nx = shape
    x = np.arange(nx, dtype=np.float64)[None, :]
    y = np.arange(ny, dtype=np.float64)[:, None]
    return amplitude * np.sin(2.0 * np.pi * x / wavelength) * np.sin(2.0 * np.pi * y / wavelength_y)


#: Generator name -> function ``f(resolution, *, rng=None, **params)`` returning ``h[y, x]``.
GENERATORS = {
    "uniform": uniform_heightfield,
    "gaussian": gaussian_heightfield,
    "sinusoid": sinusoid_heightfield,
}


def generator_params(kind: str) -> dict:
    """The parameters (name -> default) that generator ``kind`` accepts besides ``resolution``/``rng``."""
    if kind not in GENERATORS:
        raise ValueError(f"unknown heightfield generator {kind!r}; choose one of {sorted(GENERATORS)}")
    sig = inspect.signature(GENERATORS[kind])
    return {
        name: p.default
        for name, p in sig.parameters.items()
        if name not in ("resolution", "rng") and p.kind == inspect.Parameter.KEYWORD_ONLY
    }


def generate_heightfield(kind: str, resolution, *, rng=None, **params) -> np.ndarray:
    """Make a heightfield with generator ``kind`` (a key of :data:`GENERATORS`).

    Parameters
    ----------
    kind : str
        ``"uniform"``, ``"gaussian"`` or ``"sinusoid"``.
    resolution : int or (int, int)
        ``n`` for an ``(n, n)`` field, or ``(ny, nx)``.
    rng : numpy.random.Generator, int or None
        Random source, normalised once with :func:`numpy.random.default_rng`.
    **params
        The generator's parameters (see each generator); unknown names raise ``ValueError``.

    Returns
    -------
    numpy.ndarray
        Heights ``h[y, x]``, shape ``(ny, nx)``, float64.
    """
    allowed = generator_params(kind)
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValueError(
            f"unknown parameter(s) {unknown} for heightfield generator {kind!r}; "
            f"allowed: {sorted(allowed)}"
        )
    rng = np.random.default_rng(rng)
    return GENERATORS[kind](resolution, rng=rng, **params)


# --- statistics ---------------------------------------------------------------------------------
def height_rms(h) -> float:
    """Root-mean-square height about the mean (``R_q``) of ``h`` (shape ``(ny, nx)``)."""
    a = np.asarray(h, dtype=np.float64)
    return float(np.sqrt(np.mean((a - a.mean()) ** 2)))


def autocorrelation_length(h, *, dx: float = 1.0) -> float:
    """The contract's ``autocorrelation_length`` of a periodic heightfield (see
    :func:`ndf2hf.statistics.autocorrelation_length`, its one home)."""
    from .statistics import autocorrelation_length as acl

    return acl(h, dx=dx, periodic=True)
