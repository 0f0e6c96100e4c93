"""The report's section on runs against measured surfaces (param ``target.name`` = ``measured``).

For the best run (lowest finite ``best_mse``, then run id) of each (measured file, strategy) pair,
at most :data:`MAX_RUNS` of them (sorted by file, then strategy), it downloads the synthesized tile
(``heightfield.npy``), the detrended measurement (``target_heightfield.npy``, NaN where points are
missing) and the two NDF tables, and computes with the core's functions
(:mod:`ndf2hf.statistics`) the ISO 25178 areal parameters, radially averaged PSDs and
autocorrelations of both: the measurement as an open (non-periodic) surface with its missing
points skipped, the tile as periodic when the run's ``boundary`` is ``periodic``.

Both surfaces are taken at the run's ``dx``/``dy`` (the output spacing, which is the measurement's
own unless the run overrode ``dx``) and lengths are in the run's ``unit`` tag.

Outputs: one figure per run (:func:`measured_figure`), a table per run (areal parameters of both
side by side) and the rows of ``measured.csv`` (:data:`CSV_COLUMNS`).
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .report_data import Run

logger = logging.getLogger(__name__)

#: At most this many runs are shown (one per (file, strategy) pair).
MAX_RUNS = 4
#: The areal parameters, in this order, and their unit (``"L"``: the unit of length).
PARAMETERS = (("Sq", "L"), ("Ssk", ""), ("Sku", ""), ("Sdq", ""), ("Sdr", ""), ("Sal", "L"), ("Str", ""))
METRICS = ("psd_log_rmse", "autocorrelation_length", "target_autocorrelation_length", "heldout_rel_error")
CSV_COLUMNS = (["run_id", "file", "strategy", "unit"]
               + [f"{side}_{p}" for p, _ in PARAMETERS for side in ("measurement", "tile")] + list(METRICS))
ARTIFACTS = ("heightfield.npy", "target_heightfield.npy", "target_ndf.csv", "measured_ndf.csv")


@dataclass
class MeasuredView:
    """One shown run: its surfaces' statistics and what the templates need."""

    run: Run
    file: str
    unit: str
    dx: float
    dy: float
    periodic: bool
    measurement: np.ndarray
    tile: np.ndarray
    target_ndf: object
    tile_ndf: object
    measurement_params: dict[str, float]
    tile_params: dict[str, float]
    figure: object = None
    table: object = None

    def csv_row(self) -> list:
        r = self.run
        cells = [r.run_id, self.file, r.strategy, self.unit]
        for p, _ in PARAMETERS:
            cells += [self.measurement_params.get(p), self.tile_params.get(p)]
        return cells + [r.metric(m) for m in METRICS]


def is_measured(r: Run) -> bool:
    return r.target == "measured"


def _param(r: Run, key: str, default: str = "") -> str:
    return dict(r.set_key).get(key, r.options.get(key, default))


def pick(runs, max_runs: int = MAX_RUNS) -> tuple[list[Run], int]:
    """The best run of each (file, strategy) pair of the measured runs, at most ``max_runs`` of
    them, and the number of pairs left out."""
    groups: dict[tuple[str, str], list[Run]] = {}
    for r in runs:
        if is_measured(r):
            groups.setdefault((_param(r, "target.path"), r.strategy), []).append(r)
    best = []
    for key in sorted(groups):
        finite = [r for r in groups[key] if math.isfinite(r.metric("best_mse"))]
        if finite:
            best.append(min(finite, key=lambda r: (r.metric("best_mse"), r.run_id)))
    return best[:max_runs], max(0, len(best) - max_runs)


def load(uri: str, r: Run, tmp: Path, cache: dict | None = None) -> MeasuredView | None:
    """Download the run's arrays and NDFs and compute both surfaces' areal parameters; None (and a
    warning) when an artifact is missing. ``cache`` keeps a measurement's parameters for the next
    run on the same one (same heights and spacing)."""
    import ndf2hf
    from ndf2hf.statistics import areal_parameters

    from . import tracking

    try:
        paths = {a: tracking.download_artifact(uri, r.run_id, a, tmp / r.run_id) for a in ARTIFACTS}
        tile = np.load(paths["heightfield.npy"], allow_pickle=False).astype(np.float64)
        meas = np.load(paths["target_heightfield.npy"], allow_pickle=False).astype(np.float64)
        tndf = ndf2hf.NDF.from_csv(paths["target_ndf.csv"])
        mndf = ndf2hf.NDF.from_csv(paths["measured_ndf.csv"])
    except Exception as e:  # noqa: BLE001 - a run without its artifacts is left out, not fatal
        logger.warning("measured run %s left out of the report: %s", r.run_id, e)
        return None
    dx = float(_param(r, "dx", "1.0"))
    dy_s = _param(r, "dy", "None")
    dy = dx if dy_s in ("", "None", "null") else float(dy_s)
    periodic = _param(r, "boundary") == "periodic"
    cache = {} if cache is None else cache
    # the measurement's own spacing (tags target_dx/target_dy; older runs: the tile's, equal by default)
    mdx = float(r.tags.get("target_dx", dx))
    mdy = float(r.tags.get("target_dy", dy))
    key = (hashlib.sha1(meas.tobytes()).hexdigest(), meas.shape, mdx, mdy)
    if key not in cache:
        cache[key] = areal_parameters(meas, dx=mdx, dy=mdy, periodic=False)
    return MeasuredView(
        run=r, file=os.path.basename(_param(r, "target.path")), unit=r.tags.get("unit", ""), dx=dx, dy=dy,
        periodic=periodic, measurement=meas, tile=tile, target_ndf=tndf, tile_ndf=mndf,
        measurement_params=dict(cache[key]),
        tile_params=areal_parameters(tile, dx=dx, dy=dy, periodic=periodic))


