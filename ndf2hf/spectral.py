"""Spectral solver: match the target's power spectrum and its NDF together.

Alternating projections between two sets of heightfields:

1. **spectrum**: keep the phases of ``FFT(h)`` and impose the target's power spectral density
   magnitude (radially averaged), scaled so that the mean squared gradient of ``h`` is kept;
2. **NDF**: rank-match the facet slopes to the target (as :func:`ndf2hf.projection.project` does:
   a measured target's own facets, or the analytic distribution) and integrate back by least squares.

The start is a Gaussian random field with the target spectrum (random phases from ``rng``). Every
alternation ends with the NDF step; after the last, ``polish_steps`` plain NDF projections follow
(the projection keeps the rank order, hence the texture, of its start). The result is the iterate
with the lowest NDF loss.

**The autocorrelation length** (``acl_rings``): the lowest wavenumbers of a tile (``|k| <
acl_rings`` in grid units, below the band where a measurement's windowed PSD is resolved and where
:func:`ndf2hf.statistics.psd_log_rmse` compares) are the least determined part of the target
spectrum, and they set the autocorrelation length. Their power is raised by one factor, found by
bisection within ``[1, acl_max_scale]``, so that the imposed spectrum's periodic autocorrelation
length equals the target's (zero-padded, missing-point aware for a measurement), or comes as close
as that range allows. Only raised: a tile's circular autocorrelation falls faster than a
measurement's zero-padded one (the bias this corrects), and the NDF steps shorten it further (sur-2
at its own size: a spectrum 50 % too long gives a tile 6 % short; lowered to the target's, 92 % short). A tile cannot hold any correlation length: all power at
``|k| = 1`` gives at most about 0.28 of the tile side, and well before that the spectrum is no
longer the target's.

**The radially averaged PSD** (``ring_match``, ``ring_passes``, ``ring_gain``): a measured
target's spectrum is rescaled ring by ring over the rings :func:`ndf2hf.statistics.psd_log_rmse`
compares (:func:`match_rings`), so that a tile with it has the measurement's ring means, its
anisotropy kept within each ring (on another grid an anisotropic spectrum's few strong modes fall
into other rings: plu-1). The NDF steps then reshape the spectrum again, the polish most (sur-2:
PSD error 0.09 after the alternations, 0.15 after the polish); so after the polish,
``ring_passes`` passes each multiply the imposed spectrum per ring by the result's own ring error
(ratio of the measurement's ring mean to the result's) to the power ``ring_gain``, impose it on the
result once and polish again; the result is the last pass's best iterate by NDF loss.

**Measurements stored in coarse height steps** (:mod:`ndf2hf.lattice`): when the target's edge
differences lie on a height lattice of quantum ``q`` and its RMS edge difference is at most
``lattice_max_levels`` quanta (a periodic output only), the best iterate is put on the same lattice
(shifted by the removed plane's slope) and single heights are moved by one quantum while that
brings the tile's facet count per lattice slope pair closer to the measurement's
(``lattice_sweeps`` greedy sweeps, after ``lattice_anneal_sweeps`` annealed ones, none by default
here). The measured NDF of such a file is a sum of spikes that no
smooth surface follows at fine bins; on the lattice the tile has the same spikes.

The target spectrum of a measured (or heightfield) target at its own spacing, at least as large as
the output: its 2-D periodogram at exactly the output grid's wavenumbers (tiles of the output
shape, averaged: Welch's method), plain at the lowest wavenumbers (which set the autocorrelation
length) and Hann-windowed above (free of the tile edges' leakage), so its anisotropy and
autocorrelation carry over; at another spacing or a larger output, its
radially averaged PSD (:func:`ndf2hf.statistics.radial_psd`, Hann-windowed for a measurement),
interpolated in log-log onto the output grid's wavenumbers (flat below the lowest it resolves, the
end power law above its Nyquist). An analytic target has no spectrum, so the model is used: Gaussian autocorrelation
``exp(-r^2 / l^2)`` with ``l = correlation_length`` cells (``C(q) ~ exp(-q^2 l^2 / 4)``), or, with
``hurst`` H, self-affine ``C(q) ~ (1 + (q l)^2)^-(1 + H)`` (rolled off below ``1 / l``).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from .annealing import normalize_rng, resolve_target
from .geometry import check_boundary, check_heightfield, facet_slopes, resolve_spacing
from .metrics import mse
from .ndf import NDF, measure_ndf, uniform_edges
from .options import CommonOptions, ProjectionOptions, check_float
from .projection import edge_targets, fast_ndf, integrate, make_matcher
from .threads import max_threads
from .result import CallbackState, History, SynthesisResult
from .statistics import (METRIC_RINGS, METRIC_WINDOW, autocorrelation_length, detrend, metric_ring_edges,
                         psd_log_rmse, radial_psd)
from .lattice import lattice_for, snap_to_lattice

logger = logging.getLogger(__name__)

__all__ = ["SpectralOptions", "match_rings", "metric_rings", "ring_log_ratio", "spectral", "target_psd"]



@dataclass(frozen=True)
class SpectralOptions:
    """The spectral solver's own options (one default each).

    Attributes:
        alternations: maximum alternations (spectrum step then NDF step).
        correlation_length: cells; the Gaussian (or self-affine roll-off) model for analytic targets.
        hurst: None for the Gaussian model, else the Hurst exponent (0, 1] of a self-affine one.
        ndf_steps: NDF projections (rank match + integrate) per alternation.
        polish_steps: NDF projections after the last alternation (from its iterate), which pin the
            NDF down while the start's spectrum, hence texture, survives.
        rtol, patience: stop when the NDF loss improved by less than ``rtol`` (relative) for
            ``patience`` alternations in a row.
        empirical_sectors: azimuth runs when matching a measured target's facets with phi bins.
        psd_rings: log-spaced rings of the target's radially averaged PSD (other spacing or size).
        plain_rings: ``|k|`` (grid index units) up to which a measurement's plain periodogram is
            used, blended into the Hann-windowed one up to twice that (see :func:`target_psd`).
        theta_res_deg, phi_sectors_fine, stretched_sectors: as for the projection solver.
        acl_rings: ``|k|`` (grid index units) below which the target spectrum's power is scaled to
            give the target's autocorrelation length (module docstring); 0: the spectrum as estimated.
        acl_max_scale: the largest factor that power may be raised by.
        ring_match: rescale a measured target spectrum ring by ring so that the tile's radially
            averaged PSD is the measurement's as :func:`ndf2hf.statistics.psd_log_rmse` takes it
            (:func:`match_rings`); False: the spectrum as estimated (and no ring passes).
        ring_passes: after the alternations and polish, passes that correct the imposed spectrum
            by the result's own ring error (module docstring); 0: none.
        ring_gain: the fraction (0, 1] of the result's log ring error each pass corrects.
        lattice_max_levels: put a periodic output on the target's height lattice (module docstring)
            when the target's RMS edge difference is at most this many height quanta; 0: never.
        lattice_sweeps: at most this many greedy one-quantum sweeps on the lattice.
        lattice_anneal_sweeps, lattice_t_start, lattice_t_end: the annealed sweeps before them, as
            for the projection solver (:class:`~ndf2hf.options.ProjectionOptions`), but none by
            default: they randomise heights by a quantum here and there, which on plu-1 (1.4 quanta
            per RMS edge difference) is white roughness that took its PSD error from 0.07 to 0.32,
            and the spectral solver's held-out errors meet their goal greedily.
    """

    alternations: int = 40
    correlation_length: float = 4.0
    hurst: float | None = None
    ndf_steps: int = 1
    rtol: float = 1e-4
    patience: int = 8
    empirical_sectors: int = ProjectionOptions.empirical_sectors  # the options it shares with projection
    psd_rings: int = 60
    plain_rings: float = 2.0
    polish_steps: int = 20
    theta_res_deg: float = ProjectionOptions.theta_res_deg
    phi_sectors_fine: int = ProjectionOptions.phi_sectors_fine
    stretched_sectors: int = ProjectionOptions.stretched_sectors
    acl_rings: float = 3.0
    acl_max_scale: float = 20.0
    ring_match: bool = True
    ring_passes: int = 3
    ring_gain: float = 0.5
    lattice_max_levels: float = ProjectionOptions.lattice_max_levels
    lattice_sweeps: int = ProjectionOptions.lattice_sweeps
    lattice_anneal_sweeps: int = 0  # not projection's default (see above)
    lattice_t_start: float = ProjectionOptions.lattice_t_start
    lattice_t_end: float = ProjectionOptions.lattice_t_end

    def __post_init__(self):
        for name in ("alternations", "polish_steps", "ndf_steps", "patience", "empirical_sectors", "psd_rings",
                     "phi_sectors_fine", "stretched_sectors", "lattice_sweeps", "ring_passes",
                     "lattice_anneal_sweeps"):
            v = getattr(self, name)
            lo = 0 if name in ("alternations", "polish_steps", "lattice_sweeps", "ring_passes",
                               "lattice_anneal_sweeps") else 1
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        if not isinstance(self.ring_match, (bool, np.bool_)):
            raise ValueError(f"ring_match must be true or false, got {self.ring_match!r}")
        if isinstance(self.ring_gain, bool) or not isinstance(self.ring_gain, (int, float, np.number)) or not (
                0 < self.ring_gain <= 1):
            raise ValueError(f"ring_gain must be a number in (0, 1], got {self.ring_gain!r}")
        if isinstance(self.acl_max_scale, bool) or not isinstance(self.acl_max_scale, (int, float, np.number)) or not (
                math.isfinite(self.acl_max_scale) and self.acl_max_scale >= 1):
            raise ValueError(f"acl_max_scale must be a number >= 1, got {self.acl_max_scale!r}")
        for name in ("correlation_length", "theta_res_deg", "plain_rings"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not (
                    math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        for name in ("lattice_max_levels", "acl_rings"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a number >= 0, got {v!r}")
        check_float("lattice_t_start", self.lattice_t_start, lo=0, lo_open=True)
        check_float("lattice_t_end", self.lattice_t_end, lo=0, lo_open=True, hi=self.lattice_t_start)
        if not (isinstance(self.rtol, (int, float)) and not isinstance(self.rtol, bool) and 0 <= self.rtol < 1):
            raise ValueError(f"rtol must be in [0, 1), got {self.rtol!r}")
        if self.hurst is not None and (isinstance(self.hurst, bool) or not isinstance(
                self.hurst, (int, float, np.number)) or not (0.0 < self.hurst <= 1.0)):
            raise ValueError(f"hurst must be None or in (0, 1], got {self.hurst!r}")


_D = SpectralOptions()
_C = CommonOptions  # the common options' defaults


def _wavenumbers(shape, dx: float, dy: float) -> np.ndarray:
    ny, nx = shape
    qy = 2.0 * np.pi * np.fft.fftfreq(ny, dy)
    qx = 2.0 * np.pi * np.fft.fftfreq(nx, dx)
    return np.hypot(qy[:, None], qx[None, :])


def target_psd(target, shape, *, dx: float, dy: float, correlation_length: float = _D.correlation_length,
               hurst: float | None = _D.hurst, psd_rings: int = _D.psd_rings,
               plain_rings: float = _D.plain_rings) -> tuple[np.ndarray, str]:
    """The target's PSD shape on the output grid, ``(C, source)``: ``C`` of shape ``(ny, nx)`` in
    FFT order (``C[0, 0] = 0``; arbitrary overall scale) and ``source`` ``"measured"`` or ``"model"``.
    """
    q = _wavenumbers(shape, dx, dy)
    h_t = getattr(target, "heightfield", None)
    if h_t is not None:
        tdx = float(target.dx)
        tdy = float(getattr(target, "dy", tdx))
        periodic = getattr(target, "boundary", "open") == "periodic" and not np.isnan(h_t).any()
        if (np.isclose(tdx, dx, rtol=1e-9) and np.isclose(tdy, dy, rtol=1e-9)
                and h_t.shape[0] >= shape[0] and h_t.shape[1] >= shape[1]):
            if periodic:  # a periodic target has no edges to leak: its plain periodogram
                return _psd_tiles(h_t, shape, hann=False), "measured"
            return _psd_measured(h_t, shape, plain_rings), "measured"
        tny, tnx = h_t.shape
        lo = 2.0 * np.pi / max(tnx * tdx, tny * tdy) * (1.0 if periodic else 3.0)
        hi = np.pi / max(tdx, tdy)
        edges = np.geomspace(lo, hi, int(psd_rings) + 1)
        qc, c = radial_psd(h_t, dx=tdx, dy=tdy, periodic=periodic, q_edges=edges)
        ok = np.isfinite(c) & (c > 0)
        if ok.sum() >= 2:
            lq, lc = np.log(qc[ok]), np.log(c[ok])
            with np.errstate(divide="ignore"):
                x = np.log(np.where(q > 0, q, 1.0))
            out = np.interp(x, lq, lc)
            k = max(2, lq.size // 6)  # end power law from the last sixth of the rings
            slope = np.polyfit(lq[-k:], lc[-k:], 1)[0]
            out = np.where(x > lq[-1], lc[-1] + slope * (x - lq[-1]), out)
            out = np.exp(out)
            out[0, 0] = 0.0
            return out, "measured"
        logger.info("target PSD has fewer than 2 usable rings; using the model spectrum")
    ell = float(correlation_length) * dx
    if hurst is None:
        c = np.exp(-0.25 * (q * ell) ** 2)
    else:
        c = (1.0 + (q * ell) ** 2) ** (-(1.0 + float(hurst)))
    c[0, 0] = 0.0
    return c, "model"


def _psd_tiles(h_t: np.ndarray, shape, hann: bool = False, detrend_tiles: bool = True) -> np.ndarray:
    """The target's periodogram at exactly the output grid's wavenumbers: ``|FFT|^2`` of its tiles
    of the output shape (half-overlapping, each mean-removed, missing points at the mean), averaged
    (Welch's method without a window; one tile when the shapes agree). Shape ``shape``, FFT order,
    arbitrary scale, ``C[0, 0] = 0``."""
    import scipy.fft  # here, not at import: an annealing run never needs it

    ny, nx = shape
    tny, tnx = h_t.shape
    ys = sorted(set(list(range(0, tny - ny + 1, max(1, ny // 2))) + [tny - ny]))
    xs = sorted(set(list(range(0, tnx - nx + 1, max(1, nx // 2))) + [tnx - nx]))
    acc = np.zeros(shape)
    window = None
    if hann:
        window = np.outer(np.hanning(ny + 2)[1:-1], np.hanning(nx + 2)[1:-1])
    for y0 in ys:
        for x0 in xs:
            tile = h_t[y0:y0 + ny, x0:x0 + nx]
            ok = np.isfinite(tile)
            if detrend_tiles and ok.sum() >= 3:
                a = np.where(ok, detrend(tile, "plane"), 0.0)
            else:
                a = np.where(ok, tile - tile[ok].mean(), 0.0)
            if window is not None:
                a = a * window
            acc += np.abs(scipy.fft.fft2(a, workers=max_threads())) ** 2
    acc /= len(ys) * len(xs)
    acc[0, 0] = 0.0
    return acc


def _psd_measured(h_t: np.ndarray, shape, plain_rings: float) -> np.ndarray:
    """The output-grid PSD of a measurement: the plain tile periodogram (:func:`_psd_tiles`) at the
    lowest wavenumbers, whose power a window would blur away (it sets the autocorrelation length),
    and the Hann-windowed one above, free of the leakage of the tiles' edges (which the high
    wavenumbers would otherwise inherit as roughness); blended linearly in ``|k|`` (grid index
    units) between ``plain_rings`` and twice that. Normalised alike (the window's mean square)."""
    ny, nx = shape
    raw = _psd_tiles(h_t, shape, hann=False)
    win = np.outer(np.hanning(ny + 2)[1:-1], np.hanning(nx + 2)[1:-1])
    hann = _psd_tiles(h_t, shape, hann=True) / float(np.mean(win * win))
    k = np.hypot(np.fft.fftfreq(ny)[:, None] * ny, np.fft.fftfreq(nx)[None, :] * nx)
    t = np.clip((k - plain_rings) / plain_rings, 0.0, 1.0)
    return (1.0 - t) * raw + t * hann


def metric_rings(shape, target, *, dx: float, dy: float, periodic: bool = True,
                 n_rings: int = METRIC_RINGS) -> tuple[np.ndarray, np.ndarray] | None:
    """The rings :func:`ndf2hf.statistics.psd_log_rmse` compares an output of ``shape`` (spacing
    ``dx``, ``dy``) with the target over: ``(ring, want)``, ``ring`` an int array of ``shape`` (FFT
    order) holding each mode's ring (-1 below the band and at ``k = 0``, ``n_rings`` above it), and
    ``want`` the target's radially averaged PSD per ring, windowed as the metric does (NaN where a
    ring is empty). None when the target has no heightfield or the two share no band."""
    h_t = getattr(target, "heightfield", None)
    if h_t is None:
        return None
    tdx = float(target.dx)
    tdy = float(getattr(target, "dy", tdx))
    t_periodic = getattr(target, "boundary", "open") == "periodic" and not np.isnan(h_t).any()
    try:
        edges = metric_ring_edges(shape, dx, dy, h_t.shape, tdx, tdy, periodic=periodic,
                                  target_periodic=t_periodic, n_rings=n_rings)
    except ValueError:
        return None
    _, want = radial_psd(h_t, dx=tdx, dy=tdy, periodic=t_periodic, q_edges=edges, window=METRIC_WINDOW)
    q = _wavenumbers(shape, dx, dy)
    ring = np.searchsorted(edges, q, side="right") - 1
    ring[q == 0] = -1
    return ring, want


def ring_log_ratio(psd: np.ndarray, ring: np.ndarray, want: np.ndarray) -> np.ndarray | None:
    """Per ring of :func:`metric_rings`, ``log(want / mean of psd over the ring's modes)``; rings
    without a mode, power or target value take the value interpolated between their neighbours
    (constant beyond the first and last that have one). None when no ring has one."""
    n_rings = want.size
    inside = (ring >= 0) & (ring < n_rings)
    sums = np.bincount(ring[inside], weights=psd[inside], minlength=n_rings)
    counts = np.bincount(ring[inside], minlength=n_rings)
    ok = (counts > 0) & (sums > 0) & np.isfinite(want) & (want > 0)
    if not ok.any():
        return None
    log_f = np.full(n_rings, np.nan)
    log_f[ok] = np.log(want[ok]) - np.log(sums[ok] / counts[ok])
    idx = np.arange(n_rings)
    return np.interp(idx, idx[ok], log_f[ok])


def match_rings(psd: np.ndarray, target, *, dx: float, dy: float, periodic: bool = True,
                n_rings: int = METRIC_RINGS) -> tuple[np.ndarray, dict]:
    """``psd`` (FFT order, on the output grid at ``dx``, ``dy``; any overall scale) with the modes
    of each ring of :func:`ndf2hf.statistics.metric_ring_edges` (the rings
    :func:`ndf2hf.statistics.psd_log_rmse` compares a tile of this shape with the target over)
    multiplied by one factor per ring, so that a tile with ``|FFT|^2`` proportional to the result
    has the target's radially averaged PSD (:func:`ndf2hf.statistics.radial_psd`, the target
    windowed with :data:`~ndf2hf.statistics.METRIC_WINDOW` when it is not periodic) in every ring,
    up to one overall factor. Within a ring the shape (anisotropy) is kept. Why: an anisotropic
    spectrum (plu-1: 40-90 % of a ring's power on the ``k_y = 0`` line) has its power on a few
    modes, and a grid of another size puts a different share of those modes into the same narrow
    ring: a 256 tile's ring ``3.40 <= |k| < 3.85`` (grid units) holds no axis mode at all, the
    768 x 576 file's holds two of its 68, so the tile's ring mean is 1.5 decades low there and
    the next ring (with the axis mode ``|k| = 4``) 1.1 decades high, though the 2-D spectrum is
    the file's own. Rings without a tile mode or without target power take the factor
    interpolated (log) between their neighbours; modes below the band the lowest ring's factor,
    above it the highest's (so the autocorrelation fit that follows starts from a continuous
    spectrum). Returns ``(psd, info)``, info ``ring_factor_max``: the largest ring factor over the
    smallest (1: nothing to correct); ``psd`` unchanged, info empty, when the target has no
    heightfield or no common band."""
    rings = metric_rings(psd.shape, target, dx=dx, dy=dy, periodic=periodic, n_rings=n_rings)
    if rings is None:
        return psd, {}
    ring, want = rings
    log_f = ring_log_ratio(psd, ring, want)
    if log_f is None:
        return psd, {}
    log_f -= log_f.max()  # one overall factor is free: only lowered, never above the estimate
    factor = np.exp(log_f[np.clip(ring, 0, n_rings - 1)])
    out = psd * factor
    out[0, 0] = psd[0, 0]
    ratio = float(np.exp(log_f.max() - log_f.min()))
    logger.debug("ring factors span x %.4g over %d rings", ratio, n_rings)
    return out, {"ring_factor_max": ratio}


def spectrum_acl(psd: np.ndarray, dx: float, dy: float) -> float:
    """The periodic autocorrelation length of any tile whose ``|FFT|^2`` is ``psd`` (FFT order,
    symmetric): that of the zero-phase field ``ifft2(sqrt(psd))``."""
    import scipy.fft  # here, not at import: an annealing run never needs it

    h = scipy.fft.ifft2(np.sqrt(psd), workers=max_threads()).real
    return autocorrelation_length(h, dx=dx, dy=dy, periodic=True)


def fit_low_power(psd: np.ndarray, target, *, dx: float, dy: float, acl_rings: float,
                  max_scale: float = _D.acl_max_scale, steps: int = 40) -> tuple[np.ndarray, dict]:
    """``psd`` with its power at ``0 < |k| < acl_rings`` (grid index units) scaled by the factor
    (bisection over ``log10`` within ``[1, max_scale]``) that makes :func:`spectrum_acl` the target's
    autocorrelation length; the factor that gets closest when none reaches it. Returns
    ``(psd, info)``, info ``acl_scale`` and ``acl_target`` (length unit of ``dx``)."""
    h_t = target.heightfield
    periodic = getattr(target, "boundary", "open") == "periodic" and not np.isnan(h_t).any()
    lt = autocorrelation_length(h_t, dx=float(target.dx), dy=float(getattr(target, "dy", target.dx)),
                                periodic=periodic)
    ny, nx = psd.shape
    k = np.hypot(np.fft.fftfreq(ny)[:, None] * ny, np.fft.fftfreq(nx)[None, :] * nx)
    low = (k > 0) & (k < acl_rings)
    if not (math.isfinite(lt) and low.any()):
        return psd, {}

    def scaled(s):
        return np.where(low, psd * 10.0 ** s, psd)

    def acl(s):
        v = spectrum_acl(scaled(s), dx, dy)
        return v if math.isfinite(v) else math.inf  # never below 1/e: longer than the tile holds

    hi = math.log10(float(max_scale))
    lo = 0.0  # only ever raised: see the module docstring
    if acl(hi) < lt:
        s = hi
    elif acl(lo) > lt:
        s = lo
    else:
        for _ in range(int(steps)):
            mid = 0.5 * (lo + hi)
            if acl(mid) < lt:
                lo = mid
            else:
                hi = mid
        s = 0.5 * (lo + hi)
    logger.debug("low-wavenumber power x %.4g for the autocorrelation length %.6g", 10.0 ** s, lt)
    return scaled(s), {"acl_scale": float(10.0 ** s), "acl_target": float(lt)}


def _grad_power(H: np.ndarray, q2: np.ndarray) -> float:
    return float(np.sum(q2 * np.abs(H) ** 2))


def _impose_psd(h: np.ndarray, amp: np.ndarray, q2: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``h`` with ``|FFT(h)|`` replaced by ``amp`` (scaled to keep the gradient power), phases kept."""
    import scipy.fft  # here, not at import: an annealing run never needs it

    H = scipy.fft.fft2(h, workers=max_threads())
    mag = np.abs(H)
    zero = mag == 0.0
    phase = np.where(zero, np.exp(2j * np.pi * rng.random(H.shape)), H / np.where(zero, 1.0, mag))
    target = amp * phase
    p_t = _grad_power(target, q2)
    if p_t > 0:
        target *= math.sqrt(_grad_power(H, q2) / p_t)
    target[0, 0] = H[0, 0]
    return scipy.fft.ifft2(target, workers=max_threads()).real


def _psd_error_or_nan(*args, **kwargs) -> float:
    try:
        return psd_log_rmse(*args, **kwargs)
    except ValueError:  # no common band (a tiny output)
        return math.nan


def spectral(
    target,
    *,
    strategy: str = "spectral",
    resolution: int | tuple[int, int] = _C.resolution,
    x0=None,
    boundary: str = _C.boundary,
    dx: float | None = _C.dx,
    dy: float | None = _C.dy,
    theta_bins: int = _C.theta_bins,
    phi_bins: int = _C.phi_bins,
    theta_max: float = _C.theta_max,
    theta_edges=None,
    phi_edges=None,
    alternations: int = _D.alternations,
    correlation_length: float = _D.correlation_length,
    hurst: float | None = _D.hurst,
    ndf_steps: int = _D.ndf_steps,
    rtol: float = _D.rtol,
    patience: int = _D.patience,
    empirical_sectors: int = _D.empirical_sectors,
    psd_rings: int = _D.psd_rings,
    plain_rings: float = _D.plain_rings,
    polish_steps: int = _D.polish_steps,
    theta_res_deg: float = _D.theta_res_deg,
    phi_sectors_fine: int = _D.phi_sectors_fine,
    stretched_sectors: int = _D.stretched_sectors,
    acl_rings: float = _D.acl_rings,
    acl_max_scale: float = _D.acl_max_scale,
    ring_match: bool = _D.ring_match,
    ring_passes: int = _D.ring_passes,
    ring_gain: float = _D.ring_gain,
    lattice_max_levels: float = _D.lattice_max_levels,
    lattice_sweeps: int = _D.lattice_sweeps,
    lattice_anneal_sweeps: int = _D.lattice_anneal_sweeps,
    lattice_t_start: float = _D.lattice_t_start,
    lattice_t_end: float = _D.lattice_t_end,
    tolerance: float = _C.tolerance,
    time_budget_s: float | None = _C.time_budget_s,
    record_points: int = _C.record_points,
    rng=None,
    callback=None,
) -> SynthesisResult:
    """Synthesise a heightfield matching the target's NDF and power spectrum (module docstring).

    Args:
        target: a target object (measured, heightfield, analytic, tabulated) or an NDF.
        resolution: points per side, or ``(ny, nx)``; ignored with ``x0``.
        x0: optional starting heightfield instead of the random field with the target spectrum.
        boundary: ``"periodic"`` (the spectrum step is exact) or ``"open"``.
        dx, dy: output spacing. ``dx`` None: the target's own ``dx`` and (``dy`` None) ``dy`` (a
            measured target's, a heightfield target's ``dx``), else 1; ``dy`` None otherwise: ``dx``.
        theta_bins, phi_bins, theta_max, theta_edges, phi_edges: the loss binning.
        alternations, correlation_length, hurst, ndf_steps, rtol, patience, empirical_sectors,
            psd_rings, plain_rings, theta_res_deg, phi_sectors_fine, stretched_sectors,
            acl_rings, acl_max_scale, ring_match, ring_passes, ring_gain, lattice_max_levels,
            lattice_sweeps, lattice_anneal_sweeps, lattice_t_start, lattice_t_end: see
            :class:`SpectralOptions`.
        tolerance: stop once the NDF loss (``mse``) is at most this.
        time_budget_s, record_points, rng, callback: as for the other solvers (``callback`` gets a
            :class:`~ndf2hf.result.CallbackState` after every alternation; True stops).

    Returns:
        :class:`~ndf2hf.result.SynthesisResult`; ``info`` holds ``matching``, ``psd_source``, ``dx``,
        ``dy``, ``psd_log_rmse`` (of the result against the target's heightfield, when it has one)
        and, when the output was put on the target's height lattice, ``lattice_quantum`` and
        ``lattice_moves``.
    """
    import scipy.fft  # here, not at import: an annealing run never needs it

    opts = SpectralOptions(alternations=alternations, correlation_length=correlation_length, hurst=hurst,
                           ndf_steps=ndf_steps, rtol=rtol, patience=patience,
                           empirical_sectors=empirical_sectors, psd_rings=psd_rings, plain_rings=plain_rings,
                           polish_steps=polish_steps,
                           theta_res_deg=theta_res_deg, phi_sectors_fine=phi_sectors_fine,
                           stretched_sectors=stretched_sectors, acl_rings=acl_rings, acl_max_scale=acl_max_scale,
                           ring_match=ring_match, ring_passes=ring_passes, ring_gain=ring_gain,
                           lattice_max_levels=lattice_max_levels,
                           lattice_sweeps=lattice_sweeps, lattice_anneal_sweeps=lattice_anneal_sweeps,
                           lattice_t_start=lattice_t_start, lattice_t_end=lattice_t_end)
    boundary = check_boundary(boundary)
    dx, dy = resolve_spacing(target, dx, dy)
    rng = normalize_rng(rng)
    if theta_edges is None and float(theta_max) != 90.0:
        theta_edges = uniform_edges(theta_bins, phi_bins, theta_max=theta_max)[0]
    loss_ndf = resolve_target(target, theta_bins=theta_bins, phi_bins=phi_bins,
                              theta_edges=theta_edges, phi_edges=phi_edges)
    if x0 is None:
        shape = (int(resolution), int(resolution)) if np.isscalar(resolution) else tuple(int(r) for r in resolution)
        if len(shape) != 2 or min(shape) < 2:
            raise ValueError(f"resolution must be at least 2 points per side, got {resolution!r}")
    else:
        shape = check_heightfield(x0, name="starting heightfield").shape
    ndf_target = target if not isinstance(target, NDF) else loss_ndf
    mode, match = make_matcher(ndf_target, loss_ndf, theta_res_deg=opts.theta_res_deg,
                               phi_sectors_fine=opts.phi_sectors_fine, stretched_sectors=opts.stretched_sectors,
                               empirical_sectors=opts.empirical_sectors)
    psd, psd_source = target_psd(target, shape, dx=dx, dy=dy, correlation_length=opts.correlation_length,
                                 hurst=opts.hurst, psd_rings=opts.psd_rings, plain_rings=opts.plain_rings)
    acl_info = {}
    if psd_source == "measured" and opts.ring_match:
        psd, match_info = match_rings(psd, target, dx=dx, dy=dy, periodic=boundary == "periodic")
        acl_info.update(match_info)
    if psd_source == "measured" and opts.acl_rings > 0:
        psd, fit_info = fit_low_power(psd, target, dx=dx, dy=dy, acl_rings=opts.acl_rings,
                                      max_scale=opts.acl_max_scale)
        acl_info.update(fit_info)
    amp = np.sqrt(psd)
    q2 = _wavenumbers(shape, dx, dy) ** 2
    if x0 is None:
        noise = scipy.fft.fft2(rng.standard_normal(shape), workers=max_threads())
        h = scipy.fft.ifft2(amp * noise, workers=max_threads()).real
    else:
        h = check_heightfield(x0, name="starting heightfield").copy()

    def ndf_step(h):
        for _ in range(opts.ndf_steps):
            sx, sy = facet_slopes(h, boundary=boundary, dx=dx, dy=dy)
            mx, my = match(sx, sy)
            u, v = edge_targets(mx, my, shape, boundary, dx, dy)
            h = integrate(u, v, shape, boundary, mean=float(h.mean()))
        return h

    def loss_of(h):
        return mse(fast_ndf(h, loss_ndf.theta_edges, loss_ndf.phi_edges, boundary, dx, dy), loss_ndf)

    lattice_info = {}
    ring_info = {}
    t_start = time.perf_counter()
    h = ndf_step(h)
    loss = loss_of(h)
    initial = loss
    best, best_h = loss, h.copy()
    its, losses, bests = [0], [loss], [loss]
    status, message = "max_iterations", f"reached {opts.alternations} spectral alternations"
    stall = 0
    k = 0
    try:
        while k < opts.alternations:
            if best <= tolerance:
                status, message = "converged", f"loss {best:.6g} <= tolerance {tolerance:g}"
                break
            h = ndf_step(_impose_psd(h, amp, q2, rng))
            k += 1
            loss = loss_of(h)
            stall = stall + 1 if loss > best * (1.0 - opts.rtol) else 0
            if loss < best:
                best, best_h = loss, h.copy()
            its.append(k)
            losses.append(loss)
            bests.append(best)
            elapsed = time.perf_counter() - t_start
            logger.debug("spectral %d: mse %.6g", k, loss)
            snap = (lambda b=best_h: {"best_h": b.copy()})
            if callback is not None and callback(CallbackState(k, opts.alternations, loss, best, 0.0, k, elapsed,
                                                               "spectral", snapshot=snap)):
                status, message = "callback", f"stopped by callback after {k} alternations"
                break
            if stall >= opts.patience:
                status, message = "converged", f"loss stalled (rtol {opts.rtol:g}) after {k} alternations"
                break
            if time_budget_s is not None and elapsed >= time_budget_s:
                status, message = "time_budget", f"time budget {time_budget_s:g} s used after {k} alternations"
                break
        for j in range(opts.polish_steps if status not in ("callback", "time_budget") else 0):
            h = ndf_step(h)
            loss = loss_of(h)
            if loss < best:
                best, best_h = loss, h.copy()
            its.append(k + j + 1)
            losses.append(loss)
            bests.append(best)
        rings = (metric_rings(shape, target, dx=dx, dy=dy, periodic=boundary == "periodic")
                 if psd_source == "measured" and opts.ring_match and opts.ring_passes > 0
                 and status not in ("callback", "time_budget") else None)
        if rings is not None:
            ring, want = rings
            band = (ring >= 0) & (ring < want.size)
            ring_of = np.clip(ring, 0, want.size - 1)
            c_scale = dx * dy / (shape[0] * shape[1])  # |FFT|^2 -> the tile's PSD (psd_2d, periodic)
            log_c = np.zeros(want.size)
            done = 0
            for _ in range(opts.ring_passes):
                err = ring_log_ratio(c_scale * np.abs(scipy.fft.fft2(best_h, workers=max_threads())) ** 2,
                                     ring, want)
                if err is None:
                    break
                log_c = log_c + opts.ring_gain * err
                amp_p = np.sqrt(psd * np.where(band, np.exp(log_c[ring_of]), 1.0))
                h = ndf_step(_impose_psd(best_h, amp_p, q2, rng))
                pass_best, pass_h = loss_of(h), h.copy()
                for _ in range(opts.polish_steps):
                    h = ndf_step(h)
                    loss = loss_of(h)
                    if loss < pass_best:
                        pass_best, pass_h = loss, h.copy()
                best, best_h = pass_best, pass_h  # this pass's best, though its NDF loss may be higher
                its.append(its[-1] + 1 + opts.polish_steps)
                losses.append(best)
                bests.append(best)
                done += 1
                logger.debug("ring pass %d: mse %.6g", done, best)
            ring_info = {"ring_passes": done}
        lat = (lattice_for(target, max_levels=opts.lattice_max_levels, boundary=boundary, dx=dx, dy=dy)
               if status not in ("callback", "time_budget") else None)
        if lat is not None:
            best_h, lattice_info = snap_to_lattice(
                best_h, lat, sweeps=opts.lattice_sweeps, rng=rng, dx=dx, dy=dy,
                anneal_sweeps=opts.lattice_anneal_sweeps, t_start=opts.lattice_t_start, t_end=opts.lattice_t_end,
                sectors=1 if loss_ndf.phi_bins == 1 else opts.phi_sectors_fine)
            best = loss_of(best_h)
            its.append(its[-1] + 1)
            losses.append(best)
            bests.append(best)
            message += f"; on the target's height lattice (quantum {lat.q:.6g}, {lattice_info['lattice_moves']} moves)"
    except KeyboardInterrupt:
        status, message = "interrupted", f"interrupted after {k} alternations"
    wall = time.perf_counter() - t_start
    n = len(its)
    step = max(1, math.ceil(n / max(1, int(record_points))))
    sel = np.unique(np.concatenate([np.arange(0, n, step), [n - 1]]))
    hist = History(np.asarray(its)[sel], np.asarray(losses)[sel], np.asarray(bests)[sel],
                   np.zeros(sel.size), np.ones(sel.size))
    info = {"matching": mode, "psd_source": psd_source, "dx": dx, "dy": dy, **acl_info, **ring_info, **lattice_info}
    h_t = getattr(target, "heightfield", None)
    if h_t is not None:
        info["psd_log_rmse"] = _psd_error_or_nan(
            best_h, h_t, dx, dy, periodic=boundary == "periodic", target_dx=float(target.dx),
            target_dy=float(getattr(target, "dy", target.dx)),
            target_periodic=getattr(target, "boundary", "open") == "periodic" and not np.isnan(h_t).any())
    return SynthesisResult(
        heightfield=best_h, initial_loss=float(initial),
        loss=mse(measure_ndf(best_h, theta_edges=loss_ndf.theta_edges, phi_edges=loss_ndf.phi_edges,
                             boundary=boundary, dx=dx, dy=dy), loss_ndf),
        n_iters=k, n_accepted=k, history=hist, message=message, success=status != "interrupted",
        status=status, wall_time_s=wall, strategy=strategy, info=info,
    )
