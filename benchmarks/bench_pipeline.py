"""What a job costs around its solve, beside the floor measured in the same run.

    python benchmarks/bench_pipeline.py [--quick] [--skip-parallel] [--skip-large] [--only-large]

Prints markdown tables:

1. **Floor** (in one process): importing MLflow and opening an existing sqlite store (a fresh
   interpreter), a bare MLflow run with tags, params, metrics and 8 small artifacts, one Agg
   figure at dpi 110, ``np.save`` of an 8x8 array.
2. **Steady cost of one more 8x8 sweep job** (``experiment=paper_final``, every artifact): the
   difference between a sequential sweep of N2 and of N1 jobs divided by N2 - N1 (Hydra included),
   and in-process ``run_job`` calls (no Hydra).
3. **One 8x8 run on an existing store**, whole process, against the import-and-open floor.
4. **Parallel launcher** on both cores against serial: 16 single-threaded annealing jobs with a
   1.5 s time budget (equal work), and 8 short jobs; beside them the machine's ceiling, two bare
   solves of the 16 jobs' kind at once against one (:func:`two_solves`).
5. **1024x1024 GGX projection with the default analysis**: the whole job against the solver's own
   ``wall_time_s`` (``--only-large`` runs this section alone; ``--phases`` adds the time of each
   phase, by wrapping the functions listed in :data:`PHASES`).

Everything runs on scratch stores under a temporary folder. Times are wall-clock seconds; the
machine is shared, so read the ratios (each measured beside its floor), not single numbers.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
ENV = {**os.environ, "MLFLOW_DISABLE_TELEMETRY": "true", "PYTHONPATH": str(ROOT)}


#: The parallel launcher's rows: (overrides, budget, number of jobs). ``fixed`` is ``long`` with
#: equal work instead of equal time: 6M moves a job, about what a 1.5 s budget makes here
#: (``ab_pipeline.py parallel-fixed`` only).
PARALLEL_ROWS = {
    "long": (["strategy=theta", "resolution=64", "boundary=periodic", "iterations=1000000000",
              "analysis.masking=false", "analysis.render=off"], "time_budget_s=1.5", 16),
    "short": (["experiment=paper_final"], "time_budget_s=null", 8),
    "fixed": (["strategy=theta", "resolution=64", "boundary=periodic", "iterations=6000000",
               "analysis.masking=false", "analysis.render=off"], "time_budget_s=null", 16),
}

#: CPU seconds (user + system) of the last command :func:`_run` ran, its children included.
LAST_CPU = [0.0]


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run(args, cwd, root: Path = ROOT) -> float:
    """Wall seconds of ``python ARGS`` with the code of checkout ``root`` (its CPU seconds in
    :data:`LAST_CPU`)."""
    c0 = _children_cpu()
    t = time.perf_counter()
    env = ENV if root == ROOT else {**ENV, "PYTHONPATH": str(root)}
    p = subprocess.run([PY, *args], cwd=cwd, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t
    LAST_CPU[0] = _children_cpu() - c0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return dt


def synth(tmp: Path, *overrides: str, multirun: bool = False, root: Path = ROOT) -> float:
    uri = f"sqlite:///{tmp / 'store.db'}"
    args = ["-m", "pipelines.synthesize", *(["-m"] if multirun else []), *overrides,
            f"mlflow.tracking_uri={uri}", f"hydra.run.dir={tmp / 'out'}", f"hydra.sweep.dir={tmp / 'multi' / str(time.time_ns())}",
            "progress=false"]
    return _run(args, tmp, root)


def job_phase(tmp: Path, seeds) -> tuple[float, float]:
    """``(seconds, moves)`` of the runs of ``tmp``'s store with these seeds: seconds from the first
    job run's start to the last one's end (MLflow's own times: the sweep without its process
    start-up) and their moves (``iterations_done``) in all. Jobs with a time budget make as many
    moves as their CPU allows: the moves per second of two sweeps compare what each got done."""
    from mlflow import MlflowClient

    c = MlflowClient(f"sqlite:///{tmp / 'store.db'}")
    exp = c.get_experiment_by_name("ndf2hf").experiment_id
    seeds = {str(s) for s in seeds}
    runs = [r for r in c.search_runs([exp], max_results=5000)
            if r.data.tags.get("ndf2hf.kind") == "synthesize" and r.data.params.get("seed") in seeds]
    return ((max(r.info.end_time for r in runs) - min(r.info.start_time for r in runs)) / 1e3,
            float(sum(r.data.metrics.get("iterations_done", 0.0) for r in runs)))


def _budgeted_solve(seed: int, budget: float, barrier, moves) -> None:
    """The ``parallel-long`` jobs' solve alone (theta, 64x64 periodic, the default target: the
    paper's 8x8 uniform heights, seed 2024), ``budget`` seconds, started once ``barrier`` lets
    it (so that two start together); its moves put in ``moves``."""
    import ndf2hf
    from ndf2hf.targets import HeightfieldTarget

    target = HeightfieldTarget(ndf2hf.surfaces.uniform_heightfield(8, rng=2024), boundary="periodic")
    kw = dict(strategy="theta", resolution=64, boundary="periodic", rng=seed)
    ndf2hf.anneal(target, iterations=1000, **kw)  # the kernels loaded before the barrier
    barrier.wait()
    moves.put(ndf2hf.anneal(target, iterations=10**9, time_budget_s=budget, **kw).n_iters)


def two_solves(rounds: int = 3, budget: float = 1.5) -> list[float]:
    """The machine's ceiling for a 2-slot sweep of time-budgeted jobs, per round: the moves of two
    bare solves run at once in two processes (no MLflow, no Hydra, no figures) over the moves of
    one alone, each with ``budget`` seconds. Read the launcher's moves-per-second ratio against it.
    The processes are spawned and wait at a barrier once their kernels are loaded; the lone solve
    runs in a spawned process too."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    ratios = []
    for rnd in range(rounds):
        counts = {}
        for n in ((1, 2) if rnd % 2 == 0 else (2, 1)):
            barrier, moves = ctx.Barrier(n), ctx.Queue()
            ps = [ctx.Process(target=_budgeted_solve, args=(100 * rnd + 10 * n + k, budget, barrier, moves))
                  for k in range(n)]
            for p in ps:
                p.start()
            counts[n] = sum(moves.get() for _ in ps)
            for p in ps:
                p.join()
        ratios.append(counts[2] / counts[1])
    return ratios


