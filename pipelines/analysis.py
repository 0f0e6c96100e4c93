"""What every run leaves besides the solve: artifacts, evaluation metrics and per-run analyses.

:func:`write_artifacts` writes the contract's files into a folder (the run recorder's) and returns
the evaluation metrics; :func:`analyse` adds masking, rendered appearance and the mesh
(``analysis.*``). The result's NDF is measured once here and shared by the files and metrics.
:func:`write_artifacts` starts the masking cast and the render in background threads as soon as
it has the heightfield (the cast's kernels release the GIL; Mitsuba's scene build holds it), writes
the other files meanwhile, and :func:`analyse` collects them; the results are those of an in-line
analysis. (Rendering in the background was measured slower while the cast had 62 directions; with
16, now that the curves are exact, it was no slower and about 1 s sooner in most interleaved
1024^2 runs on a shared 2-core machine, see README.)

To add a per-run analysis (two files): a function in the core (``ndf2hf/``) that measures it, and
here an ``analysis.*`` key in :class:`AnalysisConf` plus a block in :func:`analyse` that writes its
file and returns its metrics.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from ndf2hf.options import check_choice, check_float, check_int

logger = logging.getLogger(__name__)


@dataclass
class AnalysisConf:
    """What each run measures on its heightfield besides the NDF (``ndf2hf.masking``,
    ``pipelines.render``, ``ndf2hf.mesh``).

    ``masking`` (periodic runs only): the surface's masking G1 against the target's Smith G1 on
    incidences 0..85 degrees every ``masking_theta_step`` at azimuths ``masking_phi``, from the
    exact visible-area identity (Smith's formula on the surface's own facets, which the ray cast
    converges to; ``g1_rmse``, ``masking.csv``, ``masking.png``), and ray-cast masking resolved by
    facet orientation (``g1_orientation_spread``) with ``masking_samples`` rays per direction (null:
    enough that ``g1_sampling_rmse``, the ray-cast G1 of the directions cast minus the exact one,
    stays below 2e-3 at every size); ``g2``: joint masking-shadowing G2 on
    :func:`ndf2hf.g2.g2_pairs` from the same cast (``g2.csv``, ``g2.png``, ``g2_rmse_*``).
    ``render``: ``auto`` (if Mitsuba is installed), ``on`` (required) or ``off``; ``render_spp``
    samples per pixel, ``render_pixels`` per side.
    ``mesh``: export the heightfield as ``ply``, ``obj`` or ``none``, for heightfields of at most
    ``mesh_max_points`` points (512^2: a 10 MB PLY; a 1024^2 one is 52 MB, which ``heightfield.npy``,
    8 MB, determines exactly: ``ndf2hf.mesh.export_mesh`` writes it from there).
    """

    masking: bool = True
    masking_theta_step: float = 5.0
    masking_phi: list = field(default_factory=lambda: [0.0, 45.0, 90.0])
    masking_samples: Optional[int] = None
    g2: bool = True
    render: str = "auto"
    render_spp: int = 16
    render_pixels: int = 64
    mesh: str = "ply"
    mesh_max_points: int = 512 * 512

    def __post_init__(self):
        check_float("analysis.masking_theta_step", self.masking_theta_step, lo=0.0, lo_open=True, hi=85.0)
        if not self.masking_phi or not all(isinstance(v, (int, float)) for v in self.masking_phi):
            raise ValueError(f"analysis.masking_phi must be a non-empty list of azimuths in degrees, got {self.masking_phi!r}")
        if self.masking_samples is not None:
            check_int("analysis.masking_samples", self.masking_samples, lo=1)
        check_choice("analysis.render", self.render, ["auto", "on", "off"])
        check_int("analysis.render_spp", self.render_spp, lo=1, hi=4096)
        check_int("analysis.render_pixels", self.render_pixels, lo=4, hi=2048)
        check_choice("analysis.mesh", self.mesh, ["ply", "obj", "none"])
        check_int("analysis.mesh_max_points", self.mesh_max_points, lo=4)




def summary_metrics(result) -> dict[str, float]:
    init = float(result.initial_loss)
    return {
        "best_mse": float(result.loss),
        "initial_mse": init,
        "iterations_done": int(result.n_iters),
        "wall_time_s": float(result.wall_time_s),
        "iterations_per_s": float(result.iterations_per_s),
        "n_accepted": int(result.n_accepted),
        "best_over_initial": float(result.loss) / init if init > 0 else float("nan"),
    }


def write_artifacts(out: Path, job, result, details: dict | None = None, *, draw=None,
                    references: ReferencesAhead | None = None) -> dict[str, float]:
    """Write every artifact into ``out``; return the evaluation metrics.

    ``draw``: a callable taking the per-run figure requests (:func:`pipelines.figure_requests.ndf_png_request`,
    ...) to draw them elsewhere (:mod:`pipelines.figure_drawer`); None draws them here.
    ``references``: the target's reference renders started with the job (:func:`start_references`)."""
    import numpy as np

    import ndf2hf
    from ndf2hf.statistics import autocorrelation_length
    from ndf2hf.surfaces import height_rms
    from ndf2hf.targets import save_heightfield_png

    from .figure_requests import heightfield_3d_png_request, ndf_png_request

    c = job.conf
    out.mkdir(parents=True, exist_ok=True)
    h = np.asarray(result.heightfield, dtype=np.float64)
    # the cast and the render run in the background while this thread writes (the cast's kernels
    # release the GIL; the render competes for it, Mitsuba's scene build holds it)
    masking = _Background(_masking, job, h) if _masking_wanted(c) else None
    rendering = _Background(_render, job, h, references) if _render_wanted(job) else None
    np.save(out / "heightfield.npy", h)
    from ndf2hf.geometry import facets

    f = facets(h, boundary=c.boundary, dx=job.dx, dy=job.dy)  # once, for every binning below
    measured = ndf2hf.measure_ndf(h, theta_edges=job.theta_edges, phi_edges=job.phi_edges,
                                  boundary=c.boundary, dx=job.dx, dy=job.dy, facets_of_h=f)
    job.target_ndf.to_csv(out / "target_ndf.csv")
    measured.to_csv(out / "measured_ndf.csv")
    png_lo, png_hi = save_heightfield_png(h, out / "heightfield.png")  # 0 and 65535 stand for these
    figures = [ndf_png_request(out / "ndf.png", job.target_ndf, measured, mse=result.loss,
                               title=f"{job.strategy}: target beside measured NDF"),
               heightfield_3d_png_request(out / "heightfield_3d.png", h, reference=job.target_heightfield, dx=job.dx)]
    _draw(figures, draw)
    if job.target_heightfield is not None:
        np.save(out / "target_heightfield.npy", job.target_heightfield)
    hist = result.history
    np.savetxt(out / "history.csv",
               np.column_stack([hist.iteration, hist.mse, hist.best_mse, hist.temperature, hist.acceptance_rate]),
               delimiter=",", header="iteration,mse,best_mse,temperature,acceptance_rate", comments="",
               fmt=["%d", "%.17g", "%.17g", "%.17g", "%.17g"])
    metrics = ndf2hf.evaluate(h, job.target, theta_edges=job.theta_edges, phi_edges=job.phi_edges,
                              boundary=c.boundary, dx=job.dx, dy=job.dy, heldout_factor=c.ndf.heldout_factor,
                              measured=measured, target_ndf=job.target_ndf, facets_of_h=f)
    del f
    metrics.pop("mse", None)  # == best_mse; the name "mse" is the curve
    periodic = c.boundary == "periodic"
    metrics["autocorrelation_length"] = autocorrelation_length(h, dx=job.dx, dy=job.dy, periodic=periodic)
    metrics["height_rms"] = height_rms(h)
    metrics.update(second_order(job, h, periodic))
    if getattr(job.target, "unit", None) is not None:  # a measured target: a tile in its units
        from ndf2hf.io import write_maps, write_topography

        write_topography(out / "heightfield.nc", h, dx=job.dx, dy=job.dy, unit=job.target.unit, periodic=periodic)
        write_maps(out / "heightfield", h, dx=job.dx, dy=job.dy, unit=job.target.unit, periodic=periodic)
    metrics["height_min"], metrics["height_max"] = png_lo, png_hi
    metrics.update(analyse(out, job, h, details, masking=masking, rendering=rendering, draw=draw))
    return metrics


