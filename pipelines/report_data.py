"""The report's data: runs read back from MLflow, grouped into comparable sets, summarised per
factor over seeds, and written as CSV (``runs.csv``, ``summary.csv``).

No figures and no documents here (see :mod:`pipelines.report_figures` and :mod:`pipelines.report`).

- A **set** holds the runs that can be compared: same target (its name and every ``target.*``
  param), ``resolution``, ``boundary``, ``dx`` and NDF bins (every ``ndf.*`` param).
- An **option** is any other param of a run except the bookkeeping ones (``mlflow.*``,
  ``analysis.*``, ``progress``, ...). A run has only the options its strategy uses: the recorder
  logs nothing else, and for older runs that logged everything, the options a strategy does not use
  (``iterations``, ``step_size`` and ``schedule.*`` for projection; ``strategy.X`` not in the
  strategy's schema) are dropped here, so they stay blank.
- A **factor** of a set is ``strategy`` or an option other than ``seed`` with at least two values
  among the set's runs. A **configuration** is a run's strategy and its factor values: its runs
  differ only by seed.
- Statistics over the runs of a level: ``n`` (runs with a finite value), median, quartiles
  (``numpy.percentile``, linear interpolation) and a 95 % percentile-bootstrap interval of the
  median (:data:`BOOTSTRAP` resamples, fixed seed: the same store gives the same report).
"""

from __future__ import annotations

import csv
import hashlib
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: Params that are bookkeeping, not part of an experiment's design.
IGNORED_PREFIXES = ("mlflow.", "analysis.", "debug.", "hydra.")
IGNORED = {"progress", "checkpoint_every_s", "resume", "record_points", "relaunch", "threads"}
#: Params that define a set (with every ``target.*`` and ``ndf.*`` param).
SET_PARAMS = ("resolution", "boundary", "dx")
SET_PREFIXES = ("target.", "ndf.")
#: Options of the annealing loop, unused by strategies that make no moves.
MOVE_OPTIONS = ("iterations", "step_size")
MOVE_PREFIXES = ("schedule.",)
NO_MOVES = {"projection"}
#: Metrics in runs.csv (first, in this order; then any other metric of the runs, sorted).
METRICS = ("best_mse", "heldout_rel_error", "heldout_mse", "initial_mse", "best_over_initial",
           "wasserstein_theta_deg", "wall_time_s", "iterations_done", "iterations_per_s")
#: Metrics summarised per level (summary.csv).
SUMMARY_METRICS = ("best_mse", "heldout_rel_error")
#: summary.csv: the contract's columns, in its order, then (after them, so scripts that read the
#: contract's columns by position still can) the 95 % bootstrap interval of each median.
CONTRACT_SUMMARY_COLUMNS = ["set", "factor", "level", "n", "best_mse_median", "best_mse_q1", "best_mse_q3",
                            "heldout_rel_error_median", "heldout_rel_error_q1", "heldout_rel_error_q3"]
SUMMARY_COLUMNS = CONTRACT_SUMMARY_COLUMNS + [f"{m}_ci_{e}" for m in SUMMARY_METRICS for e in ("lo", "hi")]
BOOTSTRAP = 2000
#: Curves of the annealing strategies are against moves; projection's against its own iterations.
AXES = {"projection": "projection iteration", "hybrid": "hybrid step (projection iterations, then moves)"}
MOVES_AXIS = "annealing move"


def _strategy_fields() -> dict[str, set[str]]:
    try:
        from dataclasses import fields

        from .config import STRATEGY_SCHEMAS

        return {name: {f.name for f in fields(cls)} for name, cls in STRATEGY_SCHEMAS.items()}
    except Exception:  # noqa: BLE001 - the schema moved: keep every strategy.* param
        return {}


_FIELDS = _strategy_fields()


def is_ignored(key: str) -> bool:
    return key in IGNORED or key.startswith(IGNORED_PREFIXES)


def is_set_param(key: str) -> bool:
    return key in SET_PARAMS or key.startswith(SET_PREFIXES)


def uses(strategy: str, key: str) -> bool:
    """Whether runs of ``strategy`` use option ``key`` (for old runs that logged every option)."""
    if strategy in NO_MOVES and (key in MOVE_OPTIONS or key.startswith(MOVE_PREFIXES)):
        return False
    if key.startswith("strategy.") and key != "strategy.name" and strategy in _FIELDS:
        return key.split(".", 1)[1] in _FIELDS[strategy]
    return True


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def axis_of(strategy: str) -> str:
    return AXES.get(strategy, MOVES_AXIS)


# --- runs ---------------------------------------------------------------------------------------
@dataclass
class Run:
    run_id: str
    name: str
    status: str
    strategy: str
    target: str
    resolution: str
    set_key: tuple
    options: dict[str, str]
    metrics: dict[str, float]
    tags: dict[str, str]
    set: str = ""

    @property
    def command(self) -> str:
        return self.tags.get("command", "")

    def metric(self, name: str) -> float:
        v = self.metrics.get(name)
        return float("nan") if v is None else float(v)

    def config_label(self, factors: Sequence[str]) -> str:
        """``strategy=phi step_size=0.1`` from the set's factors (only those the run has)."""
        parts = [f"strategy={self.strategy}"] if "strategy" in factors else []
        parts += [f"{f}={self.options[f]}" for f in factors if f != "strategy" and f in self.options]
        return " ".join(parts) or self.strategy