def spectra(v: MeasuredView, n_rings: int = 40) -> dict:
    """Radially averaged PSDs on common rings (from the lower of the two lowest wavenumbers to the
    Nyquist) and radially averaged autocorrelations, of the measurement and the tile."""
    from ndf2hf.statistics import METRIC_WINDOW, radial_acf, radial_psd

    sizes = [max(a.shape[1] * v.dx, a.shape[0] * v.dy) for a in (v.measurement, v.tile)]
    q_lo = 2.0 * np.pi / max(sizes)
    q_hi = np.pi / max(v.dx, v.dy)
    edges = np.geomspace(q_lo * 0.999, q_hi * 1.001, n_rings + 1)
    qm, cm = radial_psd(v.measurement, dx=v.dx, dy=v.dy, periodic=False, q_edges=edges, window=METRIC_WINDOW)
    qt, ct = radial_psd(v.tile, dx=v.dx, dy=v.dy, periodic=v.periodic, q_edges=edges)
    rm, am = radial_acf(v.measurement, dx=v.dx, dy=v.dy, periodic=False)
    rt, at = radial_acf(v.tile, dx=v.dx, dy=v.dy, periodic=v.periodic)
    return {"psd": ((qm, cm), (qt, ct)), "acf": ((rm, am), (rt, at))}


def table(v: MeasuredView):
    from .report_table import Table, fmt

    u = v.unit or "units of dx"
    rows = []
    for p, dim in PARAMETERS:
        a, b = v.measurement_params.get(p), v.tile_params.get(p)
        signed = p == "Ssk"  # a ratio of skewnesses says little
        ratio = (b / a if not signed and a is not None and b is not None and math.isfinite(a) and math.isfinite(b)
                 and a > 0 else None)
        rows.append([p, u if dim == "L" else "-", fmt(a), fmt(b), fmt(ratio)])
    a, b = v.run.metric("target_autocorrelation_length"), v.run.metric("autocorrelation_length")
    rows.append(["autocorrelation length (1/e)", u, fmt(a), fmt(b),
                 fmt(b / a) if math.isfinite(a) and math.isfinite(b) and a > 0 else ""])
    return Table(["parameter", "unit", "measurement", "synthesized tile", "tile / measurement"], rows, {0, 1})


def measured_figure(v: MeasuredView, tag: str):
    from . import plotting
    from .report_figures import Figure

    r = v.run
    fig = plotting.plot_measured_comparison(
        v.measurement, v.tile, dx=v.dx, dy=v.dy, unit=v.unit, target_ndf=v.target_ndf, tile_ndf=v.tile_ndf,
        spectra=spectra(v), acl=(r.metric("target_autocorrelation_length"), r.metric("autocorrelation_length")),
        title=f"{v.file}: {r.strategy}, run {r.run_id[:8]}")
    caption = (f"Run {r.run_id} ({r.strategy}, best_mse {r.metric('best_mse'):.4g}, psd_log_rmse "
               f"{r.metric('psd_log_rmse'):.3g}, heldout_rel_error {r.metric('heldout_rel_error'):.3g}). Top: the detrended measurement (grey: missing points; dashed: "
               f"the tile's size) and the synthesized tile on one colour scale, x and y in {v.unit or 'units of dx'}. "
               "Bottom: their NDFs over theta (summed over phi), radially averaged PSDs (log-log; the measurement "
               "Tukey-windowed as an open surface, as psd_log_rmse compares it) and radially averaged autocorrelations (dotted: 1/e; "
               "vertical lines: the autocorrelation lengths).")
    return Figure(f"measured_{tag}.png", f"{v.file}: {r.strategy}", plotting.to_png_bytes(fig), caption)


def measured_section(uri: str, runs, tmp: Path, max_runs: int = MAX_RUNS) -> tuple[list[MeasuredView], int]:
    """The shown runs (each with its figure and table) and the number of (file, strategy) pairs
    left out; ``([], 0)`` without measured runs."""
    chosen, left = pick(runs, max_runs)
    views, cache = [], {}
    for i, r in enumerate(chosen):
        v = load(uri, r, tmp, cache)
        if v is None:
            continue
        v.figure = measured_figure(v, f"{i + 1:02d}")
        v.table = table(v)
        views.append(v)
    return views, left


def write_measured_csv(out: Path, views) -> Path:
    from .report_data import write_csv

    return write_csv(out / "measured.csv", CSV_COLUMNS, [v.csv_row() for v in views])