class _Background:
    """``fn(*args, **kwargs)`` in a daemon thread, started at once; :meth:`get` waits and returns its result
    (or raises its exception). The ray cast's kernels release the GIL; the render competes for it
    (Mitsuba's scene build holds it). Both run beside the single-threaded work of
    :func:`write_artifacts` (figures, PNG, evaluation); their results do not depend on it."""

    def __init__(self, fn, *args, **kwargs):
        import threading

        self._result = self._error = None
        self._thread = threading.Thread(target=self._run, args=(fn, args, kwargs), daemon=True,
                                        name=f"ndf2hf-{fn.__name__.strip('_')}")
        self._thread.start()

    def _run(self, fn, args, kwargs):
        try:
            self._result = fn(*args, **kwargs)
        except BaseException as e:  # noqa: BLE001 - re-raised by get(), in the caller's thread
            self._error = e

    def get(self):
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._result


def _masking_wanted(c) -> bool:
    return bool(c.analysis.masking) and c.boundary == "periodic"


def _render_wanted(job) -> bool:
    """Whether :func:`analyse` renders (``analysis.render`` not off, Mitsuba installed, a target
    with a Mitsuba BSDF); :func:`analyse` says why not."""
    from . import render

    return job.conf.analysis.render != "off" and render.mitsuba_available() and job.target.bsdf() is not None


