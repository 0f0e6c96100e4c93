"""The report's figures, per comparable set: median best-MSE curves with interquartile bands per
level (annealing moves and projection iterations on separate axes), the best heightfield per
strategy on one colour and z scale, the NDF of the set's best run, and renders made at report time
(Mitsuba 3) of the few best surfaces the report shows.

Curves are read for the runs shown only: at most ``per_level`` runs per level (an even,
deterministic pick over the level's runs sorted by run id), from the ``mse`` metric history.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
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
    #: Further files written beside it, ``(name, bytes)`` (not embedded).
    files: list = field(default_factory=list)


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


@dataclass
class Surface:
    """A surface the report shows: the best run of a strategy in a set and its heightfield."""

    strategy: str
    run: object
    h: np.ndarray


#: Surfaces shown per set: the best of at most this many strategies.
MAX_SURFACES = 6


def shown_strategies(s: RunSet) -> list[str]:
    """The strategies whose best surface the set's figures show."""
    return s.strategies[:MAX_SURFACES]


def best_surfaces(s: RunSet, uri: str, tmp: Path) -> list[Surface]:
    """The best run's heightfield (lowest best_mse) of each of :func:`shown_strategies`; a run
    whose ``heightfield.npy`` cannot be read is left out with a warning."""
    from . import tracking

    out = []
    for strat in shown_strategies(s):
        r = _best([r for r in s.runs if r.strategy == strat])
        if r is None:
            continue
        try:
            p = tracking.download_artifact(uri, r.run_id, "heightfield.npy", tmp / r.run_id)
            out.append(Surface(strat, r, np.load(p, allow_pickle=False)))
        except Exception as e:  # noqa: BLE001 - a missing artifact leaves a gap, not a failed report
            logger.warning("no heightfield.npy for run %s: %s", r.run_id, e)
    return out


def _dx(s: RunSet) -> float:
    return float(dict(s.key).get("dx", "1.0"))


def heightfields_figure(s: RunSet, surfaces: list[Surface], tag: str):
    if not surfaces:
        return None
    fields = [(v.h, f"{v.strategy}: run {v.run.run_id[:8]}\nbest MSE {v.run.metric('best_mse'):.4g}") for v in surfaces]
    unit = s.runs[0].tags.get("unit", "")
    fig = plotting.plot_grid_3d(fields, dx=_dx(s), ncols=min(3, len(fields)), shared=True, unit=unit)
    return Figure(f"heightfields_{tag}.png", "Best heightfield per strategy", plotting.to_png_bytes(fig),
                  "Green is low, red is high (as the seed paper's figures 7 and 9); one colour and z scale for all "
                  "panels; lengths in the unit of dx. Runs: " + ", ".join(v.run.run_id for v in surfaces) + ".")


# --- renders at report time ---------------------------------------------------------------------
@dataclass(frozen=True)
class RenderSettings:
    """What the report renders with (``report.render_*``): image side and samples per pixel."""

    pixels: int
    spp: int


def render_allotment(counts: list[int], budget: int) -> list[int]:
    """How many surfaces to render per set: ``budget`` dealt round-robin over the sets (in report
    order) so that each set's best surface comes before any set's second; ``counts`` are the
    surfaces each set shows."""
    out = [0] * len(counts)
    while budget > 0 and any(o < c for o, c in zip(out, counts)):
        for i, c in enumerate(counts):
            if budget > 0 and out[i] < c:
                out[i] += 1
                budget -= 1
    return out


def _param_value(v: str):
    """A logged param back as the config value it was (``None``, numbers, booleans, ``{}``)."""
    import yaml

    if v == "None":
        return None
    try:
        return yaml.safe_load(v)
    except yaml.YAMLError:
        return v


def set_target(s: RunSet):
    """The set's target, rebuilt from its logged ``target.*``, ``boundary`` and ``dx`` params
    through the target's config schema and :func:`pipelines.jobs.target_params` (what a run
    does). Raises ``ValueError``, ``TypeError`` or ``OSError`` when it cannot be (e.g. its file is
    gone)."""
    from types import SimpleNamespace

    from ndf2hf.targets import make_target

    from .config import TARGET_SCHEMAS
    from .jobs import target_params

    d = dict(s.key)
    kind = d.get("target.name", "?")
    if kind not in TARGET_SCHEMAS:
        raise ValueError(f"unknown target {kind!r}")
    fields = {k[len("target."):]: _param_value(v) for k, v in d.items() if k.startswith("target.")}
    conf = SimpleNamespace(target=TARGET_SCHEMAS[kind](**fields), boundary=d.get("boundary", "open"), dx=_dx(s))
    kind, params, _ = target_params(conf)  # its ConfigError is a ValueError
    return make_target(kind, **params)


