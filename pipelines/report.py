"""``python -m pipelines.report mlflow.tracking_uri=URI mlflow.experiment=NAME report.out=DIR``.

Selects the synthesis runs of an experiment (tag ``ndf2hf.kind=synthesize``: sweep parents and
earlier reports are skipped), optionally narrowed by ``report.sweep_id`` and an MLflow filter string
``report.filter``, groups them into comparable sets (:mod:`pipelines.report_data`) and writes

- ``DIR/report.html``: self-contained (figures embedded as base64 PNG, inline CSS, no external
  assets); every run by id with its reproduce command in a collapsible appendix;
- ``DIR/report.md``: the same content within :data:`MD_MAX_LINES` lines whatever the number of runs
  (figures as PNG files in ``DIR``); it lists every run up to :data:`MD_MAX_RUNS` runs, beyond that
  it points to ``runs.csv``;
- ``DIR/runs.csv`` and ``DIR/summary.csv`` (the contract's columns, then the bootstrap interval);
- with ``report.render`` (``auto``: when Mitsuba 3 is installed), renders made at report time of the
  few best surfaces shown (``report.render_max``, ``report.render_pixels``, ``report.render_spp``),
  as a figure per set and one PNG per render;
- with runs on measured targets, ``DIR/measured.csv`` and a section comparing each shown
  measurement with its synthesized tile (:mod:`pipelines.report_measured`);
- with ``report.verify=N``, ``DIR/verify.csv`` (:mod:`pipelines.report_verify`), the verdict at the
  top of both documents.

Both documents come from the Jinja2 templates in ``pipelines/templates/``. The files are logged to
MLflow as the artifacts of a run named ``report`` (tag ``ndf2hf.kind=report``) in the same
experiment. An empty selection exits with status 1 and one line on stderr.
"""

from __future__ import annotations

import base64
import logging
import sys
import tempfile
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from . import config as _config
from .jobs import describe_error
from .report_data import RunSet, group_sets, write_tables
from .report_table import Table, fmt

logger = logging.getLogger(__name__)

PROG = "ndf2hf-report"
TEMPLATES = Path(__file__).resolve().parent / "templates"
MD_MAX_LINES = 400
MD_MAX_RUNS = 50
#: Rows of a configuration / factor table in report.md (report.html has every row).
MD_MAX_ROWS = 12
HTML_MAX_ROWS = 500

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", "DejaVu Sans", Helvetica, Arial, sans-serif; margin: 2em auto; max-width: 1200px;
       padding: 0 1em; color: #222; }
