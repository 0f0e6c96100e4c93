"""``python -m pipelines.report mlflow.tracking_uri=URI mlflow.experiment=NAME report.out=DIR``.

Selects the synthesis runs of an experiment (tag ``ndf2hf.kind=synthesize``: sweep parents and
earlier reports are skipped), optionally narrowed by ``report.sweep_id`` and an MLflow filter string
``report.filter``, and writes

- ``DIR/report.html``: self-contained (figures embedded as base64 PNG, inline CSS, no external assets);
- ``DIR/report.md``: the same content, figures as PNG files in ``DIR`` referenced relatively;

with a summary table naming every run by its run id, one table per factor that varies among the
runs (strategy, resolution, schedule, step size, target), overlaid MSE curves (one colour per
strategy), the best heightfield per strategy (3-D, from its ``heightfield.npy`` artifact), the best
run's NDF, and every run's reproduce command. The files are logged to MLflow as the artifacts of a
run named ``report`` (tag ``ndf2hf.kind=report``) in the same experiment.

An empty selection exits with status 1 and one line on stderr.
"""

from __future__ import annotations

import base64
import html
import logging
import math
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from . import config as _config
from .jobs import describe_error

logger = logging.getLogger(__name__)

PROG = "ndf2hf-report"

#: Factor name -> DataFrame column of the selected runs.
FACTORS = {
    "strategy": "strategy",
    "resolution": "resolution",
    "schedule.name": "schedule_name",
    "step_size": "step_size",
    "target": "target",
}

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 2em auto; max-width: 1200px;
       padding: 0 1em; color: #222; }
