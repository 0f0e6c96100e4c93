"""``report.verify=N``: re-run N sampled runs from their recorded ``command`` tag and compare the
``heightfield.npy`` they make with the recorded one, bit for bit.

Each re-run goes to a scratch folder with its own scratch sqlite store (the overrides
``mlflow.tracking_uri=sqlite:///SCRATCH/x.db hydra.run.dir=SCRATCH/run`` are appended, replacing any
store or Hydra folder in the command), from the project root, with the Python running the report.
The sample is deterministic (seeded): the same store verifies the same runs. The re-run's
environment (tag ``ndf2hf.env``, JSON) is compared with the original's when both have it.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .paths import PROJECT_ROOT, child_env
from .report_data import Run, write_csv
from .tracking import ENV_TAG
#: Overrides of the recorded command that the re-run replaces.
_REPLACED = ("mlflow.tracking_uri=", "hydra.run.dir=", "hydra.sweep.dir=", "progress=")


@dataclass
class Check:
    run_id: str
    identical: bool
    seconds: float
    message: str = ""
    env_diff: dict = field(default_factory=dict)


def sample(runs: list[Run], n: int, seed: int = 0) -> list[Run]:
    """``n`` runs with a command, chosen reproducibly (sorted by run id, then a seeded draw)."""
    pool = sorted((r for r in runs if r.command.startswith("python ")), key=lambda r: r.run_id)
    if n >= len(pool):
        return pool
    idx = np.random.default_rng(seed).choice(len(pool), size=n, replace=False)
    return [pool[i] for i in sorted(idx)]


def rerun_argv(command: str, scratch: Path) -> list[str]:
    """The argv of the re-run: ``python`` is this interpreter, the store and Hydra folder are
    scratch ones."""
    argv = shlex.split(command)
    if not argv or argv[0] not in ("python", "python3"):
        raise ValueError(f"not a python command: {command!r}")
    keep = [a for a in argv[1:] if not a.lstrip("+~").startswith(_REPLACED)]
    return [sys.executable, *keep, f"mlflow.tracking_uri=sqlite:///{scratch / 'x.db'}",
            f"hydra.run.dir={scratch / 'run'}", "progress=false"]


def env_diff(a: str | None, b: str | None) -> dict:
    """``{key: (original, re-run)}`` for the keys that differ (empty when either is absent)."""
    if not a or not b:
        return {}
    try:
        da, db = json.loads(a), json.loads(b)
    except ValueError:
        return {} if a == b else {"ndf2hf.env": (a, b)}
    if not (isinstance(da, dict) and isinstance(db, dict)):
        return {} if da == db else {"ndf2hf.env": (a, b)}

    def flat(d, p=""):
        out = {}
        for k, v in d.items():
            if isinstance(v, dict):
                out.update(flat(v, f"{p}{k}."))
            else:
                out[f"{p}{k}"] = v
        return out

    fa, fb = flat(da), flat(db)
    return {k: (fa.get(k), fb.get(k)) for k in sorted(set(fa) | set(fb)) if fa.get(k) != fb.get(k)}


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def verify_one(uri: str, run: Run, work: Path, timeout: float = 1800.0) -> Check:
    from . import tracking

    scratch = work / run.run_id
    scratch.mkdir(parents=True, exist_ok=True)
    try:
        original = np.load(tracking.download_artifact(uri, run.run_id, "heightfield.npy", scratch / "original"),
                           allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - reported, not fatal
        return Check(run.run_id, False, 0.0, f"no recorded heightfield.npy: {e}")
    try:
        argv = rerun_argv(run.command, scratch)
    except ValueError as e:
        return Check(run.run_id, False, 0.0, str(e))
    t0 = time.perf_counter()
    env = child_env({**os.environ, "MLFLOW_DISABLE_TELEMETRY": "true"})  # this checkout's code
    p = subprocess.run(argv, cwd=PROJECT_ROOT, capture_output=True, text=True, timeout=timeout, env=env,
                       check=False)
    seconds = time.perf_counter() - t0
    if p.returncode != 0:
        last = (p.stderr.strip().splitlines() or ["?"])[-1]
        return Check(run.run_id, False, seconds, f"re-run exited {p.returncode}: {last}")
    c = tracking.client(f"sqlite:///{scratch / 'x.db'}")
    new = [r for e in c.search_experiments() for r in c.search_runs([e.experiment_id])
           if r.data.tags.get(tracking.KIND_TAG) == "synthesize"]
    if len(new) != 1:
        return Check(run.run_id, False, seconds, f"the re-run left {len(new)} synthesis runs")
    h = np.load(Path(c.download_artifacts(new[0].info.run_id, "heightfield.npy", str(scratch / "rerun"))),
                allow_pickle=False)
    ok = same_bits(original, h)
    diff = env_diff(run.tags.get(ENV_TAG), new[0].data.tags.get(ENV_TAG))
    msg = "" if ok else (f"differs: max |dh| = {float(np.max(np.abs(original - h))):.3g}"
                         if original.shape == h.shape else f"shape {h.shape} != {original.shape}")
    then, now = run.tags.get("git_commit", ""), new[0].data.tags.get("git_commit", "")
    if then and now and then != now:
        msg = (msg + "; " if msg else "") + f"recorded at commit {then[:10]}, re-run at {now[:10]}"
    return Check(run.run_id, ok, seconds, msg, diff)


def verify(uri: str, runs: list[Run], n: int, out: Path, *, seed: int = 0) -> list[Check]:
    """Re-run ``n`` sampled runs; write ``out/verify.csv`` (run_id, identical, seconds, message)."""
    checks = []
    with tempfile.TemporaryDirectory(prefix="ndf2hf-verify-") as work:
        for r in sample(runs, n, seed):
            checks.append(verify_one(uri, r, Path(work)))
    write_csv(out / "verify.csv", ["run_id", "identical", "seconds", "message", "env_differs"],
              [[c.run_id, c.identical, round(c.seconds, 3), c.message,
                "; ".join(f"{k}: {a} -> {b}" for k, (a, b) in c.env_diff.items())] for c in checks])
    return checks


def verdict(checks: list[Check], requested: int) -> dict:
    """The headline of the report."""
    n_ok = sum(c.identical for c in checks)
    env = [c for c in checks if c.env_diff]
    if not checks:
        text = f"verify={requested}: no run had a reproduce command to re-run"
        status = "none"
    elif n_ok == len(checks):
        text = f"Reproducible: {n_ok} of {len(checks)} re-run runs gave a bit-identical heightfield.npy"
        status = "ok"
    else:
        text = f"NOT reproducible: {len(checks) - n_ok} of {len(checks)} re-run runs differ from their record"
        status = "fail"
    if env:
        text += (f"; the re-run's environment (tag {ENV_TAG}) differs for {len(env)} run(s): "
                 + ", ".join(sorted({k for c in env for k in c.env_diff})))
    return {"status": status, "text": text, "checks": checks}