def _render(job, h, references: "ReferencesAhead | None" = None):
    """The heightfield beside its target's BRDF for the default light / view pairs
    (``analysis.render``); the references rendered beside the solve (:func:`start_references`),
    waited for first (one render at a time), when there are."""
    from . import render

    c = job.conf
    a = c.analysis
    refs = references.get() if references is not None else None
    return render.render_pairs(h, job.target, dx=job.dx, boundary=c.boundary, spp=a.render_spp,
                               pixels=a.render_pixels, seed=c.seed, tiles=render_tiles(h), references=refs)


class ReferencesAhead:
    """The target's reference renders (:func:`pipelines.render.render_references`), made in a
    background thread from the job's start, beside its solve, on one thread fewer than the job
    may use until :meth:`solved`; :func:`_render` takes them (re-rendered there, should the
    heightfield's shape call for another tiling than the one expected)."""

    def __init__(self, job, shape: tuple[int, int]):
        from . import render

        a, c = job.conf.analysis, job.conf
        render.spare_core()
        self._task = _Background(render.render_references, job.target, spp=a.render_spp, pixels=a.render_pixels,
                                 seed=c.seed, tiles=_tiles(shape))

    def solved(self) -> None:
        """The solve has ended: the references may use every thread."""
        from . import render

        render.release_core()

    def get(self):
        """The references (or None when rendering them failed: :func:`_render` renders them then)."""
        try:
            return self._task.get()
        except Exception as e:  # noqa: BLE001 - rendered again with the heightfield, which reports
            logger.debug("reference renders ahead failed: %s", e)
            return None


