"""``python -m pipelines.ambiguity [overrides]``: one NDF, several surfaces, how different they are.

For one target NDF, synthesise K surfaces that differ in seed, strategy and correlation length
(``surfaces``: one list of synthesis overrides per surface, on top of ``common``), check that all
match the NDF (held-out metrics), and measure how far apart they are:

- height statistics: autocorrelation length and height RMS;
- masking: each surface's G1 against the target's Smith G1 (``g1_rmse``) and, between every
  pair, the RMS difference of their G1 curves (the runs' exact curves, ``masking.csv``'s
  ``g1_surface``). On a periodic heightfield that G1 is Smith's formula on the surface's own NDF
  (the ray cast's exact limit), so it cannot differ much between surfaces with one NDF; masking
  resolved by facet orientation (tilt bins, towards / away from the light, at 60-85
  degrees) can: ``g1_orientation_spread`` per surface (zero under Smith's assumption) and
  ``g1_by_orientation_rmse_between`` per pair;
- rendered appearance (Mitsuba 3, when installed): each surface's ``brdf_rel_error`` against the
  target's ``roughconductor`` and, between every pair, the mean relative difference of their
  rendered radiances over the light / view grid.

MLflow: one parent run ``ambiguity <id>`` (tag ``ndf2hf.kind=ambiguity``) with a figure of the
surfaces side by side, the masking overlay, and the tables (``ambiguity.md``, ``surfaces.csv``,
``pairs.csv``); every surface is a child run with everything a synthesis run logs (tag
``ndf2hf.kind=synthesize``, so the report pipeline includes them).
"""

from __future__ import annotations

import itertools
import logging
import math
import sys
import tempfile
import time
from pathlib import Path

import hydra
from hydra import compose
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from . import config as _config  # noqa: F401 - registers the schemas
from .jobs import ConfigError, describe_error, load_config, prepare

logger = logging.getLogger(__name__)
PROG = "ndf2hf-ambiguity"


def _jobs(cfg: DictConfig):
    """Compose and validate every surface's synthesis config (before any MLflow run)."""
    jobs = []
    for i, ov in enumerate(cfg.surfaces):
        overrides = [*map(str, cfg.common), *map(str, ov)]
        try:
            scfg = compose(config_name="config", overrides=overrides)
            job = prepare(load_config(scfg))
        except ConfigError as e:
            raise ConfigError(f"surfaces[{i}]: {e}") from None
        except Exception as e:  # noqa: BLE001 - Hydra / OmegaConf composition errors
            raise ConfigError(f"surfaces[{i}] ({' '.join(overrides)}): {describe_error(e)}") from None
        if job.conf.boundary != "periodic":
            raise ConfigError(f"surfaces[{i}]: boundary must be periodic (masking and rendering tile the surface)")
        if not job.conf.analysis.masking:
            raise ConfigError(f"surfaces[{i}]: analysis.masking must stay true (the comparison needs it)")
        jobs.append((overrides, scfg, job))
    if len(jobs) < 2:
        raise ConfigError(f"surfaces: need at least 2 surfaces to compare, got {len(jobs)}")
    return jobs


def _pairwise(names, values, fn):
    rows = []
    for (i, a), (j, b) in itertools.combinations(enumerate(values), 2):
        rows.append({"a": names[i], "b": names[j], "value": fn(a, b)})
    return rows


