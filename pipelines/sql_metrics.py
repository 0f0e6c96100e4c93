"""A run's metrics written to a SQL tracking store (sqlite, PostgreSQL) in one bulk insert.

MLflow's ``SqlAlchemyStore.log_batch`` turns every metric into an ORM object and flushes them one
by one: about 0.15 ms a record, so the 600 thinned curve points of a run cost 90-170 ms on sqlite,
as much as the solve and both figures of a short job. :func:`insert_metrics` writes the same rows
with one executemany and brings the run's latest values up to date through MLflow's own
``_update_latest_metrics_if_necessary``, given only the newest record of each key (what it would
keep of the whole batch): 20-30 ms for the same 600 points, in one transaction.

It uses the store's own parts (``ManagedSessionMaker``, ``_get_run``, ``_check_run_is_active``,
``_update_latest_metrics_if_necessary``, ``sanitize_metric_value``, ``SqlMetric``), private ones
among them. When any of them is missing (another
MLflow), when the client's store is not a SQL store (a tracking server: REST), or when the rows
clash with ones already stored (the same key, step, timestamp and value: the transaction is rolled
back whole), it returns False and the caller sends the batch through ``log_batch`` as before.
Metrics bound to a logged model (``model_id``) are never taken here.
"""

from __future__ import annotations

import logging
from typing import Sequence

logger = logging.getLogger(__name__)


def sql_store(client):
    """The client's ``SqlAlchemyStore`` with the parts :func:`insert_metrics` uses, or None."""
    try:
        from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore
    except ImportError:  # pragma: no cover - an MLflow without it
        return None
    store = getattr(getattr(client, "_tracking_client", None), "store", None)
    if not isinstance(store, SqlAlchemyStore):
        return None
    needed = ("ManagedSessionMaker", "_get_run", "_check_run_is_active", "_update_latest_metrics_if_necessary",
              "sanitize_metric_value")
    return store if all(hasattr(store, n) for n in needed) else None


def insert_metrics(client, run_id: str, metrics: Sequence) -> bool:
    """Write ``metrics`` (``mlflow.entities.Metric``) to run ``run_id`` in one transaction, as
    ``log_batch`` would store them; False (nothing written) when this path does not apply."""
    if not metrics or any(getattr(m, "model_id", None) is not None for m in metrics):
        return False
    store = sql_store(client)
    if store is None:
        return False
    try:
        import sqlalchemy
        from mlflow.store.tracking.dbmodels.models import SqlMetric
        from mlflow.utils.validation import _validate_metric
    except ImportError:  # pragma: no cover - another MLflow
        return False
    rows, seen, newest = [], set(), {}
    for m in metrics:
        _validate_metric(m.key, m.value, m.timestamp, m.step)
        ident = (m.key, m.value, m.timestamp, m.step)
        if ident in seen:  # log_batch drops exact repeats too
            continue
        seen.add(ident)
        is_nan, value = store.sanitize_metric_value(float(m.value))  # NaN as 0 and a flag, +-inf as +-max
        row = {"run_uuid": run_id, "key": m.key, "value": value, "timestamp": int(m.timestamp),
               "step": int(m.step), "is_nan": is_nan}
        rows.append(row)
        old = newest.get(m.key)
        if old is None or (row["step"], row["timestamp"], row["value"]) > (old["step"], old["timestamp"], old["value"]):
            newest[m.key] = row
    try:
        session_maker = store.ManagedSessionMaker(read_only=False)
    except TypeError:  # pragma: no cover - an MLflow whose session maker takes no read_only
        return False
    with session_maker as session:
        store._check_run_is_active(store._get_run(run_uuid=run_id, session=session))
        try:
            session.execute(sqlalchemy.insert(SqlMetric), rows)
            store._update_latest_metrics_if_necessary([SqlMetric(**r) for r in newest.values()], session)
            session.commit()
        except sqlalchemy.exc.IntegrityError:  # rows already there: rolled back, log_batch sorts them out
            session.rollback()
            logger.debug("run %s: some of %d metrics are stored already; sent through log_batch", run_id, len(rows))
            return False
    return True
