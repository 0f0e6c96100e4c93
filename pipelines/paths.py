"""Where the project's files are: the project root (it holds ``conf/``; the default MLflow store is
``sqlite:///<PROJECT_ROOT>/mlflow.db``) and Hydra's config folder. Imports nothing of the
pipeline, so a process can read them first thing (:func:`pipelines.warm_workers.start` does,
before the core and its kernels are imported)."""

from pathlib import Path

#: The folder holding ``conf/``: the default MLflow store is ``sqlite:///<PROJECT_ROOT>/mlflow.db``.
PROJECT_ROOT = Path(__file__).resolve().parent.parent
#: Hydra's config folder (``config.yaml`` and the groups).
CONF_DIR = PROJECT_ROOT / "conf"