def floor(tmp: Path, n: int) -> dict[str, float]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from mlflow import MlflowClient
    from mlflow.entities import Metric, Param, RunTag

    uri = f"sqlite:///{tmp / 'floor.db'}"
    c = MlflowClient(uri)
    exp = c.create_experiment("floor", artifact_location=(tmp / "floor-art").as_uri())
    files = []
    for i in range(8):
        p = tmp / f"small{i}.csv"
        p.write_text("a,b\n1,2\n")
        files.append(p)
    runs = []
    for _ in range(n):
        t = time.perf_counter()
        r = c.create_run(exp, tags={f"t{i}": "x" for i in range(8)})
        rid = r.info.run_id
        c.log_batch(rid, params=[Param(f"p{i}", str(i)) for i in range(40)],
                    metrics=[Metric(f"m{i}", float(i), 0, 0) for i in range(15)],
                    tags=[RunTag("kind", "floor")])
        for f in files:
            c.log_artifact(rid, str(f))
        c.set_terminated(rid, "FINISHED")
        runs.append(time.perf_counter() - t)
    figs = []
    for _ in range(max(3, n // 2)):
        t = time.perf_counter()
        fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
        ax.bar(range(9), np.random.default_rng(0).random(9))
        ax.set_xlabel("theta_m (deg)")
        ax.set_title("a figure")
        fig.savefig(tmp / "fig.png", dpi=110)
        plt.close(fig)
        figs.append(time.perf_counter() - t)
    saves = []
    for _ in range(20):
        t = time.perf_counter()
        np.save(tmp / "h.npy", np.zeros((8, 8)))
        saves.append(time.perf_counter() - t)
    code = f"import mlflow; mlflow.MlflowClient({uri!r}).search_experiments()"
    open_store = min(_run(["-c", code], tmp) for _ in range(3))
    # the same with Python's collector held while importing, as our processes start (pipelines.cli.hold_gc)
    open_store_held = min(_run(["-c", "import gc; gc.disable(); " + code], tmp) for _ in range(3))
    return {"bare_run": statistics.median(runs), "figure": statistics.median(figs),
            "np_save": statistics.median(saves), "import_and_open_store": open_store,
            "import_and_open_store_gc_held": open_store_held}


def in_process_jobs(tmp: Path, n: int) -> float:
    from hydra import compose, initialize_config_dir

    from pipelines import config as C
    from pipelines.jobs import load_config
    from pipelines.synthesize import JobContext, run_job

    uri = f"sqlite:///{tmp / 'inproc.db'}"
    with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=paper_final", f"mlflow.tracking_uri={uri}", "progress=false"])
    conf = load_config(cfg)
    times, cpu = [], []
    for i in range(n + 2):
        t, c0 = time.perf_counter(), time.process_time()
        run_job(conf, JobContext(out_dir=tmp / f"ip{i}"))
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c0)
    return statistics.median(times[2:]), statistics.median(cpu[2:])


#: Phases of the large job, timed by wrapping these functions (module, attribute, label); nested
#: phases are listed under their parent, so the rows do not add up to the whole.
PHASES = (
    ("ndf2hf", "synthesize", "solve (ndf2hf.synthesize)"),
    ("pipelines.analysis", "write_artifacts", "write_artifacts (everything after the solve but the recording)"),
    ("ndf2hf", "measure_ndf", "  measure_ndf"),
    ("ndf2hf.targets", "save_heightfield_png", "  heightfield.png (16-bit)"),
    ("numpy", "save", "  np.save"),
    ("numpy", "savetxt", "  history.csv"),
    ("ndf2hf", "evaluate", "  evaluate (held-out at 4x bins)"),
    ("ndf2hf.statistics", "autocorrelation_length", "  autocorrelation_length"),
    ("pipelines.analysis", "analyse", "  analyse (masking, render, mesh)"),
    ("ndf2hf.masking", "masking_analysis", "    masking_analysis (exact curves; one cast for orientation and G2; in the background)"),
    ("ndf2hf.masking", "sample_points", "      sample_points"),
    ("ndf2hf.masking", "cast", "      cast (ray marching)"),
    ("ndf2hf.masking", "smith_g1", "      smith_g1 (target)"),
    ("ndf2hf.masking", "smith_g1_facets", "      smith_g1_facets (exact G1 of the surface)"),
    ("ndf2hf.masking", "_orientation", "      orientation-resolved masking"),
    ("ndf2hf.g2", "_result", "      G2"),
    ("pipelines.analysis", "_Background.get", "    waiting for the background cast and render"),
    ("pipelines.render", "render_references", "render_references (Mitsuba: the target's, beside the solve)"),
    ("pipelines.render", "render_pairs", "    render_pairs (Mitsuba; in the background)"),
    ("ndf2hf.mesh", "export_mesh", "    export_mesh"),
    ("pipelines.plotting", "write_ndf_png", "  ndf.png"),
    ("pipelines.plotting", "write_heightfield_3d_png", "  heightfield_3d.png"),
    ("pipelines.plotting", "save", "  other figures (plotting.save: masking, g2, appearance)"),
    ("pipelines.recorder", "RunRecorder.log_files", "recorder.log_files (artifacts to the store)"),
    ("pipelines.recorder", "RunRecorder.log", "recorder.log (metrics, tags, curves)"),
    ("pipelines.recorder", "RunRecorder.log_curves", "recorder.log_curves"),
    ("pipelines.recorder", "RunRecorder.log_metrics", "recorder.log_metrics"),
)


class _Timers:
    """Wrap the functions of :data:`PHASES` and add up their wall time (re-entrant calls once)."""

    def __init__(self):
        import importlib

        self.total: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._undo = []
        for mod, attr, label in PHASES:
            try:
                owner = importlib.import_module(mod)
            except ImportError:
                continue
            *path, name = attr.split(".")
            for p in path:
                owner = getattr(owner, p, None)
            fn = getattr(owner, name, None)  # None: not in this version of the code
            if fn is None:
                continue
            self.total[label] = 0.0
            self.cpu[label] = 0.0
            self.calls[label] = 0
            setattr(owner, name, self._wrap(fn, label))
            self._undo.append((owner, name, fn))

    def _wrap(self, fn, label):
        import functools

        depth = [0]

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            depth[0] += 1
            t = time.perf_counter()
            c = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                depth[0] -= 1
                if depth[0] == 0:
                    self.total[label] += time.perf_counter() - t
                    self.cpu[label] += time.process_time() - c
                    self.calls[label] += 1

        return timed

    def restore(self):
        for owner, name, fn in reversed(self._undo):
            setattr(owner, name, fn)


def large(tmp: Path, *, phases: bool = False) -> None:
    """Section 5: the 1024x1024 GGX projection job in-process (``run_job``) on an existing store
    (created before the clock starts: its migrations are a store's one-off cost, not a job's),
    whole against solver; with ``phases``, also each phase's time (:data:`PHASES`)."""
    from hydra import compose, initialize_config_dir
    from mlflow import MlflowClient

    from pipelines import config as C
    from pipelines.jobs import load_config
    from pipelines.synthesize import JobContext, run_job

    uri = f"sqlite:///{tmp / 'large.db'}"
    with initialize_config_dir(config_dir=str(C.CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=["strategy=projection", "target=ggx", "target.alpha=0.5",
                                           "resolution=1024", "boundary=periodic", f"mlflow.tracking_uri={uri}",
                                           "progress=false"])
    from pipelines import figure_drawer, tracking

    tracking.ensure_store(uri, "ndf2hf")  # an existing store, as for every run but a store's first
    # as `python -m pipelines.synthesize` does at process start: the figure drawer, if a core is free
    figure_drawer.start_early([])
    if figure_drawer.started():  # ready, as it is by the time a command line's job has imported
        import numpy as np

        from ndf2hf import measure_ndf
        from pipelines.figure_requests import ndf_png_request

        n = measure_ndf(np.zeros((4, 4)))
        figure_drawer.shared().submit([ndf_png_request(tmp / "warm-up.png", n, n)]).wait()
    import gc

    gc.freeze()  # what this process imported, frozen as a command line's task does before its job (cli.release_gc)
    aside = figure_drawer.started()
    timers = _Timers() if phases else None
    t = time.perf_counter()
    cpu = time.process_time()
    try:
        run_job(load_config(cfg), JobContext(out_dir=tmp / "large", figures_aside=aside))
    finally:
        if timers is not None:
            timers.restore()
        figure_drawer.close_shared()
    whole = time.perf_counter() - t
    cpu = time.process_time() - cpu
    c = MlflowClient(uri)
    (run,) = c.search_runs([c.get_experiment_by_name("ndf2hf").experiment_id])
    solver = run.data.metrics["wall_time_s"]
    print("## 1024x1024 GGX 0.5 projection, default analysis\n")
    print(f"As a single run from the command line: figures drawn {'aside (the figure drawer)' if aside else 'in-process'}.\n")
    table([["whole job (solve, analysis, recording)", whole, solver, whole / solver]],
          ["what", "seconds", "solver's own wall_time_s", "x solver"])
    if timers is not None:
        print("### Phases (wall time, nested phases indented)\n")
        print(f"CPU time of the process (every thread): whole job {cpu:.3g} s, of which the solve "
              f"{timers.cpu[PHASES[0][2]]:.3g} s; the rest {cpu - timers.cpu[PHASES[0][2]]:.3g} s. A phase's CPU "
              "counts every thread running meanwhile (the background cast too).\n")
        table([[label.replace("  ", "&nbsp;&nbsp;"), timers.total[label], timers.cpu[label], timers.calls[label]]
               for _, _, label in PHASES if label in timers.total],
              ["phase", "seconds", "CPU s (all threads)", "calls"])
        m = run.data.metrics
        print("masking: " + ", ".join(f"{k}={m[k]:.4g}" for k in ("n_rays", "g1_sampling_rmse", "g1_rmse",
                                                                  "g1_orientation_spread", "brdf_rel_error")
                                      if k in m) + "\n")


def table(rows, head):
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        print("| " + " | ".join(f"{v:.3g}" if isinstance(v, float) else str(v) for v in r) + " |")
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--skip-parallel", action="store_true")
    ap.add_argument("--skip-large", action="store_true")
    ap.add_argument("--only-large", action="store_true", help="only the 1024x1024 projection job (section 5)")
    ap.add_argument("--phases", action="store_true", help="time the phases of the 1024x1024 job")
    a = ap.parse_args()
    if a.only_large:
        with tempfile.TemporaryDirectory(prefix="ndf2hf-bench-") as d:
            large(Path(d), phases=a.phases)
        return
    n = 6 if a.quick else 15
    with tempfile.TemporaryDirectory(prefix="ndf2hf-bench-") as d:
        tmp = Path(d)
        f = floor(tmp, n)
        print("## Floor (this run)\n")
        table([["bare MLflow run (tags, params, metrics, 8 artifacts)", f["bare_run"]],
               ["one Agg figure, dpi 110", f["figure"]], ["np.save 8x8", f["np_save"]],
               ["import mlflow + open an existing sqlite store (new process)", f["import_and_open_store"]],
               ["the same, the garbage collector held while importing (as ours)", f["import_and_open_store_gc_held"]]],
              ["what", "seconds"])

        s = tmp / "sweep"
        s.mkdir()
        synth(s, "experiment=paper_final")  # the store exists, the kernels are compiled
        n1, n2 = (2, 12) if a.quick else (2, 32)
        t1 = synth(s, "experiment=paper_final", "seed=" + ",".join(map(str, range(100, 100 + n1))), multirun=True)
        c1 = LAST_CPU[0]
        t2 = synth(s, "experiment=paper_final", "seed=" + ",".join(map(str, range(200, 200 + n2))), multirun=True)
        c2 = LAST_CPU[0]
        steady, steady_cpu = (t2 - t1) / (n2 - n1), (c2 - c1) / (n2 - n1)
        inproc, inproc_cpu = in_process_jobs(tmp, n)
        floor_job = f["bare_run"] + 2 * f["figure"]
        print("## Steady cost of one more 8x8 sweep job (experiment=paper_final, every artifact)\n")
        table([[f"sequential sweep, per job (Hydra included; {n2} minus {n1} jobs)", steady, steady_cpu, floor_job,
                steady / floor_job],
               ["run_job in-process, per job", inproc, inproc_cpu, floor_job, inproc / floor_job]],
              ["what", "seconds", "CPU seconds", "floor (bare run + 2 figures)", "x floor"])

        single = min(synth(s, "experiment=paper_final", f"seed={k}") for k in (300, 301, 302))
        print("## One 8x8 run on an existing store (whole process)\n")
        held = f["import_and_open_store_gc_held"]
        table([["python -m pipelines.synthesize experiment=paper_final", single, f["import_and_open_store"],
                single - f["import_and_open_store"], held, single - held]],
              ["what", "seconds", "floor: import + open store", "above the floor",
               "floor, collector held", "above that floor"])

        if not a.skip_parallel:
            rows = []
            for label, (ov, budget, jobs) in (("16 annealing jobs, 1.5 s budget each", PARALLEL_ROWS["long"]),
                                              ("8 short jobs (paper_final)", PARALLEL_ROWS["short"])):
                seeds = "seed=" + ",".join(map(str, range(1000, 1000 + jobs)))
                p = tmp / f"par-{jobs}"
                p.mkdir()
                synth(p, *ov, "seed=0", "time_budget_s=0.1")  # the store exists, the kernels are compiled
                ov = [*ov, budget]
                serial = synth(p, *ov, seeds, multirun=True)
                serial_jobs, serial_moves = job_phase(p, range(1000, 1000 + jobs))
                seeds2 = "seed=" + ",".join(map(str, range(2000, 2000 + jobs)))
                par = synth(p, *ov, seeds2, "hydra/launcher=parallel", multirun=True)
                par_jobs, par_moves = job_phase(p, range(2000, 2000 + jobs))
                rows.append([label, serial, par, serial / par, serial_jobs, par_jobs, serial_jobs / par_jobs,
                             (par_moves / par) / (serial_moves / serial) if serial_moves else float("nan")])
            print("## Parallel launcher (n_jobs=2: the parent and one worker) against serial\n")
            table(rows, ["jobs", "serial (s)", "parallel (s)", "speed-up, whole command",
                         "serial, first job start to last job end (s)", "parallel, same (s)", "speed-up, jobs",
                         "speed-up, moves per second of the whole command (time-budgeted jobs)"])
            ceiling = two_solves(3)
            print(f"Ceiling for the moves per second: two bare solves of the 16-job row's kind at once "
                  f"against one, {statistics.median(ceiling):.2f}x in moves (median of 3; "
                  f"{min(ceiling):.2f}-{max(ceiling):.2f}).\n")

        if not a.skip_large:
            large(tmp, phases=a.phases)


if __name__ == "__main__":
    main()