h1, h2, h3 { font-weight: 600; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: right; }
th { background: #f2f2f2; }
td.text, th.text { text-align: left; }
code, pre { font-family: ui-monospace, SFMono-Regular, Menlo, monospace; font-size: 0.85em; }
pre { background: #f6f8fa; padding: 0.6em; overflow-x: auto; }
img { max-width: 100%; }
.meta { color: #555; font-size: 0.9em; }
"""


class ReportError(Exception):
    """A problem with the report's input (one line)."""


# --- selection ----------------------------------------------------------------------------------
def selection_filter(user_filter: str = "", sweep_id: str | None = None) -> str:
    """The MLflow filter string: synthesis runs, and the sweep, and the user's filter."""
    from .tracking import KIND_TAG

    parts = [f"tags.`{KIND_TAG}` = 'synthesize'"]
    if sweep_id:
        parts.append(f"tags.sweep_id = '{sweep_id}'")
    if user_filter and user_filter.strip():
        parts.append(user_filter.strip())  # MLflow filters know only AND
    return " and ".join(parts)


def _col(df, name: str, default=np.nan):
    import pandas as pd

    if name in df.columns:
        return df[name]
    return pd.Series([default] * len(df), index=df.index, dtype=object if not isinstance(default, float) else float)


def _num(series):
    import pandas as pd

    return pd.to_numeric(series, errors="coerce")


def _schedule_label(row) -> str:
    name = row.get("params.schedule.name")
    if not isinstance(name, str):
        return "?"
    keys = sorted((k for k in row.index if k.startswith("params.schedule.") and k != "params.schedule.name"
                   and isinstance(row[k], str)), key=lambda k: (k != "params.schedule.t0", k))
    extras = [f"{k.split('.', 2)[2]}={row[k]}" for k in keys]
    return name + (" (" + ", ".join(extras) + ")" if extras else "")


def tidy_runs(df):
    """One row per run with the report's columns (strings for labels, floats for numbers)."""
    import pandas as pd

    t = pd.DataFrame(index=df.index)
    t["run_id"] = df["run_id"]
    t["run_name"] = _col(df, "tags.mlflow.runName", "")
    t["status"] = df["status"]
    t["strategy"] = _col(df, "tags.strategy", "?").fillna(_col(df, "params.strategy.name", "?"))
    t["target"] = _col(df, "params.target.name", "?")
    t["resolution"] = _num(_col(df, "params.resolution"))
    t["schedule_name"] = _col(df, "params.schedule.name", "?")
    t["schedule"] = [_schedule_label(row) for _, row in df.iterrows()]
    t["step_size"] = _num(_col(df, "params.step_size"))
    t["seed"] = _num(_col(df, "params.seed"))
    t["iterations"] = _num(_col(df, "params.iterations"))
    for m in ("best_mse", "initial_mse", "best_over_initial", "heldout_mse", "heldout_rel_error",
              "wasserstein_theta_deg", "wall_time_s", "iterations_per_s", "iterations_done"):
        t[m] = _num(_col(df, f"metrics.{m}"))
    t["command"] = _col(df, "tags.command", "")
    t["git_commit"] = _col(df, "tags.git_commit", "")
    t["git_dirty"] = _col(df, "tags.git_dirty", "")
    t["sweep_id"] = _col(df, "tags.sweep_id", "")
    t["start_time"] = _col(df, "start_time", None)
    return t.reset_index(drop=True)


def time_to_threshold(steps, values, threshold: float, iterations_done: float, wall_time_s: float) -> float:
    """Seconds until the best MSE so far first reached ``threshold`` (NaN if never), assuming a
    constant rate over the run (``step / iterations_done * wall_time_s``)."""
    steps = np.asarray(steps, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if steps.size == 0 or not (math.isfinite(wall_time_s) and math.isfinite(iterations_done)):
        return float("nan")
    best = np.minimum.accumulate(np.where(np.isfinite(values), values, np.inf))
    hit = np.nonzero(best <= threshold)[0]
    if hit.size == 0:
        return float("nan")
    if iterations_done <= 0:
        return 0.0
    return float(steps[hit[0]] / iterations_done * wall_time_s)


# --- formatting ---------------------------------------------------------------------------------
def fmt(v, kind: str = "g") -> str:
    """A number for a table (``—`` for NaN/None)."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if isinstance(v, str):
        return v
    if kind == "int":
        return f"{int(v)}"
    if kind == "s":
        return f"{v:.3g} s"
    if kind == "rate":
        return f"{v:,.0f}"
    return f"{v:.4g}"


@dataclass
class Table:
    """A table: header, rows of cell strings, and which columns are text (left aligned)."""

    header: list[str]
    rows: list[list[str]]
    text_cols: set[int] = field(default_factory=set)

    def html(self) -> str:
        def cell(tag, i, v):
            cls = ' class="text"' if i in self.text_cols else ""
            return f"<{tag}{cls}>{v}</{tag}>"

        head = "".join(cell("th", i, html.escape(h)) for i, h in enumerate(self.header))
        body = "\n".join("<tr>" + "".join(cell("td", i, html.escape(v)) for i, v in enumerate(r)) + "</tr>"
                         for r in self.rows)
        return f"<table>\n<thead><tr>{head}</tr></thead>\n<tbody>\n{body}\n</tbody>\n</table>"

    def markdown(self) -> str:
        def esc(v):
            return str(v).replace("|", "\\|").replace("\n", " ")

        align = ["---" if i in self.text_cols else "---:" for i in range(len(self.header))]
        lines = ["| " + " | ".join(esc(h) for h in self.header) + " |", "| " + " | ".join(align) + " |"]
        lines += ["| " + " | ".join(esc(v) for v in r) + " |" for r in self.rows]
        return "\n".join(lines)


def summary_table(t, threshold: float) -> Table:
    header = ["run id", "strategy", "target", "resolution", "schedule", "step size", "seed", "status",
              "best_mse", "best/initial", "heldout_mse", "heldout_rel_error", "wasserstein_theta_deg",
              "wall time", "it/s", f"time to MSE <= {threshold:g}"]
    rows = []
    for _, r in t.iterrows():
        rows.append([r.run_id, r.strategy, str(r.target), fmt(r.resolution, "int"), r.schedule, fmt(r.step_size),
                     fmt(r.seed, "int"), r.status, fmt(r.best_mse), fmt(r.best_over_initial), fmt(r.heldout_mse),
                     fmt(r.heldout_rel_error), fmt(r.wasserstein_theta_deg), fmt(r.wall_time_s, "s"),
                     fmt(r.iterations_per_s, "rate"), fmt(r.time_to_threshold_s, "s")])
    return Table(header, rows, {0, 1, 2, 4, 7})


def _sort_key(v):
    try:
        return (0, float(v), "")
    except (TypeError, ValueError):
        return (1, 0.0, str(v))


def factor_tables(t, threshold: float) -> dict[str, Table]:
    """One table per factor with more than one value among the runs."""
    out = {}
    for factor, col in FACTORS.items():
        values = t[col].dropna().unique()
        if len(values) < 2:
            continue
        header = [factor, "runs", "mean best_mse", "min best_mse", "mean heldout_mse",
                  "mean heldout_rel_error", "mean wasserstein_theta_deg", "mean wall time", "mean it/s",
                  f"reached MSE <= {threshold:g}"]
        rows = []
        for v in sorted(values, key=_sort_key):
            g = t[t[col] == v]
            reached = int(np.isfinite(g["time_to_threshold_s"].to_numpy(dtype=float)).sum())
            label = fmt(v, "int") if col == "resolution" else (fmt(v) if col == "step_size" else str(v))
            rows.append([label, str(len(g)), fmt(g.best_mse.mean()), fmt(g.best_mse.min()),
                         fmt(g.heldout_mse.mean()), fmt(g.heldout_rel_error.mean()),
                         fmt(g.wasserstein_theta_deg.mean()), fmt(g.wall_time_s.mean(), "s"),
                         fmt(g.iterations_per_s.mean(), "rate"), f"{reached}/{len(g)}"])
        out[factor] = Table(header, rows, {0})
    return out


def reproduce_lines(r) -> list[str]:
    lines = []
    if isinstance(r.git_commit, str) and r.git_commit:
        lines.append(f"git checkout {r.git_commit}" + ("   # the working tree was dirty" if r.git_dirty == "true" else ""))
    lines.append(r.command if isinstance(r.command, str) and r.command else "# (no command tag)")
    return lines


# --- figures ------------------------------------------------------------------------------------
@dataclass
class Figure:
    """A figure written as ``DIR/<name>`` (PNG bytes kept for the HTML)."""

    name: str
    title: str
    png: bytes
    caption: str = ""


def make_figures(t, curves: dict, uri: str, tmp: Path, threshold: float, max_curves: int) -> list[Figure]:
    from . import plotting, tracking

    figs = []
    ranked = t.sort_values("best_mse", na_position="last")
    chosen = [rid for rid in ranked.run_id if rid in curves][:max_curves]
    strat = dict(zip(t.run_id, t.strategy))
    best_lines = []
    raw_lines = []
    for rid in chosen:
        steps, vals = curves[rid]
        if steps.size == 0:
            continue
        label = f"{strat[rid]} {rid[:8]}"
        raw_lines.append(plotting.Curve(steps, vals, label, strat[rid]))
        best_lines.append(plotting.Curve(steps, np.minimum.accumulate(vals), label, strat[rid]))
    if best_lines:
        fig = plotting.plot_curves(best_lines, title="best MSE so far against iteration (one colour per strategy)",
                                   threshold=threshold)
        figs.append(Figure("curves_best.png", "Best MSE so far", plotting.to_png_bytes(fig),
                           f"Running minimum of each run's logged mse curve; {len(best_lines)} runs."))
        fig = plotting.plot_curves(raw_lines, title="MSE against iteration (one colour per strategy)")
        figs.append(Figure("curves_mse.png", "MSE curves", plotting.to_png_bytes(fig),
                           "The logged mse curve (the current state's MSE) of each run."))

    # best heightfield per strategy
    fields = []
    for s, g in t.dropna(subset=["best_mse"]).groupby("strategy", sort=True):
        r = g.sort_values("best_mse").iloc[0]
        try:
            p = tracking.download_artifact(uri, r.run_id, "heightfield.npy", tmp / r.run_id)
            fields.append((np.load(p, allow_pickle=False), f"{s}: run {r.run_id[:8]}\nbest MSE {r.best_mse:.4g}"))
        except Exception as e:  # noqa: BLE001 - a missing artifact leaves a gap, not a failed report
            logger.warning("no heightfield.npy for run %s: %s", r.run_id, e)
    if fields:
        fig = plotting.plot_grid_3d(fields)
        figs.append(Figure("best_heightfields.png", "Best heightfield per strategy", plotting.to_png_bytes(fig),
                           "Green is low, red is high (as the seed paper's figures 7 and 9)."))

    # the NDF of the overall best run
    finite = t.dropna(subset=["best_mse"])
    if len(finite):
        r = finite.sort_values("best_mse").iloc[0]
        try:
            import ndf2hf

            tgt = ndf2hf.NDF.from_csv(tracking.download_artifact(uri, r.run_id, "target_ndf.csv", tmp / r.run_id))
            mea = ndf2hf.NDF.from_csv(tracking.download_artifact(uri, r.run_id, "measured_ndf.csv", tmp / r.run_id))
            fig = plotting.plot_ndf(tgt, mea, mse=float(r.best_mse), title=f"best run {r.run_id} ({r.strategy})")
            figs.append(Figure("best_ndf.png", "NDF of the best run", plotting.to_png_bytes(fig),
                               f"Run {r.run_id}: target beside measured."))
        except Exception as e:  # noqa: BLE001
            logger.warning("no NDF tables for run %s: %s", r.run_id, e)
    return figs


# --- documents ----------------------------------------------------------------------------------
def _md_code(v: str) -> str:
    """Inline code that may itself contain backticks."""
    return f"`` {v} ``" if "`" in v else f"`{v}`"


def ambiguity_sections(uri: str, experiment: str, tmp: Path) -> list[dict]:
    """The ambiguity explorations of the experiment (``pipelines.ambiguity`` parent runs): their
    tables (``ambiguity.md``) and figure (``surfaces.png``), newest first."""
    from . import tracking

    try:
        df = tracking.search_runs(uri, experiment, f"tags.`{tracking.KIND_TAG}` = 'ambiguity'")
    except LookupError:
        return []
    out = []
    for _, r in df.iterrows():
        if r.get("status") != "FINISHED":
            continue
        try:
            md = tracking.download_artifact(uri, r.run_id, "ambiguity.md", tmp / r.run_id).read_text(encoding="utf-8")
            png = tracking.download_artifact(uri, r.run_id, "surfaces.png", tmp / r.run_id).read_bytes()
        except Exception:  # noqa: BLE001 - an incomplete exploration is skipped, not fatal
            continue
        out.append({"run_id": r.run_id, "markdown": md, "png": png, "name": f"ambiguity_{r.run_id[:8]}.png"})
    return out


def render(t, tables: dict[str, Table], summary: Table, figs: list[Figure], meta: dict[str, str],
           ambiguity: list[dict] = ()):
    """``(html, markdown)`` of the report."""
    h = ["<!DOCTYPE html>", "<html lang=\"en\"><head><meta charset=\"utf-8\">",
         "<title>ndf2hf report</title>", f"<style>{CSS}</style></head><body>",
         "<h1>ndf2hf report</h1>", '<p class="meta">' + "<br>".join(
             f"{html.escape(k)}: <code>{html.escape(v)}</code>" for k, v in meta.items()) + "</p>"]
    m = ["# ndf2hf report", ""] + [f"- {k}: {_md_code(v)}" for k, v in meta.items()] + [""]

    h += ["<h2>Runs</h2>", summary.html()]
    m += ["## Runs", "", summary.markdown(), ""]
    if tables:
        h.append("<h2>By factor</h2>")
        m += ["## By factor", ""]
        for factor, tab in tables.items():
            h += [f"<h3>{html.escape(factor)}</h3>", tab.html()]
            m += [f"### {factor}", "", tab.markdown(), ""]
    for f in figs:
        b64 = base64.b64encode(f.png).decode("ascii")
        h += [f"<h2>{html.escape(f.title)}</h2>", f'<img alt="{html.escape(f.title)}" src="data:image/png;base64,{b64}">',
              f"<p>{html.escape(f.caption)}</p>"]
        m += [f"## {f.title}", "", f"![{f.title}]({f.name})", "", f.caption, ""]
    for a in ambiguity:
        b64 = base64.b64encode(a["png"]).decode("ascii")
        body = a["markdown"].split("\n", 1)[1] if "\n" in a["markdown"] else a["markdown"]
        title = a["markdown"].splitlines()[0].lstrip("# ") if a["markdown"] else "Ambiguity"
        h += [f"<h2>{html.escape(title)} (run {html.escape(a['run_id'])})</h2>",
              f'<img alt="surfaces" src="data:image/png;base64,{b64}">', "<pre>" + html.escape(body) + "</pre>"]
        m += [f"## {title} (run {a['run_id']})", "", f"![surfaces]({a['name']})", "",
              body.replace("\n## ", "\n### "), ""]
    h.append("<h2>Reproduce</h2>")
    m += ["## Reproduce", ""]
    for _, r in t.iterrows():
        lines = reproduce_lines(r)
        h += [f"<h3>{html.escape(r.run_id)}</h3>", "<pre>" + html.escape("\n".join(lines)) + "</pre>"]
        m += [f"### {r.run_id}", "", "```sh", *lines, "```", ""]
    h.append("</body></html>")
    return "\n".join(h) + "\n", "\n".join(m) + "\n"


def build_report(uri: str, experiment: str, out: Path, *, user_filter: str = "", sweep_id: str | None = None,
                 threshold: float = 1.0, max_curves: int = 200) -> tuple[list[Path], object]:
    """Select the runs, write ``out/report.html``, ``out/report.md`` and the PNGs; return the
    written files and the tidy runs table.

    Raises:
        ReportError: no such experiment, an invalid filter, or no runs selected.
    """
    from . import tracking

    flt = selection_filter(user_filter, sweep_id)
    try:
        df = tracking.search_runs(uri, experiment, flt)
    except LookupError as e:
        raise ReportError(str(e)) from None
    except Exception as e:  # MlflowException for a malformed filter
        if type(e).__name__ == "MlflowException":
            raise ReportError(f"report.filter: {describe_error(e)} (the filter was: {flt})") from None
        raise
    if len(df) == 0:
        raise ReportError(f"no synthesis runs in experiment {experiment!r} of {uri} match: {flt}")
    t = tidy_runs(df)
    curves = {}
    for rid in t.run_id:
        curves[rid] = tracking.metric_history(uri, rid, "mse")
    t["time_to_threshold_s"] = [
        time_to_threshold(*curves[r.run_id], threshold, r.iterations_done, r.wall_time_s) for _, r in t.iterrows()
    ]
    t = t.sort_values(["strategy", "best_mse"], na_position="last").reset_index(drop=True)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        figs = make_figures(t, curves, uri, Path(tmp), threshold, max_curves)
        ambiguity = ambiguity_sections(uri, experiment, Path(tmp)) if not sweep_id else []
    meta = {"experiment": experiment, "tracking URI": uri, "filter": flt, "runs": str(len(t)),
            "generated": time.strftime("%Y-%m-%d %H:%M:%S %Z")}
    if sweep_id:
        meta["sweep_id"] = sweep_id
    html_text, md_text = render(t, factor_tables(t, threshold), summary_table(t, threshold), figs, meta,
                                ambiguity)
    files = []
    for a in ambiguity:
        (out / a["name"]).write_bytes(a["png"])
        files.append(out / a["name"])
    for f in figs:
        (out / f.name).write_bytes(f.png)
        files.append(out / f.name)
    (out / "report.html").write_text(html_text, encoding="utf-8")
    (out / "report.md").write_text(md_text, encoding="utf-8")
    return [out / "report.html", out / "report.md", *files], t


@hydra.main(config_path=str(_config.CONF_DIR), config_name="report", version_base="1.3")
def task(cfg: DictConfig) -> None:
    """The Hydra task of ``python -m pipelines.report``."""
    from . import tracking

    try:
        conf = OmegaConf.to_object(cfg)
    except (ValueError, TypeError, OmegaConfBaseException) as e:
        sys.stderr.write(f"{PROG}: error: {describe_error(e)}\n")
        sys.exit(2)
    uri = tracking.resolve_tracking_uri(conf.mlflow.tracking_uri)
    out = Path(conf.report.out).expanduser().resolve()
    try:
        files, t = build_report(uri, conf.mlflow.experiment, out, user_filter=conf.report.filter,
                                sweep_id=conf.report.sweep_id, threshold=conf.report.threshold,
                                max_curves=conf.report.max_curves)
    except ReportError as e:
        sys.stderr.write(f"{PROG}: error: {e}\n")
        sys.exit(1)
    run_id = tracking.log_report(
        uri, conf.mlflow.experiment, files,
        params={"filter": conf.report.filter or "", "sweep_id": str(conf.report.sweep_id),
                "threshold": str(conf.report.threshold), "n_runs": str(len(t))},
        tags={"report_out": str(out), **({"sweep_id": conf.report.sweep_id} if conf.report.sweep_id else {})},
    )
    logger.info("report on %d runs: %s (MLflow run %s)", len(t), out / "report.html", run_id)


def main() -> None:
    """Console script ``ndf2hf-report``: the command line checked (one line, exit 2), then Hydra."""
    from .cli import guard

    guard("report", PROG)
    task()


if __name__ == "__main__":
    from pipelines.report import main as _main

    _main()
