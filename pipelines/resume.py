"""``resume=<run id>``: continue an annealing run from its checkpoint, to the same result bit for bit."""

from __future__ import annotations

from .jobs import ConfigError, run_params


#: Config keys that may differ between a run and its resumption.
RESUME_FREE_KEYS = ("resume", "relaunch", "mlflow.", "progress", "checkpoint_every_s", "time_budget_s", "debug.")


def load_resume(client, c) -> dict:
    """The checkpoint of run ``c.resume`` as arrays, after checking it can be continued here:
    an annealing strategy with one chain, and the same config except :data:`RESUME_FREE_KEYS`."""
    import numpy as np

    from . import tracking

    if c.strategy.name not in ("basic", "theta", "phi") or getattr(c.strategy, "chains", 1) != 1:
        raise ConfigError("resume: only annealing runs (strategy basic, theta or phi) with strategy.chains=1 "
                          "can be resumed")
    try:
        old = client.get_run(c.resume)
    except Exception as e:  # noqa: BLE001 - mlflow raises several kinds
        raise ConfigError(f"resume: no MLflow run {c.resume!r} in {tracking.resolve_tracking_uri(c.mlflow.tracking_uri)} "
                          f"({type(e).__name__})") from None
    mine = run_params(c)
    diff = sorted(k for k in set(mine) | set(old.data.params)
                  if not k.startswith(RESUME_FREE_KEYS) and mine.get(k) != old.data.params.get(k))
    if diff:
        shown = ", ".join(f"{k}={old.data.params.get(k)!r} there, {mine.get(k)!r} here" for k in diff[:5])
        raise ConfigError(f"resume: the config differs from run {c.resume}'s: {shown}; resume with the same "
                          f"overrides (see its tag 'command')")
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        try:
            path = tracking.download_artifact(tracking.resolve_tracking_uri(c.mlflow.tracking_uri), c.resume,
                                              "checkpoint.npz", d)
        except Exception:  # noqa: BLE001
            raise ConfigError(f"resume: run {c.resume} has no checkpoint.npz artifact (it finished, or "
                              "checkpoint_every_s was null and it stopped before writing one)") from None
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k].copy() for k in z.files}