def make_run(run_id: str, status: str, params: dict, metrics: dict, tags: dict) -> Run:
    strategy = tags.get("strategy") or params.get("strategy.name", "?")
    set_key = tuple(sorted((k, v) for k, v in params.items() if is_set_param(k)))
    options = {k: v for k, v in params.items()
               if not is_ignored(k) and not is_set_param(k) and k != "strategy.name" and uses(strategy, k)}
    return Run(run_id=run_id, name=tags.get("mlflow.runName", ""), status=status, strategy=strategy,
               target=params.get("target.name", tags.get("target", "?")), resolution=params.get("resolution", ""),
               set_key=set_key, options=options, metrics=metrics, tags=tags)


def runs_from_entities(entities) -> list[Run]:
    """:class:`Run` objects from ``MlflowClient.search_runs`` results."""
    return [make_run(e.info.run_id, e.info.status, dict(e.data.params), dict(e.data.metrics), dict(e.data.tags))
            for e in entities]


def search(uri: str, experiment_id: str, filter_string: str, page: int = 5000) -> list[Run]:
    """Every run of the experiment matching the filter, newest first (paged, no DataFrame)."""
    from mlflow import MlflowClient

    c = MlflowClient(tracking_uri=uri)
    out, token = [], None
    while True:
        res = c.search_runs([experiment_id], filter_string=filter_string, max_results=page,
                            order_by=["attributes.start_time DESC"], page_token=token)
        out.extend(runs_from_entities(res))
        token = res.token
        if not token:
            return out


def _short(v: str, n: int = 24) -> str:
    v = os.path.basename(v) if ("/" in v or os.sep in v) else v
    return v if len(v) <= n else v[: n - 1] + "…"


def describe_set(key: tuple) -> str:
    """A readable description of a set key."""
    d = dict(key)
    tparams = [f"{k[7:]}={_short(v)}" for k, v in key if k.startswith("target.") and k != "target.name"
               and v not in ("None", "{}", "null")]
    ndf = [f"{k[4:]}={v}" for k, v in key if k.startswith("ndf.") and k not in ("ndf.theta_bins", "ndf.phi_bins")]
    res = d.get("resolution", "?")
    parts = [f"target {d.get('target.name', '?')}" + (f" ({', '.join(tparams)})" if tparams else ""),
             f"{res}x{res}", f"{d.get('boundary', '?')} boundary",
             f"{d.get('ndf.theta_bins', '?')}x{d.get('ndf.phi_bins', '?')} NDF bins (theta x phi)"]
    if d.get("dx", "1.0") not in ("1.0", "1"):
        parts.append(f"dx={d['dx']}")
    if ndf:
        parts.append(", ".join(ndf))
    return "; ".join(parts)


def set_name(key: tuple) -> str:
    """A short name: ``heightfield-8-open-9x1``."""
    d = dict(key)
    return "-".join([d.get("target.name", "?"), d.get("resolution", "?"), d.get("boundary", "?"),
                     f"{d.get('ndf.theta_bins', '?')}x{d.get('ndf.phi_bins', '?')}"])


def _sort_key(v):
    try:
        return (0, float(v), "")
    except (TypeError, ValueError):
        return (1, 0.0, str(v))


# --- statistics ---------------------------------------------------------------------------------
@dataclass
class Stats:
    n: int
    median: float
    q1: float
    q3: float
    ci_lo: float
    ci_hi: float


