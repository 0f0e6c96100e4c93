"""Helpers for the pipeline tests (imported by them): the CLIs in a subprocess on a temporary
sqlite MLflow store."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from pipelines.paths import topography_dir

ROOT = Path(__file__).resolve().parent.parent
#: The real instrument files the tests read (the project's shared data, beside the checkout).
TOPOGRAPHY_DIR = topography_dir()


class Store:
    """A temporary sqlite MLflow store and output folders under ``tmp_path``."""

    def __init__(self, tmp_path: Path):
        self.tmp = tmp_path
        # not ./mlflow.db (MLflow's own default): a call that ignored our URI would not find it
        self.db = tmp_path / "store" / "runs.db"
        self.uri = f"sqlite:///{self.db}"

    def cli_args(self) -> list[str]:
        return [f"mlflow.tracking_uri={self.uri}", f"hydra.run.dir={self.tmp / 'out'}",
                f"hydra.sweep.dir={self.tmp / 'multi'}"]

    def env(self) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
        env["MLFLOW_DISABLE_TELEMETRY"] = "true"
        return env

    def run(self, module: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        """``python -m module args`` in the temporary folder."""
        return subprocess.run([sys.executable, "-m", module, *args], cwd=self.tmp, env=self.env(),
                              capture_output=True, text=True, timeout=timeout)

    def run_code(self, code: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        """``python -c code args`` in the temporary folder."""
        return subprocess.run([sys.executable, "-c", code, *args], cwd=self.tmp, env=self.env(),
                              capture_output=True, text=True, timeout=timeout)

    def synthesize(self, *overrides: str, multirun: bool = False) -> subprocess.CompletedProcess:
        args = (["-m"] if multirun else []) + list(overrides) + self.cli_args() + ["progress=false"]
        return self.run("pipelines.synthesize", *args)

    def stray_files(self) -> list[Path]:
        """Stores created in the working folder by something that ignored our URI."""
        return [p for p in (self.tmp / "mlflow.db", self.tmp / "mlruns") if p.exists()]

    def client(self):
        from mlflow import MlflowClient

        return MlflowClient(tracking_uri=self.uri)

    def runs(self, experiment: str = "ndf2hf"):
        """Every run of the experiment ([] when the store or experiment does not exist)."""
        if not self.db.exists():
            return []
        c = self.client()
        exp = c.get_experiment_by_name(experiment)
        return [] if exp is None else c.search_runs([exp.experiment_id], max_results=1000)


def ctrl_c_reaches_child() -> None:
    """``preexec_fn`` for a child that a test stops with SIGINT: Ctrl-C's default action back.

    A shell starts background jobs with SIGINT ignored, and a child inherits that (Python then
    installs no KeyboardInterrupt handler): run from a backgrounded CI script, the test's SIGINT
    would not reach the job at all."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def html_body_text(html: str) -> str:
    """A report's HTML body without its embedded images' base64 payloads, which may spell any
    short word (``http`` among them) by chance."""
    import re

    return re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", html.split("<body>", 1)[1])
