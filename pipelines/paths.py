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


def topography_dir() -> Path:
    """The folder of measured topographies for the tests and ``benchmarks/bench_measured.py``:
    ``$NDF2HF_TOPOGRAPHY_DIR``, else ``../shared/data/topography`` beside the checkout (a clone
    elsewhere has none: those tests skip and the benchmark says so)."""
    env = os.environ.get("NDF2HF_TOPOGRAPHY_DIR")
    return Path(env) if env else PROJECT_ROOT.parent / "shared" / "data" / "topography"
