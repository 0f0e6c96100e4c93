"""The cores each job of a parallel sweep gets (a leaf: the jobs' recording imports it, and it
imports nothing of the launcher or the core)."""

import os


def cores_per_job(n_jobs: int) -> int:
    """The cores each of ``n_jobs`` jobs running at once on this machine gets: ``cores // n_jobs``,
    at least 1 (``n_jobs`` < 0: one each, as many jobs as cores). The parallel launchers' cores
    per job (this one's and joblib's), for the jobs' thread setting
    (:func:`pipelines.sweep_callback.threads_per_job`) and for the workers' BLAS and OpenMP limits."""
    cores = os.cpu_count() or 1
    return max(1, cores // (cores if n_jobs < 0 else max(1, int(n_jobs))))