def start_references(job) -> ReferencesAhead | None:
    """At a job's start: its target's reference renders in the background, if it renders
    (:func:`_render_wanted`), its output shape is known (``resolution``, no starting surface) and
    the job may use a second core (:func:`ndf2hf.threads.max_threads`; the solvers' loops run on
    one): else they are rendered after the solve, as before."""
    from ndf2hf.threads import max_threads

    if max_threads() < 2 or not _render_wanted(job) or job.conf.resume:
        return None
    n = int(job.conf.resolution)  # an int in the schema (SynthesizeConfig): the output is n x n
    return ReferencesAhead(job, (n, n))


def _masking(job, h):
    """The run's masking analysis (``analysis.masking``, :func:`ndf2hf.masking.masking_analysis`):
    exact curves, and orientation-resolved masking and G2 from one cast."""
    import numpy as np

    from ndf2hf.g2 import g2_pairs
    from ndf2hf.masking import ORIENTATION_DIRECTIONS, masking_analysis

    c = job.conf
    a = c.analysis
    theta = np.arange(0.0, 85.0 + 1e-9, a.masking_theta_step)
    return masking_analysis(h, job.target, theta_deg=theta, phi_deg=a.masking_phi,
                            orientation_directions=ORIENTATION_DIRECTIONS,
                            g2_pairs=g2_pairs() if a.g2 else None, dx=job.dx, n_samples=a.masking_samples,
                            rng=c.seed)


def second_order(job, h, periodic: bool) -> dict[str, float]:
    """Against a target that is a surface (measured or heightfield): ``psd_log_rmse`` (over the band
    both resolve) and ``target_autocorrelation_length`` (contract definitions); else nothing."""
    import math

    from ndf2hf.statistics import autocorrelation_length, psd_log_rmse

    t = job.target
    th = getattr(t, "heightfield", None)
    if th is None or min(h.shape) < 16 or min(th.shape) < 16:
        return {}
    t_periodic = getattr(t, "boundary", "open") == "periodic"
    t_dy = getattr(t, "dy", None) or getattr(t, "dx", 1.0)
    out = {"target_autocorrelation_length": autocorrelation_length(th, dx=t.dx, dy=t_dy, periodic=t_periodic)}
    try:
        out["psd_log_rmse"] = psd_log_rmse(h, th, job.dx, job.dy, periodic=periodic, target_dx=t.dx,
                                           target_dy=t_dy, target_periodic=t_periodic)
    except ValueError as e:  # no common band (very different scales)
        logger.info("psd_log_rmse not measured: %s", e)
        out["psd_log_rmse"] = math.nan
    return out


_SAID: set[str] = set()


def _say_once(key: str, msg: str, *args) -> None:
    if key not in _SAID:
        _SAID.add(key)
        logger.info(msg, *args)


#: Mitsuba 3's scalar variant crashed here (segfault) on meshes above about 2^20 triangles; keep
#: the 3 x 3 tiling below that and render a single copy of larger heightfields (their borders
#: are then a small fraction of the view).
MAX_RENDER_TRIANGLES = 1_000_000


def render_tiles(h) -> int:
    return _tiles(h.shape)


def _tiles(shape) -> int:
    return 3 if 2 * 9 * int(shape[0]) * int(shape[1]) <= MAX_RENDER_TRIANGLES else 1


def _draw(requests: list[dict], draw) -> None:
    """Figure requests (:mod:`pipelines.figure_requests`) drawn by ``draw`` (elsewhere, as
    :func:`write_artifacts` takes it), or here when it is None."""
    if draw is not None:
        draw(requests)
        return
    from . import plotting  # matplotlib, only where figures are drawn

    for req in requests:
        plotting.draw_request(req)


def _plot(path: Path, plot: str, data: dict, draw) -> None:
    """``plotting.plot_<plot>(data)`` to ``path`` (:func:`pipelines.figure_requests.plot_request`), by :func:`_draw`."""
    from .figure_requests import plot_request

    _draw([plot_request(path, plot, data)], draw)


