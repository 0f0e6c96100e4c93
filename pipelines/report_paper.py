"""The seed paper's results beside ours at the same settings.

The paper (``/work/shared/seed-paper.txt``, section 3) runs one 8x8 random target (open boundary,
9 theta bins of 10 degrees, flat start) with the settings of the presets ``experiment=paper_basic``,
``paper_theta``, ``paper_phi`` and ``paper_final``; it states MSE numbers only for the final runs
(start 1454, last iteration 1.55, best 0.65) and describes the others by their figures. Our rows
add ``tuned`` and ``projection`` on the same problem.

A run counts for a preset when its tag ``experiment_preset`` names it, or (older runs) when its
params equal the preset's settings (strategy, iterations, step size, schedule, resolution,
boundary, bins, target).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from .report_data import Run, stats

CONF_DIR = Path(__file__).resolve().parent.parent / "conf" / "experiment"

#: What the paper reports per preset: (figure, initial MSE, best MSE, words).
PAPER = {
    "paper_basic": ("fig. 4", None, None, "measured NDF flat: the surface barely changes (no MSE stated)"),
    "paper_theta": ("fig. 5", None, None, "a significant improvement over basic, not a match (no MSE stated)"),
    "paper_phi": ("fig. 6-7", None, None, "further from the target than theta (no MSE stated)"),
    "paper_final": ("fig. 8-9", 1454.0, 0.65, "best of a few runs; 1.55 at the last iteration"),
    "tuned": ("-", None, None, "not in the paper: our tuned settings, at most 5000 moves"),
    "projection": ("-", None, None, "not in the paper: rank matching + integration"),
}
#: The problem every row shares.
COMMON = {"resolution": "8", "boundary": "open", "ndf.theta_bins": "9", "ndf.phi_bins": "1",
          "target.name": "heightfield"}


def preset_settings(name: str) -> dict[str, str] | None:
    """The flattened params a preset pins (from ``conf/experiment/NAME.yaml``), as strings."""
    if name == "projection":
        return {"strategy.name": "projection", **COMMON}
    path = CONF_DIR / f"{name}.yaml"
    if not path.is_file():
        return None
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(OmegaConf.load(path))
    out = dict(COMMON)
    for d in cfg.get("defaults", []):
        if isinstance(d, dict):
            for k, v in d.items():
                k = k.replace("override ", "").strip().lstrip("/")
                if k in ("strategy", "schedule", "target"):
                    out[f"{k}.name"] = str(v)
    for k, v in cfg.items():
        if k == "defaults":
            continue
        if isinstance(v, dict):
            for k2, v2 in v.items():
                out[f"{k}.{k2}"] = str(v2)
        else:
            out[k] = str(v)
    return out


def _equal(a: str, b: str) -> bool:
    try:
        return math.isclose(float(a), float(b), rel_tol=1e-12)
    except (TypeError, ValueError):
        return str(a) == str(b)


def matches(run: Run, settings: dict[str, str]) -> bool:
    params = {**dict(run.set_key), **run.options, "strategy.name": run.strategy}
    return all(k in params and _equal(params[k], v) for k, v in settings.items())


@dataclass
class PaperRow:
    preset: str
    settings: str
    figure: str
    paper_initial: float | None
    paper_best: float | None
    paper_note: str
    n: int
    initial_median: float
    best_median: float
    best_q1: float
    best_q3: float
    ratio_median: float
    wall_median: float
    run_ids: list[str]


def _describe(settings: dict[str, str]) -> str:
    keys = ["strategy.name", "iterations", "step_size", "schedule.t0", "schedule.gamma"]
    short = {"strategy.name": "", "iterations": "it ", "step_size": "step ", "schedule.t0": "T0 ",
             "schedule.gamma": "gamma "}
    return ", ".join(f"{short[k]}{settings[k]}" for k in keys if k in settings)


def paper_rows(runs: list[Run]) -> list[PaperRow]:
    """One row per preset that has runs in the selection (the paper's final row always)."""
    rows = []
    for preset, (fig, p_init, p_best, note) in PAPER.items():
        settings = preset_settings(preset)
        if settings is None:
            continue
        mine = [r for r in runs if r.tags.get("experiment_preset") == preset
                or ("experiment_preset" not in r.tags and matches(r, settings))]
        if not mine and p_best is None:
            continue
        b = stats([r.metric("best_mse") for r in mine], bootstrap=0)
        rows.append(PaperRow(preset, _describe(settings), fig, p_init, p_best, note, b.n,
                             stats([r.metric("initial_mse") for r in mine], bootstrap=0).median,
                             b.median, b.q1, b.q3,
                             stats([r.metric("best_mse") / r.metric("initial_mse") for r in mine
                                    if r.metric("initial_mse") > 0], bootstrap=0).median,
                             stats([r.metric("wall_time_s") for r in mine], bootstrap=0).median,
                             [r.run_id for r in mine]))
    return rows
