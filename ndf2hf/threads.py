"""How many threads one job may use: the one home of that number for every part that threads
(FFT workers of projection and spectral, ray-cast threads, parallel annealing chains; the
pipelines pass it to Mitsuba too).

Default: every core. :func:`set_max_threads` (the pipelines call it per job: ``threads=`` or the
parallel launcher's cores per job) or the environment variable ``NDF2HF_THREADS`` lower it, so a
sweep running two jobs at once on two cores does not run four threads. Results never depend on
it (every threaded kernel is deterministic per seed whatever the thread count).
"""

from __future__ import annotations

import os

ENV = "NDF2HF_THREADS"
_set: int | None = None


def set_max_threads(n: int | None) -> None:
    """Use at most ``n`` threads from now on in this process (None: back to the default)."""
    global _set
    if n is not None and (isinstance(n, bool) or int(n) != n or n < 1):
        raise ValueError(f"threads must be a positive integer or None, got {n!r}")
    _set = None if n is None else int(n)


def max_threads() -> int:
    """The threads a job may use: :func:`set_max_threads`, else ``NDF2HF_THREADS``, else the cores."""
    if _set is not None:
        return _set
    env = os.environ.get(ENV, "").strip()
    if env.isdigit() and int(env) >= 1:
        return int(env)
    return os.cpu_count() or 1
