"""Where the project's files are: the project root (it holds ``conf/``; the default MLflow store is
``sqlite:///<PROJECT_ROOT>/mlflow.db``), Hydra's config folder and the measured topographies the
tests and benchmarks read. Imports nothing of the
pipeline, so a process can read them first thing (:func:`pipelines.warm_workers.start` does,
before the core and its kernels are imported)."""

import os
from pathlib import Path

#: The folder holding ``conf/``: the default MLflow store is ``sqlite:///<PROJECT_ROOT>/mlflow.db``.
PROJECT_ROOT = Path(__file__).resolve().parent.parent
#: Hydra's config folder (``config.yaml`` and the groups).
CONF_DIR = PROJECT_ROOT / "conf"


def child_env(env=None) -> dict[str, str]:
    """The environment of a child ``python -m pipelines.<name>`` of this checkout: ``env``
    (default ``os.environ``) with the project root first on ``PYTHONPATH``, so the child runs
    this checkout's code even when another one is installed (editable) in the environment."""
    env = dict(os.environ if env is None else env)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(PROJECT_ROOT), env.get("PYTHONPATH")) if p)
    return env


def topography_dir() -> Path:
    """The folder of measured topographies for the tests and ``benchmarks/bench_measured.py``:
    ``$NDF2HF_TOPOGRAPHY_DIR``, else ``../shared/data/topography`` beside the checkout (a clone
    elsewhere has none: those tests skip and the benchmark says so)."""
    env = os.environ.get("NDF2HF_TOPOGRAPHY_DIR")
    return Path(env) if env else PROJECT_ROOT.parent / "shared" / "data" / "topography"