def stats(values: Iterable[float], *, bootstrap: int = BOOTSTRAP, seed: int = 0) -> Stats:
    """n (finite values), median, quartiles (numpy.percentile, linear) and a 95 % percentile
    bootstrap interval of the median."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    if x.size == 0:
        nan = float("nan")
        return Stats(0, nan, nan, nan, nan, nan)
    q1, med, q3 = (float(v) for v in np.percentile(x, [25, 50, 75]))
    if x.size == 1 or bootstrap <= 0:
        lo = hi = med
    else:
        rng = np.random.default_rng(seed)
        idx = rng.integers(0, x.size, size=(bootstrap, x.size))
        meds = np.median(x[idx], axis=1)
        lo, hi = (float(v) for v in np.percentile(meds, [2.5, 97.5]))
    return Stats(int(x.size), med, q1, q3, lo, hi)


@dataclass
class Level:
    value: str
    runs: list[Run]
    stats: dict[str, Stats]


@dataclass
class Factor:
    name: str
    levels: list[Level]
    #: Strategies whose runs do not have this option (left out of its table).
    unused_by: list[str] = field(default_factory=list)


@dataclass
class RunSet:
    name: str
    description: str
    key: tuple
    runs: list[Run]
    factors: list[str]
    #: Other options with one value in the set (the set's fixed settings).
    fixed: dict[str, str]
    tables: list[Factor] = field(default_factory=list)
    configs: list[Level] = field(default_factory=list)

    @property
    def strategies(self) -> list[str]:
        return sorted({r.strategy for r in self.runs})


def _levels(groups: dict[str, list[Run]], bootstrap: int) -> list[Level]:
    out = []
    for value in sorted(groups, key=_sort_key):
        rs = groups[value]
        out.append(Level(value, rs, {m: stats([r.metric(m) for r in rs], bootstrap=bootstrap)
                                     for m in SUMMARY_METRICS}))
    return out


def group_sets(runs: list[Run], *, bootstrap: int = BOOTSTRAP) -> list[RunSet]:
    """The comparable sets, largest first (then by name); each run's ``set`` is filled in."""
    by_key: dict[tuple, list[Run]] = {}
    for r in runs:
        by_key.setdefault(r.set_key, []).append(r)
    names: dict[str, list[tuple]] = {}
    for key in by_key:
        names.setdefault(set_name(key), []).append(key)
    label = {}
    for name, keys in names.items():
        for key in keys:
            label[key] = name if len(keys) == 1 else f"{name}-{hashlib.sha1(repr(key).encode()).hexdigest()[:6]}"
    sets = []
    for key, rs in by_key.items():
        rs = sorted(rs, key=lambda r: (r.strategy, _sort_key(r.metric("best_mse")), r.run_id))
        for r in rs:
            r.set = label[key]
        values: dict[str, set[str]] = {}
        for r in rs:
            for k, v in r.options.items():
                values.setdefault(k, set()).add(v)
        factors = (["strategy"] if len({r.strategy for r in rs}) > 1 else [])
        factors += sorted(k for k, vs in values.items() if k != "seed" and len(vs) > 1)
        fixed = {k: next(iter(vs)) for k, vs in sorted(values.items()) if len(vs) == 1 and k != "seed"}
        s = RunSet(label[key], describe_set(key), key, rs, factors, fixed)
        for f in factors:
            groups: dict[str, list[Run]] = {}
            for r in rs:
                v = r.strategy if f == "strategy" else r.options.get(f)
                if v is not None:
                    groups.setdefault(v, []).append(r)
            unused = sorted({r.strategy for r in rs if f != "strategy" and f not in r.options})
            s.tables.append(Factor(f, _levels(groups, bootstrap), unused))
        cgroups: dict[str, list[Run]] = {}
        for r in rs:
            cgroups.setdefault(r.config_label(factors), []).append(r)
        s.configs = sorted(_levels(cgroups, bootstrap), key=lambda lv: _sort_key(lv.stats["best_mse"].median))
        sets.append(s)
    sets.sort(key=lambda s: (-len(s.runs), s.name))
    return sets


# --- CSV ----------------------------------------------------------------------------------------
def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    return str(v)


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence]) -> Path:
    """The one CSV writer of the report (RFC 4180 quoting, blank for missing / NaN)."""
    path = Path(path)
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        for row in rows:
            w.writerow([_cell(v) for v in row])
    return path


def option_columns(runs: Sequence[Run]) -> list[str]:
    """Every option among the runs: ``seed`` and the common ones first, then the rest sorted."""
    keys = {k for r in runs for k in r.options}
    first = [k for k in ("seed", "iterations", "step_size", "tolerance", "time_budget_s") if k in keys]
    return first + sorted(keys - set(first))


def metric_columns(runs: Sequence[Run]) -> list[str]:
    keys = {k for r in runs for k in r.metrics} - {"mse", "temperature", "acceptance_rate"}
    first = [m for m in METRICS if m in keys]
    return first + sorted(keys - set(first))


def runs_rows(runs: Sequence[Run]) -> tuple[list[str], list[list]]:
    opts, mets = option_columns(runs), metric_columns(runs)
    header = ["run_id", "set", "strategy", "target", "resolution", *opts, *mets, "status", "git_commit", "command"]
    rows = [[r.run_id, r.set, r.strategy, r.target, r.resolution, *(r.options.get(k) for k in opts),
             *(r.metrics.get(k) for k in mets), r.status, r.tags.get("git_commit", ""), r.command] for r in runs]
    return header, rows


def summary_rows(sets: Sequence[RunSet]) -> list[list]:
    """One row per (set, factor, level): every factor table, and the configurations (factor
    ``config``: the runs of one level differ only by seed)."""
    rows = []
    for s in sets:
        for fac, levels in [(f.name, f.levels) for f in s.tables] + [("config", s.configs)]:
            for lv in levels:
                b, h = lv.stats["best_mse"], lv.stats["heldout_rel_error"]
                rows.append([s.name, fac, lv.value, b.n, b.median, b.q1, b.q3, h.median, h.q1, h.q3,
                             b.ci_lo, b.ci_hi, h.ci_lo, h.ci_hi])
    return rows


def write_tables(out: Path, runs: Sequence[Run], sets: Sequence[RunSet]) -> list[Path]:
    """``out/runs.csv`` and ``out/summary.csv``."""
    header, rows = runs_rows(runs)
    return [write_csv(out / "runs.csv", header, rows),
            write_csv(out / "summary.csv", SUMMARY_COLUMNS, summary_rows(sets))]
