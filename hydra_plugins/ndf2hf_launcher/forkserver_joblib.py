"""Hydra's joblib launcher whose workers are forked from a forkserver that imported the pipeline
once (``hydra/launcher=parallel``; ``hydra/launcher=joblib`` stays Hydra's own, on loky).

Hydra's joblib launcher hard-codes joblib's loky backend: each worker is a fresh interpreter that
imports the whole pipeline (MLflow, numba, matplotlib: about 3.5 CPU-s), so on two cores the two
workers and the parent's own start-up compete for 10 CPU-s before the first job. Here joblib
gets a ``forkserver`` multiprocessing context (``Parallel(backend=ctx)``: joblib's
multiprocessing backend); the server (:func:`pipelines.warm_workers.forkserver_context`) imports
and warms the pipeline once, started by ``python -m pipelines.synthesize`` at process start so
that this overlaps the parent's start-up, and each worker is a fork of it: two workers cost one
import, not two. Jobs run through the plugin's own ``execute_job``, with every key of its config
(``n_jobs``, ``pre_dispatch``, ``timeout``, ...) passed to ``Parallel`` as before; ``backend`` is
the forkserver context, as the plugin sets loky.

The multiprocessing backend pickles with the standard pickle, which cannot send what Hydra's
launcher sends to its workers (the function beneath ``@hydra.main``, which its module's name no
longer refers to; OmegaConf's resolvers, closures, in Hydra's singleton state; schemas made with
``make_dataclass``): each job's call is cloudpickled (cloudpickle: a dependency of joblib), as
loky does, and so is its result (:func:`run_cloudpickled`).
"""

from __future__ import annotations

import logging
import pickle
from collections.abc import Sequence
from pathlib import Path

from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, configure_log, filter_overrides, setup_globals
from hydra_plugins.hydra_joblib_launcher._core import execute_job, process_joblib_cfg
from hydra_plugins.hydra_joblib_launcher.joblib_launcher import JoblibLauncher

log = logging.getLogger(__name__)


def run_cloudpickled(payload: bytes) -> bytes:
    """In a worker: the call ``payload`` holds (cloudpickled), its result cloudpickled back."""
    import cloudpickle

    fn, args = pickle.loads(payload)
    return cloudpickle.dumps(fn(*args))


class ForkserverJoblibLauncher(JoblibLauncher):
    """Hydra's :class:`JoblibLauncher` (same config, same ``execute_job``) on forkserver workers."""

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        import cloudpickle
        from joblib import Parallel, delayed

        from pipelines.warm_workers import forkserver_context

        setup_globals()
        assert self.config is not None and self.task_function is not None and self.hydra_context is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)

        joblib_cfg = dict(self.joblib)
        joblib_cfg["backend"] = "forkserver"  # shown so in the log line; the context below
        process_joblib_cfg(joblib_cfg)
        # the plugin's own lines (what a reader of a sweep's log looks for)
        log.info("Joblib.Parallel(%s) is launching %d jobs",
                 ",".join(f"{k}={v}" for k, v in joblib_cfg.items()), len(job_overrides))
        log.info("Launching jobs, sweep output dir : %s", sweep_dir)
        for idx, overrides in enumerate(job_overrides):
            log.info("\t#%d : %s", idx, " ".join(filter_overrides(overrides)))

        joblib_cfg["backend"] = forkserver_context()
        singleton_state = Singleton.get_state()
        calls = (cloudpickle.dumps((execute_job, (initial_job_idx + idx, overrides, self.hydra_context, self.config,
                                                  self.task_function, singleton_state)))
                 for idx, overrides in enumerate(job_overrides))
        runs = [pickle.loads(r) for r in Parallel(**joblib_cfg)(delayed(run_cloudpickled)(c) for c in calls)]
        for run in runs:
            assert isinstance(run, JobReturn)
        return runs
