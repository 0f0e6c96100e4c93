"""The report's figures, per comparable set: median best-MSE curves with interquartile bands per
level (annealing moves and projection iterations on separate axes), the best heightfield per
strategy on one colour and z scale, and the NDF of the set's best run.

Curves are read for the runs shown only: at most ``per_level`` runs per level (an even,
deterministic pick over the level's runs sorted by run id), from the ``mse`` metric history.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import plotting
from .report_data import RunSet, axis_of

logger = logging.getLogger(__name__)


@dataclass
class Figure:
    """A figure written as ``DIR/<name>`` (PNG bytes kept for the HTML)."""

    name: str
    title: str
    png: bytes
    caption: str = ""


def _pick(runs, k: int):
    runs = sorted(runs, key=lambda r: r.run_id)
    if len(runs) <= k:
        return runs
    idx = np.unique(np.linspace(0, len(runs) - 1, k).round().astype(int))
    return [runs[i] for i in idx]


def curve_level(s: RunSet, runs) -> str:
    """The factor whose levels the curves of ``runs`` (one axis) show: strategy when several,
    else the first factor with several values among them, else strategy."""
    if len({r.strategy for r in runs}) > 1:
        return "strategy"
    for f in s.factors:
        if f != "strategy" and len({r.options.get(f) for r in runs if f in r.options}) > 1:
            return f
    return "strategy"


#: Curves show one level per configuration up to this many configurations on an axis, else
#: one per value of a factor (:func:`curve_level`).
MAX_CONFIG_LEVELS = 8


def short_config(run, factors) -> str:
    """``basic t0=0.1 step_size=0.2``: the run's strategy and its values of ``factors``."""
    parts = [run.strategy] + [f"{f.rsplit('.', 1)[-1]}={run.options[f]}" for f in factors
                              if f != "strategy" and f in run.options]
    return " ".join(parts)


def level_groups(s: RunSet, runs) -> dict[str, list]:
    """The levels of one axis' curves: configurations (runs that differ only by seed) when there
    are at most :data:`MAX_CONFIG_LEVELS`, else the values of :func:`curve_level`."""
    varying = [f for f in s.factors if f != "strategy"
               and len({r.options.get(f) for r in runs if f in r.options}) > 1]
    configs: dict[str, list] = {}
    for r in runs:
        configs.setdefault(short_config(r, varying), []).append(r)
    if len(configs) <= MAX_CONFIG_LEVELS:
        return configs
    f = curve_level(s, runs)
    groups: dict[str, list] = {}
    for r in runs:
        v = r.strategy if f == "strategy" else r.options.get(f)
        if v is not None:
            groups.setdefault(v if f == "strategy" else f"{f}={v}", []).append(r)
    return groups


def read_curve(client, run_id: str):
    hist = sorted(client.get_metric_history(run_id, "mse"), key=lambda m: (m.step, m.timestamp))
    return (np.array([m.step for m in hist], dtype=np.float64), np.array([m.value for m in hist], dtype=np.float64))


def curves_figure(s: RunSet, client, *, per_level: int, threshold: float, tag: str):
    panels = []
    shown = 0
    by_axis: dict[str, list] = {}
    for r in s.runs:
        by_axis.setdefault(axis_of(r.strategy), []).append(r)
    for axis in sorted(by_axis):
        runs = by_axis[axis]
        groups = level_groups(s, runs)
        levels = {}
        for name in sorted(groups):
            curves = []
            for r in _pick(groups[name], per_level):
                try:
                    steps, vals = read_curve(client, r.run_id)
                except Exception as e:  # noqa: BLE001 - a missing curve leaves a gap
                    logger.warning("no mse curve for run %s: %s", r.run_id, e)
                    continue
                if steps.size:
                    curves.append((steps, vals))
            shown += len(curves)
            if curves:
                levels[name] = curves
        if levels:
            panels.append((axis, levels))
    if not panels:
        return None
    fig = plotting.plot_median_curves(panels, threshold=threshold)
    return Figure(f"curves_{tag}.png", "Best MSE so far: median and interquartile band per level",
                  plotting.to_png_bytes(fig),
                  f"Running minimum of the logged mse curve; line = median, band = 25-75 % over the runs of a "
                  f"level (a configuration, or a factor's value when there are many; {shown} runs read, at most "
                  f"{per_level} per level). Annealing moves and projection "
                  f"iterations are on separate axes.")


def _best(runs):
    finite = [r for r in runs if np.isfinite(r.metric("best_mse"))]
    return min(finite, key=lambda r: (r.metric("best_mse"), r.run_id)) if finite else None


def heightfields_figure(s: RunSet, uri: str, tmp: Path, tag: str, max_panels: int = 6):
    from . import tracking

    fields = []
    ids = []
    for strat in s.strategies[:max_panels]:
        r = _best([r for r in s.runs if r.strategy == strat])
        if r is None:
            continue
        try:
            p = tracking.download_artifact(uri, r.run_id, "heightfield.npy", tmp / r.run_id)
            fields.append((np.load(p, allow_pickle=False), f"{strat}: run {r.run_id[:8]}\nbest MSE {r.metric('best_mse'):.4g}"))
            ids.append(r.run_id)
        except Exception as e:  # noqa: BLE001 - a missing artifact leaves a gap, not a failed report
            logger.warning("no heightfield.npy for run %s: %s", r.run_id, e)
    if not fields:
        return None
    dx = float(dict(s.key).get("dx", "1.0"))
    unit = s.runs[0].tags.get("unit", "")
    fig = plotting.plot_grid_3d(fields, dx=dx, ncols=min(3, len(fields)), shared=True, unit=unit)
    return Figure(f"heightfields_{tag}.png", "Best heightfield per strategy", plotting.to_png_bytes(fig),
                  "Green is low, red is high (as the seed paper's figures 7 and 9); one colour and z scale for all "
                  "panels; lengths in the unit of dx. Runs: " + ", ".join(ids) + ".")


def ndf_figure(s: RunSet, uri: str, tmp: Path, tag: str):
    from . import tracking

    r = _best(s.runs)
    if r is None:
        return None
    try:
        import ndf2hf

        tgt = ndf2hf.NDF.from_csv(tracking.download_artifact(uri, r.run_id, "target_ndf.csv", tmp / r.run_id))
        mea = ndf2hf.NDF.from_csv(tracking.download_artifact(uri, r.run_id, "measured_ndf.csv", tmp / r.run_id))
    except Exception as e:  # noqa: BLE001
        logger.warning("no NDF tables for run %s: %s", r.run_id, e)
        return None
    caption = plotting.GGX_CAPTION if r.target == "ggx" else "auto"
    fig = plotting.plot_ndf(tgt, mea, mse=r.metric("best_mse"), title=f"best run {r.run_id} ({r.strategy})",
                            caption=caption)
    return Figure(f"ndf_{tag}.png", "NDF of the best run", plotting.to_png_bytes(fig),
                  f"Run {r.run_id}: target (filled) and measured (outline), residual below.")


def set_figures(s: RunSet, uri: str, client, tmp: Path, tag: str, *, per_level: int, threshold: float):
    figs = [curves_figure(s, client, per_level=per_level, threshold=threshold, tag=tag),
            heightfields_figure(s, uri, tmp, tag), ndf_figure(s, uri, tmp, tag)]
    return [f for f in figs if f is not None]