def explore(cfg: DictConfig, *, command_overrides: list[str] | None = None) -> dict:
    """Run the exploration described by the (composed) ambiguity config ``cfg``; Hydra's compose
    API must be initialised (the ``@hydra.main`` shell is; tests use ``initialize_config_dir``)."""
    try:
        OmegaConf.to_object(cfg)  # the schema's checks
    except Exception as e:  # noqa: BLE001
        raise ConfigError(describe_error(e)) from None
    import numpy as np
    import pandas as pd

    from . import plotting, render, tracking
    from .jobs import run_params
    from .recorder import RunRecorder
    from .synthesize import solve_and_record

    jobs = _jobs(cfg)
    c0 = jobs[0][2].conf
    uri = tracking.resolve_tracking_uri(cfg.mlflow.tracking_uri)
    try:
        exp_id = tracking.check_store(uri, cfg.mlflow.experiment)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    client = tracking.client(uri)
    amb_id = time.strftime("%Y%m%d-%H%M%S")
    tmp = Path(tempfile.mkdtemp(prefix="ndf2hf-ambiguity-"))
    parent = RunRecorder.start(
        uri, exp_id, run_name=f"ambiguity {amb_id}", source="pipelines.ambiguity", client=client,
        local_dir=tmp / "parent",
        tags={tracking.KIND_TAG: "ambiguity", "ambiguity_id": amb_id, "target": c0.target.name,
              "command": tracking.command_line("pipelines.ambiguity", command_overrides or [])},
        params={"common": " ".join(map(str, cfg.common)), "n_surfaces": str(len(jobs)),
                **{f"surface{i}": " ".join(map(str, ov)) for i, ov in enumerate(cfg.surfaces)}},
    )
    names, rows, hs, curves, brdfs, orients = [], [], [], [], [], []
    with parent:
        for i, (overrides, scfg, job) in enumerate(jobs):
            c = job.conf
            name = f"S{i} {job.strategy} seed{c.seed}" + (
                f" L{job.strategy_options['correlation_length']:g}" if "correlation_length" in job.strategy_options else "")
            logger.info("ambiguity %s: surface %d/%d: %s", amb_id, i + 1, len(jobs), " ".join(overrides))
            measured: dict = {}
            with RunRecorder.start(
                uri, exp_id, run_name=f"ambiguity {amb_id} {name}", source="pipelines.ambiguity", client=client,
                local_dir=tmp / f"s{i}",
                tags={tracking.KIND_TAG: "synthesize", "mlflow.parentRunId": parent.run_id, "ambiguity_id": amb_id,
                      "strategy": job.strategy, "target": c.target.name,
                      "command": tracking.command_line("pipelines.synthesize", overrides),
                      "config_hash": tracking.config_hash(run_params(c)),
                      tracking.ENV_TAG: tracking.environment_json()},
                params=run_params(c),
            ) as rec:
                if c.debug.fail_at_iteration is not None:
                    from .progress import Monitor

                    monitor = Monitor(None, rec, None, c.debug.fail_at_iteration)
                else:
                    monitor = None
                result, m = solve_and_record(job, rec, monitor=monitor, details=measured)
            run_id = rec.run_id
            h = result.heightfield
            # the run's own analysis measured these (the surfaces are periodic, masking is on)
            cur, orient = measured["masking"], measured["orientation"]
            br = measured.get("brdf")  # None without Mitsuba, for other targets, or analysis.render=off
            names.append(name)
            hs.append(h)
            curves.append(cur)
            orients.append(orient)
            brdfs.append(br)
            rows.append({
                "surface": name, "run_id": run_id, "strategy": job.strategy, "seed": c.seed,
                "correlation_length_option": job.strategy_options.get("correlation_length", math.nan),
                "best_mse": m["best_mse"], "heldout_rel_error": m.get("heldout_rel_error", math.nan),
                "wasserstein_theta_deg": m.get("wasserstein_theta_deg", math.nan),
                # the run's own analysis measured these (the surfaces are periodic)
                "autocorrelation_length": m["autocorrelation_length"], "height_rms": m["height_rms"],
                "g1_rmse_vs_smith": cur["g1_rmse"],
                "g1_orientation_spread": orient["orientation_spread_rms"],
                "brdf_rel_error": render.brdf_rel_error(br) if br is not None else math.nan,
                "g2_rmse_uncorrelated": m.get("g2_rmse_uncorrelated", math.nan),
                "g2_rmse_height_correlated": m.get("g2_rmse_height_correlated", math.nan),
                "wall_time_s": m["wall_time_s"],
            })
        surf = pd.DataFrame(rows)
        g1_pairs = _pairwise(names, curves, lambda a, b: float(np.sqrt(np.mean((a["measured"] - b["measured"]) ** 2))))
        pairs = pd.DataFrame([{**r, "g1_rmse_between": r.pop("value")} for r in g1_pairs])

        def by_orientation(a, b):  # RMS over directions x tilt bins x towards/away, where both have area
            x, y = np.asarray(a["g1_by_bin_split"]), np.asarray(b["g1_by_bin_split"])
            ok = np.isfinite(x) & np.isfinite(y)
            return float(np.sqrt(np.mean((x[ok] - y[ok]) ** 2))) if ok.any() else math.nan

        pairs["g1_by_orientation_rmse_between"] = [r["value"] for r in _pairwise(names, orients, by_orientation)]
        if all(b is not None for b in brdfs):
            app = _pairwise(names, brdfs, lambda a, b: float(np.mean(
                np.abs(np.asarray(a["heightfield"]) - np.asarray(b["heightfield"]))
                / np.maximum(0.5 * (np.asarray(a["heightfield"]) + np.asarray(b["heightfield"])), 1e-12))))
            pairs["appearance_rel_diff_between"] = [r["value"] for r in app]
        out = parent.local_dir
        surf.to_csv(out / "surfaces.csv", index=False)
        pairs.to_csv(out / "pairs.csv", index=False)
        plotting.save(plotting.plot_grid_3d([(h, n) for h, n in zip(hs, names)], dx=jobs[0][2].dx, ncols=min(4, len(hs))),
                      out / "surfaces.png")
        plotting.save(plotting.plot_masking_overlay(list(zip(names, curves))), out / "masking_overlay.png")
        md = ambiguity_markdown(surf, pairs, c0)
        (out / "ambiguity.md").write_text(md, encoding="utf-8")
        summary = {
            "n_surfaces": len(hs),
            "max_heldout_rel_error": float(surf["heldout_rel_error"].max()),
            "max_g1_rmse_vs_smith": float(surf["g1_rmse_vs_smith"].max()),
            "max_g1_rmse_between": float(pairs["g1_rmse_between"].max()),
            "max_g1_by_orientation_rmse_between": float(pairs["g1_by_orientation_rmse_between"].max()),
            "max_g1_orientation_spread": float(surf["g1_orientation_spread"].max()),
            "autocorrelation_length_min": float(surf["autocorrelation_length"].min()),
            "autocorrelation_length_max": float(surf["autocorrelation_length"].max()),
            "height_rms_min": float(surf["height_rms"].min()),
            "height_rms_max": float(surf["height_rms"].max()),
        }
        if "appearance_rel_diff_between" in pairs:
            summary["max_appearance_rel_diff_between"] = float(pairs["appearance_rel_diff_between"].max())
            summary["max_brdf_rel_error"] = float(surf["brdf_rel_error"].max())
        parent.log_metrics(summary)
        parent.log_files()
    return {"parent_run_id": parent.run_id, "markdown": md, "summary": summary}