def _render_png(img: np.ndarray, vmax: float) -> bytes:
    import io

    import matplotlib.image

    buf = io.BytesIO()
    matplotlib.image.imsave(buf, img, cmap="gray", vmin=0.0, vmax=vmax, format="png")
    return buf.getvalue()


def renders_figure(s: RunSet, surfaces: list[Surface], tag: str, settings: RenderSettings,
                   references: dict | None = None):
    """Renders of ``surfaces`` (Mitsuba, :func:`pipelines.render.render_views`) beside the target's
    BRDF (:func:`pipelines.render.render_reference_views`, when the target has one), one row per
    surface, one column per pair of :data:`pipelines.render.REPORT_DIRECTIONS`, one grey scale.
    Each render is also written as its own PNG (``render_<tag>_<row>_<col>.png``, exactly
    ``pixels`` x ``pixels``: :attr:`Figure.files`). ``references`` caches the reference renders
    per target across sets (sets of one target at several resolutions share it)."""
    from . import render
    from .analysis import render_tiles

    if not surfaces:
        return None
    directions = render.REPORT_DIRECTIONS
    references = {} if references is None else references
    d = dict(s.key)
    rows, spps = [], []
    for v in surfaces:
        spps.append(render.surface_spp(v.h.shape, settings.pixels, settings.spp))
        imgs = render.render_views(v.h, dx=_dx(s), boundary=d.get("boundary", "open"), directions=directions,
                                   spp=spps[-1], pixels=settings.pixels, tiles=render_tiles(v.h))
        rows.append((f"{v.strategy} (run {v.run.run_id[:8]})", imgs))
    ref_note = ""
    key = (tuple((k, v) for k, v in s.key if k.startswith("target.")), d.get("boundary"), d.get("dx"), settings)
    try:
        if key not in references:
            target = set_target(s)
            references[key] = ("target BRDF" if target.name != "heightfield" else "target heightfield",
                               render.render_reference_views(target, directions=directions, pixels=settings.pixels,
                                                             spp=render.reference_spp(settings.spp)))
        rows.insert(0, references[key])
    except (ValueError, TypeError, OSError) as e:
        ref_note = f" No reference: {e}."
        logger.info("renders of set %s without a reference: %s", s.name, e)
    vmax = render.display_max([img for _, imgs in rows for img in imgs])
    columns = [f"light ({lt:g}, {lp:g}) view ({vt:g}, {vp:g})" for (lt, lp), (vt, vp) in directions]
    fig = plotting.plot_renders(rows, columns, vmax=vmax, title="rendered at report time (Mitsuba 3)\nheightfield "
                                "mesh (smooth conductor) and the target's BRDF")
    files = [(f"render_{tag}_{i}_{j}.png", _render_png(img, vmax)) for i, (_, imgs) in enumerate(rows)
             for j, img in enumerate(imgs)]
    return Figure(f"renders_{tag}.png", "Rendered appearance of the best surfaces", plotting.to_png_bytes(fig),
                  f"Mitsuba 3 at report time, {settings.pixels} x {settings.pixels} px, "
                  f"{'/'.join(str(n) for n in spps)} samples per pixel for the surfaces (a quarter of "
                  f"{settings.spp} where a pixel sees at most half a cell) and {render.reference_spp(settings.spp)} for "
                  f"the flat reference, a disk light of "
                  f"{render.DEFAULT_LIGHT_SIZE:g} degrees, single scattering; one grey scale (0 to the 99th "
                  f"percentile). Runs: {', '.join(v.run.run_id for v in surfaces)}.{ref_note} "
                  f"Each render alone: {files[0][0]} ... {files[-1][0]}.", files=files)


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


def set_figures(s: RunSet, uri: str, client, tmp: Path, tag: str, *, per_level: int, threshold: float,
                render_surfaces: int = 0, render_settings: RenderSettings | None = None,
                references: dict | None = None):
    """The set's figures; with ``render_surfaces`` > 0, renders of that many of its best surfaces
    (best best_mse first) as well."""
    surfaces = best_surfaces(s, uri, tmp)
    figs = [curves_figure(s, client, per_level=per_level, threshold=threshold, tag=tag),
            heightfields_figure(s, surfaces, tag), ndf_figure(s, uri, tmp, tag)]
    if render_surfaces > 0 and render_settings is not None:
        shown = sorted(surfaces, key=lambda v: (v.run.metric("best_mse"), v.run.run_id))[:render_surfaces]
        figs.append(renders_figure(s, shown, tag, render_settings, references))
    return [f for f in figs if f is not None]