h1, h2, h3 { font-weight: 600; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: right; }
th { background: #f2f2f2; }
td.text, th.text { text-align: left; }
code, pre { font-family: ui-monospace, SFMono-Regular, Menlo, monospace; font-size: 0.85em; }
pre { background: #f6f8fa; padding: 0.6em; overflow-x: auto; }
img { max-width: 100%; }
figure { margin: 0 0 1.5em; }
figcaption, .meta { color: #555; font-size: 0.9em; }
.verdict { font-weight: 600; padding: 0.5em; border-radius: 4px; }
.verdict.ok { background: #e6f4ea; } .verdict.fail { background: #fce8e6; } .verdict.none { background: #fef7e0; }
"""

INTRO = ("A set holds the runs that can be compared: same target (and its parameters), resolution, boundary, "
         "dx and NDF bins. Within a set, each table gives per level n (runs with a finite best_mse), the median, "
         "the quartiles (numpy.percentile, linear) and a 95 % bootstrap interval of the median of best_mse and of "
         "heldout_rel_error over the runs (seeds and, in a factor table, the other factors' levels); a blank cell is an option the "
         "run's strategy does not use. Only factors that vary in a set appear.")
PAPER_INTRO = ("The paper's numbers are those it states (section 3); it gives MSE values only for its final runs. "
               "Ours are the median [quartiles] over our runs at the same settings (8x8 random target, open "
               "boundary, 9 theta bins).")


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


# --- formatting ---------------------------------------------------------------------------------
def _md_code(v) -> str:
    """Inline code that may itself contain backticks."""
    v = str(v)
    return f"`` {v} ``" if "`" in v else f"`{v}`"


def _md_cell(v) -> str:
    return str(v).replace("|", "\\|").replace("\n", " ")


def _stat_cells(st) -> list[str]:
    ci = "" if st.n == 0 else f"[{fmt(st.ci_lo)}, {fmt(st.ci_hi)}]"
    return [fmt(st.median), fmt(st.q1), fmt(st.q3), ci]


STAT_HEADER = ["n", "best_mse median", "q1", "q3", "95% CI of median", "heldout_rel_error median", "q1", "q3",
               "95% CI of median", "median wall time", "reached MSE <= {thr}"]


def _level_row(first: list[str], lv, threshold: float) -> list[str]:
    from .report_data import stats

    b, h = lv.stats["best_mse"], lv.stats["heldout_rel_error"]
    wall = stats([r.metric("wall_time_s") for r in lv.runs], bootstrap=0).median
    reached = sum(1 for r in lv.runs if r.metric("best_mse") <= threshold)
    return [*first, str(b.n), *_stat_cells(b), *_stat_cells(h), fmt(wall, "s"), f"{reached}/{len(lv.runs)}"]


def _stat_header(threshold: float) -> list[str]:
    return [h.replace("{thr}", f"{threshold:g}") for h in STAT_HEADER]


def config_table(s: RunSet, threshold: float) -> Table:
    cols = s.factors or ["strategy"]
    rows = []
    for lv in s.configs:
        r0 = lv.runs[0]
        first = [r0.strategy if f == "strategy" else r0.options.get(f, "") for f in cols]
        rows.append(_level_row(first, lv, threshold))
    return Table(cols + _stat_header(threshold), rows, set(range(len(cols))))


def factor_view(f, threshold: float) -> dict:
    rows = [_level_row([lv.value], lv, threshold) for lv in f.levels]
    note = f"Not an option of {', '.join(f.unused_by)}: those runs are left out of this table." if f.unused_by else ""
    return {"name": f.name, "note": note, "table": Table([f.name] + _stat_header(threshold), rows, {0})}


def overview_table(sets: list[RunSet]) -> Table:
    rows = []
    for s in sets:
        best = s.configs[0] if s.configs else None
        rows.append([s.name, s.description, str(len(s.runs)), ", ".join(s.strategies), ", ".join(s.factors) or "-",
                     best.value if best else "", fmt(best.stats["best_mse"].median) if best else ""])
    return Table(["set", "what", "runs", "strategies", "factors", "best configuration", "its median best_mse"],
                 rows, {0, 1, 3, 4, 5})


def paper_table(rows) -> Table:
    out = []
    for p in rows:
        ours = "" if p.n == 0 else f"{fmt(p.best_median)} [{fmt(p.best_q1)}, {fmt(p.best_q3)}]"
        out.append([p.preset, p.settings, p.figure, fmt(p.paper_initial), fmt(p.paper_best), p.paper_note,
                    str(p.n), fmt(p.initial_median), ours, fmt(p.ratio_median), fmt(p.wall_median, "s")])
    return Table(["preset", "settings", "paper figure", "paper initial MSE", "paper best MSE", "paper says",
                  "our runs", "our initial MSE", "our best MSE median [q1, q3]", "our best/initial", "our wall time"],
                 out, {0, 1, 2, 5})


def runs_table(runs, sets: list[RunSet]) -> Table:
    factors = {s.name: s.factors for s in sets}
    rows = [[r.run_id, r.set, r.config_label(factors.get(r.set, [])), r.options.get("seed", ""), r.status,
             fmt(r.metric("best_mse")), fmt(r.metric("heldout_rel_error")), fmt(r.metric("wall_time_s"), "s"),
             r.tags.get("git_commit", "")[:12] + (" (dirty)" if r.tags.get("git_dirty") == "true" else ""),
             r.command or "(no command tag)"] for r in runs]
    return Table(["run id", "set", "configuration", "seed", "status", "best_mse", "heldout_rel_error", "wall time",
                  "git commit", "reproduce command"], rows, {0, 1, 2, 4, 8, 9})


def verify_table(verdict) -> Table | None:
    if not verdict or not verdict["checks"]:
        return None
    rows = [[c.run_id, "yes" if c.identical else "NO", f"{c.seconds:.2f}", c.message,
             "; ".join(f"{k}: {a} -> {b}" for k, (a, b) in c.env_diff.items())] for c in verdict["checks"]]
    return Table(["run id", "bit-identical", "seconds", "note", "environment differences (ndf2hf.env)"],
                 rows, {0, 3, 4})


# --- documents ----------------------------------------------------------------------------------
def _env():
    import jinja2

    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)), autoescape=False,
                             keep_trailing_newline=True, trim_blocks=False, lstrip_blocks=False,
                             undefined=jinja2.StrictUndefined)
    env.filters["b64"] = lambda b: base64.b64encode(b).decode("ascii")
    env.filters["code"] = _md_code
    env.filters["mdcell"] = _md_cell
    return env


def _html_env():
    import jinja2

    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)), autoescape=True,
                             undefined=jinja2.StrictUndefined)
    env.filters["b64"] = lambda b: base64.b64encode(b).decode("ascii")
    return env


def _squeeze(text: str) -> str:
    """At most one blank line in a row."""
    out, blank = [], False
    for line in text.splitlines():
        if not line.strip():
            if blank:
                continue
            blank = True
        else:
            blank = False
        out.append(line.rstrip())
    return "\n".join(out).strip() + "\n"


def render(ctx: dict, set_views: list[dict]) -> tuple[str, str]:
    """``(html, markdown)``; the Markdown keeps within :data:`MD_MAX_LINES` lines."""
    html_text = _html_env().get_template("report.html.j2").render(**ctx, sets=set_views)
    env = _env()
    set_tpl = env.get_template("set.md.j2")
    doc = env.get_template("report.md.j2")
    md_views = []
    for sv in set_views:
        md_views.append({**sv, "configs": sv["configs"].head(MD_MAX_ROWS, "summary.csv and report.html"),
                         "factor_tables": [{**f, "table": f["table"].head(MD_MAX_ROWS, "summary.csv")}
                                           for f in sv["factor_tables"]]})
    md_ctx = {**ctx, "overview": ctx["overview"].head(30, "report.html"),
              "verify_table": ctx["verify_table"].head(20, "verify.csv") if ctx["verify_table"] else None}
    base = _squeeze(doc.render(**md_ctx, set_blocks=[]))
    budget = MD_MAX_LINES - len(base.splitlines()) - 4
    blocks, left_out = [], []
    for v in md_views:
        block = _squeeze(set_tpl.render(s=v))
        n = len(block.splitlines()) + 1
        if n <= budget:
            blocks.append(block)
            budget -= n
        else:
            left_out.append(v["name"])
    if left_out:
        blocks.append(f"Sets {', '.join(left_out[:20])}{' ...' if len(left_out) > 20 else ''}: see report.html "
                      f"and summary.csv ({len(left_out)} sets left out here to keep this file short).")
    md_text = _squeeze(doc.render(**md_ctx, set_blocks=blocks))
    lines = md_text.splitlines()
    if len(lines) > MD_MAX_LINES:  # a guard: long ambiguity sections or the like
        md_text = "\n".join(lines[: MD_MAX_LINES - 1] + ["(truncated: see report.html)"]) + "\n"
    return html_text, md_text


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
        body = md.split("\n", 1)[1] if "\n" in md else md
        title = md.splitlines()[0].lstrip("# ") if md else "Ambiguity"
        out.append({"run_id": r.run_id, "title": title, "body": body.replace("\n## ", "\n### "), "png": png,
                    "name": f"ambiguity_{r.run_id[:8]}.png"})
    return out


MEASURED_INTRO = ("Runs on measured surfaces (target.name = measured): for the best run (lowest best_mse) of each "
                  "measured file and strategy, the detrended measurement beside the synthesized tile, and the ISO 25178 "
                  "areal parameters of both (ndf2hf.statistics.areal_parameters: the measurement as an open surface "
                  "without its missing points, the tile periodic when its boundary is). Also in measured.csv.")


def measured_view(views, left: int) -> dict | None:
    """The templates' measured section (None without measured runs)."""
    if not views:
        return None
    more = f"{left} more (file, strategy) pairs are not shown." if left else ""
    return {"intro": MEASURED_INTRO, "more": more,
            "runs": [{"run_id": v.run.run_id, "file": v.file, "strategy": v.run.strategy, "figure": v.figure,
                      "table": v.table} for v in views]}


def load_runs(uri: str, experiment: str, flt: str):
    from . import tracking
    from .report_data import search

    exp_id = tracking.experiment_id(uri, experiment)
    if exp_id is None:
        raise ReportError(f"mlflow.experiment {experiment!r} does not exist in {uri}")
    try:
        runs = search(uri, exp_id, flt)
    except Exception as e:  # MlflowException for a malformed filter
        if type(e).__name__ == "MlflowException":
            raise ReportError(f"report.filter: {describe_error(e)} (the filter was: {flt})") from None
        raise
    if not runs:
        raise ReportError(f"no synthesis runs in experiment {experiment!r} of {uri} match: {flt}")
    return runs


def render_enabled(mode: str) -> bool:
    """Whether the report renders (``report.render``): ``off`` never; ``auto`` when Mitsuba 3 can be
    imported (else one logged line); ``on`` always.

    Raises:
        ReportError: ``on`` without Mitsuba.
    """
    from .render import mitsuba_available

    if mode == "off":
        return False
    if mitsuba_available():
        return True
    if mode == "on":
        raise ReportError("report.render=on but Mitsuba 3 is not installed: pip install -e '.[render]'")
    logger.info("report.render=auto: Mitsuba 3 is not installed, so the report has no renders "
                "(pip install -e '.[render]', or report.render=off to say so)")
    return False


_OPTS = _config.ReportOptions


def build_report(uri: str, experiment: str, out: Path, *, user_filter: str = "", sweep_id: str | None = None,
                 threshold: float = 1.0, max_curves: int = 200, verify: int = 0, per_level: int = 20,
                 figure_sets: int = 8, bootstrap: int = 2000, render_mode: str = _OPTS.render,
                 render_pixels: int = _OPTS.render_pixels, render_spp: int = _OPTS.render_spp,
                 render_max: int = _OPTS.render_max) -> tuple[list[Path], list]:
    """Select the runs, write every output into ``out``; return the written files and the runs.

    ``render_mode`` (``report.render``: ``auto``/``on``/``off``), ``render_pixels``, ``render_spp``, ``render_max``: the
    renders made at report time (:class:`pipelines.config.ReportOptions`).

    Raises:
        ReportError: no such experiment, an invalid filter, no runs selected, or ``render_mode="on"``
        without Mitsuba.
    """
    from . import report_figures, report_measured, report_paper, report_verify, tracking

    t0 = time.perf_counter()
    rendering = render_enabled(render_mode)
    flt = selection_filter(user_filter, sweep_id)
    runs = load_runs(uri, experiment, flt)
    sets = group_sets(runs, bootstrap=bootstrap)
    out.mkdir(parents=True, exist_ok=True)
    files = write_tables(out, runs, sets)
    verdict = None
    if verify > 0:
        checks = report_verify.verify(uri, runs, verify, out)
        verdict = report_verify.verdict(checks, verify)
        files.append(out / "verify.csv")
    client = tracking.client(uri)
    figures: dict[str, list] = {}
    curve_budget = max_curves
    shown = sets[:figure_sets]
    allot = report_figures.render_allotment([len(report_figures.shown_strategies(s)) for s in shown],
                                            render_max if rendering else 0)
    settings = report_figures.RenderSettings(pixels=render_pixels, spp=render_spp)
    references: dict = {}  # reference renders per target, shared by its sets
    with tempfile.TemporaryDirectory() as tmp:
        for i, s in enumerate(shown):
            per = max(1, min(per_level, curve_budget // max(1, len(shown) - i)))
            try:
                figs = report_figures.set_figures(s, uri, client, Path(tmp), f"{i + 1:02d}", per_level=per,
                                                  threshold=threshold, render_surfaces=allot[i],
                                                  render_settings=settings, references=references)
            except Exception as e:  # noqa: BLE001 - a failed render (auto) costs the renders, not the report
                if render_mode == "on" or not allot[i]:
                    raise
                logger.warning("renders of set %s failed (%s): the report goes on without renders", s.name,
                               describe_error(e))
                allot = [0] * len(allot)
                figs = report_figures.set_figures(s, uri, client, Path(tmp), f"{i + 1:02d}", per_level=per,
                                                  threshold=threshold)
            curve_budget -= per
            figures[s.name] = figs
        ambiguity = ambiguity_sections(uri, experiment, Path(tmp)) if not sweep_id else []
        measured, measured_left = report_measured.measured_section(uri, runs, Path(tmp))
    if measured:
        files.append(report_measured.write_measured_csv(out, measured))
    set_views = []
    for s in sets:
        set_views.append({
            "name": s.name, "description": s.description, "n": len(s.runs),
            "fixed": ", ".join(f"{k}={v}" for k, v in s.fixed.items()),
            "configs": config_table(s, threshold).head(HTML_MAX_ROWS, "summary.csv"),
            "factor_tables": [factor_view(f, threshold) for f in s.tables],
            "figures": figures.get(s.name, []),
        })
    prows = report_paper.paper_rows(runs)
    by_name = {s.name: s for s in sets}
    meta = {"experiment": experiment, "tracking URI": uri, "filter": flt, "runs": str(len(runs)),
            "sets": str(len(sets)), "generated": time.strftime("%Y-%m-%d %H:%M:%S %Z")}
    if sweep_id:
        meta["sweep_id"] = sweep_id
    ctx = {"meta": meta, "css": CSS, "intro": INTRO, "verdict": verdict, "overview": overview_table(sets),
           "paper": paper_table(prows) if any(p.n for p in prows) else None, "paper_intro": PAPER_INTRO,
           "ambiguity": ambiguity, "verify_table": verify_table(verdict), "runs_table": runs_table(runs, sets),
           "n_runs": len(runs), "measured": measured_view(measured, measured_left),
           "runs_listed": [{"run_id": r.run_id, "set": r.set, "label": r.config_label(by_name[r.set].factors),
                            "command": r.command or "(no command tag)"} for r in runs] if len(runs) <= MD_MAX_RUNS else []}
    html_text, md_text = render(ctx, set_views)
    for v in measured:
        (out / v.figure.name).write_bytes(v.figure.png)
        files.append(out / v.figure.name)
    for a in ambiguity:
        (out / a["name"]).write_bytes(a["png"])
        files.append(out / a["name"])
    for figs in figures.values():
        for f in figs:
            for name, data in [(f.name, f.png), *f.files]:
                (out / name).write_bytes(data)
                files.append(out / name)
    (out / "report.html").write_text(html_text, encoding="utf-8")
    (out / "report.md").write_text(md_text, encoding="utf-8")
    logger.info("report on %d runs in %d sets: %.1f s", len(runs), len(sets), time.perf_counter() - t0)
    return [out / "report.html", out / "report.md", *files], runs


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
    r = conf.report
    try:
        files, runs = build_report(uri, conf.mlflow.experiment, out, user_filter=r.filter, sweep_id=r.sweep_id,
                                   threshold=r.threshold, max_curves=r.max_curves,
                                   verify=int(getattr(r, "verify", 0) or 0), render_mode=r.render,
                                   render_pixels=r.render_pixels, render_spp=r.render_spp,
                                   render_max=r.render_max)
    except ReportError as e:
        sys.stderr.write(f"{PROG}: error: {e}\n")
        sys.exit(1)
    run_id = tracking.log_report(
        uri, conf.mlflow.experiment, files,
        params={"filter": r.filter or "", "sweep_id": str(r.sweep_id), "threshold": str(r.threshold),
                "n_runs": str(len(runs)), "verify": str(getattr(r, "verify", 0)), "render": r.render,
                "render_pixels": str(r.render_pixels), "render_spp": str(r.render_spp),
                "render_max": str(r.render_max)},
        tags={"report_out": str(out), **({"sweep_id": r.sweep_id} if r.sweep_id else {})},
    )
    logger.info("report on %d runs: %s (MLflow run %s)", len(runs), out / "report.html", run_id)


def main() -> None:
    """Console script ``ndf2hf-report``: the command line checked (one line, exit 2), then Hydra."""
    from .cli import guard

    guard("report", PROG)
    task()


if __name__ == "__main__":
    from pipelines.cli import run_and_exit
    from pipelines.report import main as _main

    run_and_exit(_main)