def ambiguity_markdown(surf, pairs, c0) -> str:
    """The tables as Markdown (surfaces, then pairs)."""
    def table(df, cols):
        lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        for _, r in df.iterrows():
            cells = []
            for k in cols:
                v = r[k]
                cells.append(f"{v:.4g}" if isinstance(v, float) else str(v))
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)

    scols = ["surface", "run_id", "best_mse", "heldout_rel_error", "wasserstein_theta_deg",
             "autocorrelation_length", "height_rms", "g1_rmse_vs_smith", "g1_orientation_spread",
             "g2_rmse_uncorrelated", "g2_rmse_height_correlated", "brdf_rel_error", "wall_time_s"]
    pcols = [c for c in ("a", "b", "g1_rmse_between", "g1_by_orientation_rmse_between",
                         "appearance_rel_diff_between") if c in pairs]
    verdict = ""
    if surf["g2_rmse_uncorrelated"].notna().any():
        closer = (surf["g2_rmse_height_correlated"] < surf["g2_rmse_uncorrelated"]).sum()
        verdict = (f"\n\nJoint masking-shadowing: the height-correlated Smith form is the closer one on {closer} of "
                   f"{len(surf)} surfaces (RMS over the direction pairs, by autocorrelation length in the table).")
    return (f"# Ambiguity: {len(surf)} surfaces, target {c0.target.name}, {c0.resolution}x{c0.resolution}\n\n"
            "## Surfaces\n\n" + table(surf, scols) + verdict + "\n\n## Between surfaces\n\n" + table(pairs, pcols)
            + "\n")


@hydra.main(config_path=str(_config.CONF_DIR), config_name="ambiguity", version_base="1.3")
def task(cfg: DictConfig) -> None:
    try:
        out = explore(cfg, command_overrides=[str(o) for o in HydraConfig.get().overrides.task])
    except ConfigError as e:
        sys.stderr.write(f"{PROG}: error: {e}\n")
        sys.exit(2)
    sys.stdout.write(out["markdown"])
    sys.stdout.write(f"\nMLflow parent run {out['parent_run_id']}\n")
    sys.stdout.flush()


def check(cfg: DictConfig) -> None:
    _jobs(cfg)


def main() -> None:
    """Console script ``ndf2hf-ambiguity``: the command line checked (one line, exit 2), then Hydra."""
    from .cli import guard

    guard("ambiguity", PROG, check=check)
    task()


if __name__ == "__main__":
    from pipelines.cli import run_and_exit
    from pipelines.ambiguity import main as _main

    run_and_exit(_main)