def analyse(out: Path, job, h, details: dict | None = None, *, masking: _Background | None = None,
            rendering: _Background | None = None, draw=None) -> dict[str, float]:
    """Masking against Smith G1, rendered appearance and the mesh export (``analysis.*``); writes
    ``masking.csv``/``.png``, ``brdf.csv``, ``appearance.png`` and ``heightfield.<ply|obj>``.

    ``details``, if given, receives what was measured (``masking``: the masking curves,
    ``orientation``: masking by facet orientation, ``brdf``: the BRDF table) for callers that
    compare surfaces (:mod:`pipelines.ambiguity`). ``masking``: the masking analysis already
    started in the background (:func:`write_artifacts`), else it is measured here; ``rendering``
    likewise for the renders. ``draw``: as for :func:`write_artifacts` (the figures drawn elsewhere)."""
    details = {} if details is None else details
    c = job.conf
    a = c.analysis
    metrics: dict[str, float] = {}
    if a.mesh != "none" and h.size > a.mesh_max_points:
        _say_once("mesh", "no heightfield.%s above analysis.mesh_max_points=%d points (this one has %d); "
                  "heightfield.npy holds it exactly: ndf2hf.mesh.export_mesh(np.load('heightfield.npy'), "
                  "'heightfield.%s', boundary='%s')", a.mesh, a.mesh_max_points, h.size, a.mesh, c.boundary)
    elif a.mesh != "none":
        from ndf2hf.mesh import export_mesh

        export_mesh(h, out / f"heightfield.{a.mesh}", dx=job.dx, boundary=c.boundary)
    renders = False
    if a.render != "off":
        from . import render

        if not render.mitsuba_available():
            if a.render == "on":
                raise RuntimeError("analysis.render=on but Mitsuba 3 is not installed: pip install -e '.[render]'")
            _say_once("render", "Mitsuba 3 is not installed: rendered appearance skipped (pip install -e '.[render]')")
        elif job.target.bsdf() is None:  # Mitsuba is not imported for targets it cannot render
            _say_once("render-target", "rendered appearance needs a target with a Mitsuba BSDF (beckmann, ggx): skipped")
        else:
            renders = True
    # the masking first: it is ready before the render at large sizes, so its figures are drawn
    # (aside) while the render still runs
    metrics.update(_masking_artifacts(out, job, h, details, masking, draw))
    if renders:
        pairs = rendering.get() if rendering is not None else _render(job, h)
        table = render.brdf_table(pairs)
        table.to_csv(out / "brdf.csv", index=False)
        _plot(out / "appearance.png", "appearance", render.appearance_figure_data(pairs=pairs), draw)
        metrics["brdf_rel_error"] = render.brdf_rel_error(table)
        details["brdf"] = table
    return metrics


def _masking_artifacts(out: Path, job, h, details: dict, masking: _Background | None, draw) -> dict[str, float]:
    """``masking.csv``/``.png`` and ``g2.csv``/``.png`` (``analysis.masking``); their metrics."""
    c = job.conf
    a = c.analysis
    metrics: dict[str, float] = {}
    if a.masking and c.boundary != "periodic":
        _say_once("masking", "masking is measured on periodic heightfields only (boundary=%s): skipped", c.boundary)
    elif a.masking:
        from ndf2hf.g2 import g2_to_csv
        from ndf2hf.masking import masking_curves_to_csv

        # exact curves; one cast for orientation-resolved masking and G2 (every direction's rays shared)
        m = masking.get() if masking is not None else _masking(job, h)
        masking_curves_to_csv(m.curves, out / "masking.csv")
        _plot(out / "masking.png", "masking", m.curves, draw)
        metrics.update(m.metrics())  # g1_rmse, g1_max_abs, g1_sampling_rmse, n_rays, g1_orientation_spread, g2_*
        if m.g2 is not None:
            g2_to_csv(m.g2, out / "g2.csv")
            _plot(out / "g2.png", "g2", m.g2.table, draw)
        details.update(masking=m.curves, orientation=m.orientation, g2=m.g2)
    return metrics
