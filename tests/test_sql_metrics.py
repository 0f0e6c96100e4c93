"""The bulk metric insert stores exactly what MLflow's log_batch stores, and steps aside when it
does not apply."""

import math

import pytest

from pipelines import tracking
from pipelines.sql_metrics import insert_metrics, sql_store

mlflow = pytest.importorskip("mlflow")
from mlflow.entities import Metric  # noqa: E402
from mlflow.exceptions import MlflowException  # noqa: E402


@pytest.fixture
def store(tmp_path):
    c = mlflow.MlflowClient(f"sqlite:///{tmp_path / 'store.db'}")
    return c, c.create_experiment("m", artifact_location=(tmp_path / "art").as_uri())


def _batch(t0: int = 1_000):
    """Three curves out of step order, with NaN and infinities, an exact repeat, a summary."""
    items = []
    for k, key in enumerate(("mse", "temperature", "acceptance_rate")):
        for i in (3, 0, 2, 1, 5, 4):
            v = (i + 1) * 0.25 + k
            if (key, i) == ("mse", 2):
                v = math.nan
            if (key, i) == ("temperature", 1):
                v = math.inf
            if (key, i) == ("acceptance_rate", 4):
                v = -math.inf
            items.append(Metric(key, v, t0 + 10 * i, 25 * i))
    items.append(Metric("mse", 1.25, t0 + 40, 100))  # a repeat of one above
    items.append(Metric("best_mse", 0.5, t0, 0))
    return items


def _stored(c, run_id):
    keys = ("mse", "temperature", "acceptance_rate", "best_mse")
    hist = {k: sorted((m.step, m.timestamp, repr(m.value)) for m in c.get_metric_history(run_id, k)) for k in keys}
    latest = {k: repr(v) for k, v in c.get_run(run_id).data.metrics.items()}
    return hist, latest


def test_the_same_rows_and_latest_values_as_log_batch(store):
    c, exp = store
    fast, slow = c.create_run(exp).info.run_id, c.create_run(exp).info.run_id
    assert insert_metrics(c, fast, _batch())
    c.log_batch(slow, metrics=_batch())
    assert _stored(c, fast) == _stored(c, slow)
    # a second batch over the first: newer steps replace the latest values, older ones do not
    later = [Metric("mse", 9.0, 5_000, 1_000), Metric("temperature", 7.0, 10, 0), Metric("best_mse", 0.25, 6_000, 0)]
    assert insert_metrics(c, fast, later)
    c.log_batch(slow, metrics=later)
    hist, latest = _stored(c, fast)
    assert (hist, latest) == _stored(c, slow)
    assert latest["mse"] == "9.0" and latest["best_mse"] == "0.25" and latest["temperature"] != "7.0"
    assert len(hist["mse"]) == 7  # six points and the later one: the repeat stored once


def test_rows_already_stored_roll_back_and_leave_it_to_log_batch(store):
    c, exp = store
    rid = c.create_run(exp).info.run_id
    assert insert_metrics(c, rid, _batch())
    before = _stored(c, rid)
    extra = Metric("mse", 42.0, 9_999, 9_999)
    assert not insert_metrics(c, rid, [*_batch(), extra])  # clashes: nothing of it written
    assert _stored(c, rid) == before
    tracking.log_items(c, rid, metrics=[*_batch(), extra])  # log_batch skips what is there
    hist, latest = _stored(c, rid)
    assert latest["mse"] == "42.0" and len(hist["mse"]) == 7


def test_a_deleted_run_refuses_metrics_as_log_batch_does(store):
    c, exp = store
    rid = c.create_run(exp).info.run_id
    c.delete_run(rid)
    with pytest.raises(MlflowException):
        insert_metrics(c, rid, _batch())
    with pytest.raises(MlflowException):
        c.log_batch(rid, metrics=_batch())


def test_not_taken_for_other_stores_or_model_metrics(store):
    c, exp = store
    rid = c.create_run(exp).info.run_id

    class Rest:  # a client whose store is not SQL (a tracking server's)
        class _tracking_client:
            store = object()

    assert sql_store(Rest()) is None and not insert_metrics(Rest(), rid, _batch())
    assert not insert_metrics(c, rid, [Metric("mse", 1.0, 1, 1, model_id="m-1")])
    assert not insert_metrics(c, rid, [])
    assert c.get_metric_history(rid, "mse") == []


def test_log_items_sends_metrics_in_bulk_and_the_rest_through_log_batch(store, monkeypatch):
    c, exp = store
    rid = c.create_run(exp).info.run_id
    calls = []
    real = c.log_batch
    monkeypatch.setattr(c, "log_batch", lambda run_id, **kw: (calls.append(kw), real(run_id, **kw)))
    tracking.log_items(c, rid, metrics=_batch(), tags=tracking.tag_items({"a": "b"}))
    assert [(len(k["metrics"]), len(k["tags"])) for k in calls] == [(0, 1)]
    assert c.get_run(rid).data.tags["a"] == "b" and len(c.get_metric_history(rid, "mse")) == 6
