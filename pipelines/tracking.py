"""Everything that talks to MLflow: store setup, runs, batched curves, artifacts, sweep parents.

This is the only module that imports :mod:`mlflow`, and it does so lazily (the import costs about
2 s), so that configuration errors are reported before it. A command that started the store
service (:mod:`pipelines.store_service`) never imports it: :func:`client` gives a
:class:`RemoteClient`, and the store operations (:func:`service_op`) are carried out there.

Store: the default tracking URI is ``sqlite:///<project root>/mlflow.db``; for a sqlite store the
artifacts of a new experiment go to ``mlruns/`` beside the database file. A brand-new sqlite file
must be created by one process only: :class:`pipelines.sweep_callback.TrackingCallback` creates it
(and the experiment) in the parent process of a multirun before any job starts; a single run
creates it itself.

Sweeps: :class:`~pipelines.sweep_callback.TrackingCallback` opens a parent run (tag
``ndf2hf.kind=sweep``, ``sweep_id``) in ``on_multirun_start`` and writes ``mlflow_sweep.json`` (sweep id, parent run id, store) into the
sweep folder; every job of the sweep reads it and tags its run ``mlflow.parentRunId`` and
``sweep_id``. ``on_multirun_end`` (or, when a job failed and Hydra stops early, an ``atexit`` hook)
logs ``sweep_n_jobs``, ``sweep_n_failed`` and ``sweep_best_mse`` on the parent and ends it FINISHED or FAILED.
"""

from __future__ import annotations

import atexit
import functools
import getpass
import json
import logging
import math
import os
import secrets
import shlex
import subprocess
import sys
import time
from collections import namedtuple
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from . import sqlite_journal, store_service
from .paths import PROJECT_ROOT

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")  # no progress bars in logs
# MLflow's defaults retry a lost server for minutes; the store is checked before a run starts, so a
# failure later is reported (with the local copy of everything) after a few short retries.
os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "3")
os.environ.setdefault("MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR", "1")
os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "30")

logger = logging.getLogger(__name__)

#: Tag naming what a run is: ``synthesize`` (one heightfield), ``sweep`` (a parent), ``report``.
KIND_TAG = "ndf2hf.kind"
SWEEP_FILE = "mlflow_sweep.json"
#: MLflow accepts at most 1000 metrics and 100 params or tags per ``log_batch`` call.
MAX_BATCH_METRICS = 1000
MAX_BATCH_PARAMS = 100
#: Points per curve sent to MLflow (for its charts); the full record is the artifact history.csv.
MAX_CURVE_POINTS = 200


def _mlflow():
    import mlflow  # noqa: PLC0415 - deliberately lazy

    sqlite_journal.install()  # WAL stores synced at checkpoints, before any store opens
    for name in ("alembic", "mlflow.store.db.utils"):
        logging.getLogger(name).setLevel(logging.WARNING)
    return mlflow


def mlflow_client(uri: str):
    """An ``MlflowClient`` for ``uri``, in this process."""
    return _mlflow().MlflowClient(tracking_uri=uri)


def warm_store() -> None:
    """Import MLflow and its SQL store (the store service does, before its first request)."""
    _mlflow()
    import mlflow.store.tracking.sqlalchemy_store  # noqa: F401 - 0.6 s, whichever sqlite store comes


def client(uri: str):
    """A client for ``uri``: a :class:`RemoteClient` when the store service records for this
    process (:mod:`pipelines.store_service`), else an ``MlflowClient``."""
    if store_service.serves(uri):
        return RemoteClient(uri)
    return mlflow_client(uri)


class RemoteClient:
    """An ``MlflowClient`` for ``uri`` whose store operations (the functions of this module
    marked :func:`service_op`) the store service carries out; any other ``MlflowClient`` method
    is one of a client in this process, made (MLflow imported) at its first use."""

    def __init__(self, uri: str):
        self.uri = uri
        self._real = None

    def real(self):
        """The ``MlflowClient`` of this process for the same store."""
        if self._real is None:
            self._real = mlflow_client(self.uri)
        return self._real

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.real(), name)


#: The store operations the service carries out: name -> (the function, ``"client"`` or ``"uri"``).
SERVICE_OPS: dict[str, tuple] = {}


def service_op(first: str = "client"):
    """Mark a store operation whose first argument is a client (``first="client"``) or a tracking
    URI (``"uri"``), whose other arguments and result are plain values: given a
    :class:`RemoteClient` (or a URI the store service serves), it is carried out by the service,
    else (or should the service be unreachable) here."""

    def mark(fn):
        SERVICE_OPS[fn.__name__] = (fn, first)

        @functools.wraps(fn)
        def op(c, *args, **kwargs):
            remote = isinstance(c, RemoteClient) if first == "client" else store_service.serves(c)
            if remote:
                done, value = store_service.call(fn.__name__, (c.uri if first == "client" else c, *args), kwargs)
                if done:
                    return value
                if first == "client":
                    c = c.real()
            return fn(c, *args, **kwargs)

        return op

    return mark


# --- processes forked from this one (the parallel launcher's workers) ----------------------------
_FORK_GUARD_PID: int | None = None


def before_fork() -> None:
    """In a process about to fork workers that record runs: every SQLAlchemy connection pool
    (the sqlite and PostgreSQL stores) hands a forked child its own connections, never one it
    inherited (SQLAlchemy's recipe for pools and ``os.fork``: a connection made in another
    process is dropped at checkout and a new one made). Once per process."""
    global _FORK_GUARD_PID
    if _FORK_GUARD_PID is not None or "sqlalchemy" not in sys.modules:
        return  # guarded already, or no pool here (a child that opens one later makes its own)
    from sqlalchemy import event, exc
    from sqlalchemy.pool import Pool

    _FORK_GUARD_PID = os.getpid()  # connections made before the guard are this process's

    @event.listens_for(Pool, "connect")
    def _connect(dbapi_connection, record):
        record.info["ndf2hf_pid"] = os.getpid()

    @event.listens_for(Pool, "checkout")
    def _checkout(dbapi_connection, record, proxy):
        if record.info.get("ndf2hf_pid", _FORK_GUARD_PID) != os.getpid():
            record.dbapi_connection = proxy.dbapi_connection = None  # the parent's: not ours to use or close
            raise exc.DisconnectionError("a connection of the parent process")


def after_fork() -> None:
    """In a forked child, first thing: HTTP sessions to a tracking server are not shared with
    the parent either (MLflow keeps one per set of retry options, with its open sockets), nor
    is its connection to the store service."""
    store_service.after_fork()
    if "mlflow.utils.request_utils" not in sys.modules:
        return
    from mlflow.utils import request_utils

    cached = getattr(request_utils, "_cached_get_request_session", None)
    if cached is not None and hasattr(cached, "cache_clear"):
        cached.cache_clear()


# --- store --------------------------------------------------------------------------------------
def default_tracking_uri() -> str:
    """``sqlite:///<project root>/mlflow.db`` (the project root holds ``conf/``)."""
    return f"sqlite:///{PROJECT_ROOT / 'mlflow.db'}"


def resolve_tracking_uri(uri: str | None) -> str:
    """``uri`` or the default; a bare path becomes a ``sqlite:///`` URI of that absolute path."""
    if uri is None or not str(uri).strip():
        return default_tracking_uri()
    uri = str(uri).strip()
    if "://" not in uri and uri.endswith(".db"):
        return f"sqlite:///{Path(uri).expanduser().resolve()}"
    return uri


def command_line_store(overrides: Iterable[str]) -> str | None:
    """The tracking URI a command line's jobs record to (its ``mlflow.tracking_uri``, or the
    default), resolved; None for a sweep over stores."""
    value = override_pairs(overrides).get("mlflow.tracking_uri")
    if value is not None and "," in value:
        return None
    if value is not None and value.strip().lower() in ("null", "none", "~", ""):
        value = None
    return resolve_tracking_uri(value)


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI (None for other stores or in-memory sqlite)."""
    if not uri.startswith("sqlite:///"):
        return None
    path = uri[len("sqlite:///"):].split("?", 1)[0]
    if not path or path == ":memory:":
        return None
    return Path(path)


@service_op("uri")
def ensure_store(uri: str, experiment: str) -> str:
    """Create the store (a sqlite file and its tables) and the experiment if missing; return the
    experiment id. Safe to call when both exist, and when another process just created them."""
    mlflow = _mlflow()
    db = sqlite_path(uri)
    artifact_location = None
    if db is not None:
        db = db if db.is_absolute() else Path.cwd() / db
        db.parent.mkdir(parents=True, exist_ok=True)
        artifact_location = (db.parent / "mlruns").resolve().as_uri()
        sqlite_journal.new_store(db)  # a new store on a local filesystem: write-ahead journal
    c = mlflow.MlflowClient(tracking_uri=uri)
    exp = c.get_experiment_by_name(experiment)
    if exp is not None:
        if exp.lifecycle_stage == "deleted":
            raise ValueError(
                f"mlflow.experiment {experiment!r} is deleted in {uri}; restore it or choose another name"
            )
        return exp.experiment_id
    try:
        return c.create_experiment(experiment, artifact_location=artifact_location,
                                   tags={KIND_TAG: "experiment"})
    except mlflow.exceptions.MlflowException:
        exp = c.get_experiment_by_name(experiment)  # created concurrently
        if exp is None:
            raise
        return exp.experiment_id


STORE_CHECK_TIMEOUT_S = 8.0


def _probe_writable(folder: Path, what: str, hint: str) -> None:
    """Create and remove a file in ``folder`` (made if missing); ValueError (one line) if we cannot.
    A real write, not ``os.access``: root passes every permission check but not ``chattr +i`` or a
    read-only mount."""
    import tempfile

    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".ndf2hf-probe-"):
            pass
    except OSError as e:
        raise ValueError(f"{what} {folder} is not writable ({e.strerror or e}); {hint}") from None


_CHECKED: dict[tuple[str, str], str | None] = {}


def check_store(uri: str, experiment: str, *, timeout_s: float = STORE_CHECK_TIMEOUT_S) -> str | None:
    """Check, in at most about ``timeout_s`` seconds and before any run starts, that runs can be
    recorded at ``uri``: a server answers, or a sqlite file (and its folder) is writable, and the
    experiment's artifact folder (when local) is writable. Creates a missing local store and
    experiment (so a sweep's workers never race to create a sqlite file). Returns the experiment
    id (None for servers, checked by a request only).

    Checked once per process and (store, experiment): the command-line checks and the job share it.

    Raises:
        ValueError: one line naming the URI or path and what to do.
    """
    if (uri, experiment) in _CHECKED:
        return _CHECKED[(uri, experiment)]
    _CHECKED[(uri, experiment)] = exp_id = _check_store(uri, experiment, timeout_s)
    return exp_id


def _check_store(uri: str, experiment: str, timeout_s: float) -> str | None:
    if uri.startswith(("http://", "https://")):
        import urllib.error
        import urllib.request

        url = uri.rstrip("/") + "/health"
        try:
            with urllib.request.urlopen(url, timeout=timeout_s) as r:  # noqa: S310 - the user's server
                r.read(64)
        except urllib.error.HTTPError as e:
            if e.code >= 500:
                raise ValueError(f"mlflow.tracking_uri={uri}: the server answered {e.code}; check its log") from None
        except (OSError, urllib.error.URLError) as e:
            reason = getattr(e, "reason", e)
            raise ValueError(f"mlflow.tracking_uri={uri}: no tracking server answers ({reason}); start one "
                             "(make server) or log to a local store (mlflow.tracking_uri=sqlite:///PATH.db)") from None
        return None
    db = sqlite_path(uri)
    if db is not None:
        db = db if db.is_absolute() else Path.cwd() / db
        hint = "choose a writable place with mlflow.tracking_uri=sqlite:///PATH.db"
        _probe_writable(db.parent, "the folder of the MLflow store", hint)
        if db.exists():
            try:
                with open(db, "ab"):
                    pass
            except OSError as e:
                raise ValueError(f"the MLflow store {db} is not writable ({e.strerror or e}); {hint}") from None
    elif uri.startswith("file:") or "://" not in uri:
        raise ValueError(f"mlflow.tracking_uri={uri}: use a sqlite:///PATH.db file or an http(s):// server "
                         "(MLflow's file store is deprecated)")
    exp_id = ensure_store(uri, experiment)
    loc = artifact_location(uri, exp_id)
    if loc.startswith("file:") or "://" not in loc:
        from urllib.parse import unquote, urlparse

        folder = Path(unquote(urlparse(loc).path)) if loc.startswith("file:") else Path(loc)
        _probe_writable(folder, f"the artifact folder of experiment {experiment!r},",
                        "make it writable, or choose another store or mlflow.experiment")
    return exp_id


@service_op("uri")
def artifact_location(uri: str, experiment_id: str) -> str:
    """Where the experiment's runs keep their artifacts (a URI)."""
    return mlflow_client(uri).get_experiment(experiment_id).artifact_location


def experiment_id(uri: str, experiment: str) -> str | None:
    """The id of an existing experiment, or None (does not create anything but the client)."""
    db = sqlite_path(uri)
    if db is not None and not db.exists():
        return None
    exp = client(uri).get_experiment_by_name(experiment)
    return None if exp is None or exp.lifecycle_stage == "deleted" else exp.experiment_id


# --- params and tags ----------------------------------------------------------------------------
def flatten(d: Mapping, prefix: str = "") -> dict[str, str]:
    """Nested mapping -> ``{"a.b": "value"}``; None is ``"None"``, lists and empty dicts are their
    JSON text."""
    out: dict[str, str] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and v:
            out.update(flatten(v, key + "."))
        elif isinstance(v, Mapping):
            out[key] = "{}"
        elif isinstance(v, (list, tuple)):
            out[key] = json.dumps(list(v))
        else:
            out[key] = str(v)
    return out


#: Tag holding the run's environment (JSON): Python, package versions, CPU model and instruction set.
ENV_TAG = "ndf2hf.env"
#: Config keys that do not change a run's result (left out of its ``config_hash``).
HASH_FREE_KEYS = ("mlflow.", "progress", "checkpoint_every_s", "resume", "relaunch", "debug.")
_ENV_JSON: str | None = None


def config_hash(params: Mapping[str, str]) -> str:
    """A short hash of a run's resolved config (tag ``config_hash``): runs with equal hashes
    compute the same heightfield (same code and environment)."""
    import hashlib

    items = sorted((k, v) for k, v in params.items() if not k.startswith(HASH_FREE_KEYS))
    return hashlib.sha256(json.dumps(items).encode()).hexdigest()[:16]


def environment() -> dict[str, str]:
    """Python, the versions of the packages that decide a result, and the CPU (model, and the
    instruction set numba compiles for)."""
    import platform
    from importlib import metadata

    env = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("numpy", "scipy", "numba", "llvmlite", "mlflow", "hydra-core", "mitsuba"):
        try:
            env[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                env["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        env["cpu"] = platform.processor()
    try:
        import llvmlite.binding as llvm

        env["cpu_target"] = llvm.get_host_cpu_name()
    except Exception:  # noqa: BLE001
        pass
    return env


def environment_json() -> str:
    global _ENV_JSON
    if _ENV_JSON is None:
        _ENV_JSON = json.dumps(environment(), sort_keys=True)
    return _ENV_JSON


@functools.lru_cache(maxsize=4)
def git_info(cwd: Path = PROJECT_ROOT) -> dict[str, str]:
    """``git_commit`` and ``git_dirty`` ("true"/"false") of the project, empty if git is unavailable."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True,
                                text=True, timeout=10, check=True).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain"], cwd=cwd,
                                capture_output=True, text=True, timeout=10, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return {}
    return {"git_commit": commit, "git_dirty": "true" if status.strip() else "false"}


def command_line(module: str, overrides: Iterable[str], *, multirun: bool = False) -> str:
    """``python -m <module> [-m] <overrides>``, each override shell-quoted."""
    parts = ["python", "-m", module] + (["-m"] if multirun else []) + [shlex.quote(str(o)) for o in overrides]
    return " ".join(parts)


def _base_tags(source: str) -> dict[str, str]:
    tags = {"mlflow.source.type": "LOCAL", "mlflow.source.name": source}
    try:
        tags["mlflow.user"] = getpass.getuser()
    except Exception:  # noqa: BLE001 - no user name is fine
        pass
    git = git_info()
    tags.update(git)
    if "git_commit" in git:
        tags["mlflow.source.git.commit"] = git["git_commit"]
    return tags


# --- runs ---------------------------------------------------------------------------------------
def start_run(c, experiment_id: str, *, run_name: str, tags: Mapping[str, str],
              params: Mapping[str, str] | None = None, source: str = "pipelines.synthesize") -> str:
    """Create a run (status RUNNING) with tags and params; return its id."""
    return create_run(c, experiment_id, run_name=run_name, tags=tags, params=params, source=source).run_id


#: What :func:`create_run` gives: the new run's id and artifact URI.
RunStarted = namedtuple("RunStarted", "run_id artifact_uri")
#: Plain items of a batch (as MLflow's ``Metric``, ``Param`` and ``RunTag``: the same fields),
#: made into MLflow's own only where they are sent (:func:`log_items`).
MetricItem = namedtuple("MetricItem", "key value timestamp step")
ParamItem = namedtuple("ParamItem", "key value")
TagItem = namedtuple("TagItem", "key value")


@service_op()
def create_run(c, experiment_id: str, *, run_name: str, tags: Mapping[str, str],
               params: Mapping[str, str] | None = None, source: str = "pipelines.synthesize") -> RunStarted:
    """:func:`start_run`, returning the run's id and artifact URI."""
    all_tags = {**_base_tags(source), **{k: str(v) for k, v in tags.items()}}
    run = c.create_run(experiment_id, run_name=run_name, tags=all_tags)
    log_items(c, run.info.run_id, params=[ParamItem(k, v[:6000]) for k, v in (params or {}).items()])
    return RunStarted(run.info.run_id, run.info.artifact_uri)


def first_line(e: BaseException) -> str:
    """The first line of an exception's text (MLflow's errors can run to pages)."""
    text = str(e).strip()
    return (text.splitlines() or [type(e).__name__])[0][:300]


@service_op()
def log_params(c, run_id: str, params: Mapping[str, str]) -> None:
    log_items(c, run_id, params=[ParamItem(k, str(v)[:6000]) for k, v in params.items()])


def tag_items(tags: Mapping[str, Any]) -> list:
    return [TagItem(k, str(v)[:8000]) for k, v in tags.items()]


@service_op()
def set_tags(c, run_id: str, tags: Mapping[str, Any]) -> None:
    log_items(c, run_id, tags=tag_items(tags))


def _entities(items: Sequence, kind: str) -> list:
    """Plain items (:data:`MetricItem`, ...) as MLflow's entities; MLflow's own as they are."""
    from mlflow import entities

    cls = {"metric": entities.Metric, "param": entities.Param, "tag": entities.RunTag}[kind]
    plain = {"metric": MetricItem, "param": ParamItem, "tag": TagItem}[kind]
    return [cls(*i) if isinstance(i, plain) else i for i in items]


@service_op()
def log_items(c, run_id: str, *, metrics: Sequence = (), params: Sequence = (), tags: Sequence = ()) -> None:
    """Send metrics, params and tags in as few ``log_batch`` calls as MLflow's limits allow (at
    most 1000 metrics, 100 params and 100 tags, 1000 items in all, per call): each call is a
    transaction on the store. On a SQL store the metrics go in one bulk insert instead
    (:func:`pipelines.sql_metrics.insert_metrics`; ``log_batch`` where that does not apply)."""
    from .sql_metrics import insert_metrics

    metrics, params, tags = list(metrics), list(params), list(tags)
    if metrics and insert_metrics(c, run_id, metrics):
        metrics = []
    while metrics or params or tags:
        p, params = params[:MAX_BATCH_PARAMS], params[MAX_BATCH_PARAMS:]
        t, tags = tags[:MAX_BATCH_PARAMS], tags[MAX_BATCH_PARAMS:]
        room = MAX_BATCH_METRICS - len(p) - len(t)
        m, metrics = metrics[:room], metrics[room:]
        c.log_batch(run_id, metrics=_entities(m, "metric"), params=_entities(p, "param"), tags=_entities(t, "tag"))


def metric_items(metrics: Mapping[str, float], *, step: int = 0) -> list:
    """Summary metrics as items (:data:`MetricItem`; non-numeric values are skipped)."""
    ts = int(time.time() * 1000)
    items = []
    for k, v in metrics.items():
        try:
            items.append(MetricItem(k, float(v), ts, int(step)))
        except (TypeError, ValueError):
            logger.debug("metric %s=%r is not a number; not logged", k, v)
    return items


@service_op()
def log_metrics(c, run_id: str, metrics: Mapping[str, float], *, step: int = 0) -> None:
    """Summary metrics in one batch (non-numeric values are skipped)."""
    log_items(c, run_id, metrics=metric_items(metrics, step=step))


def thin_indices(steps, max_points: int = MAX_CURVE_POINTS):
    """Indices of at most ``max_points`` records, first and last kept, one per distinct step (the
    last record of a step wins)."""
    import numpy as np

    steps = np.asarray(steps)
    if steps.size == 0:
        return np.zeros(0, dtype=np.int64)
    last_of_step = np.r_[steps[1:] != steps[:-1], True]
    idx = np.nonzero(last_of_step)[0]
    if idx.size > max_points:
        pick = np.unique(np.rint(np.linspace(0, idx.size - 1, max_points)).astype(np.int64))
        idx = idx[pick]
    return idx


def curve_items(history, *, start_ms: int | None = None, wall_time_s: float | None = None,
                max_points: int = MAX_CURVE_POINTS, keys=("mse", "temperature", "acceptance_rate")) -> list:
    """The curves ``keys`` of a :class:`ndf2hf.result.History` as items (:data:`MetricItem`)
    against step = iteration, thinned to ``max_points`` records.

    Timestamps spread the records linearly in iteration over ``[start_ms, start_ms + wall_time_s]``
    (the records carry no time of their own)."""
    import numpy as np

    it = np.asarray(history.iteration, dtype=np.int64)
    if it.size == 0:
        return []
    idx = thin_indices(it, max_points)
    start_ms = int(time.time() * 1000) if start_ms is None else int(start_ms)
    span = float(it[-1]) or 1.0
    ts = start_ms + np.rint((it[idx] / span) * 1000.0 * float(wall_time_s or 0.0)).astype(np.int64)
    items = []
    for key in keys:
        vals = np.asarray(getattr(history, key), dtype=np.float64)[idx]
        items.extend(MetricItem(key, float(v), int(t), int(s)) for v, t, s in zip(vals, ts, it[idx]))
    return items


@service_op()
def log_series(c, run_id: str, series: Mapping[str, Any], steps) -> int:
    """Log named value arrays against ``steps`` (e.g. the coarse curve of a failed run), batched."""
    import numpy as np

    steps = np.asarray(steps, dtype=np.int64)
    idx = thin_indices(steps, MAX_CURVE_POINTS) if steps.size else np.zeros(0, dtype=np.int64)
    now = int(time.time() * 1000)
    items = [MetricItem(k, float(v), now, int(s)) for k, vals in series.items()
             for v, s in zip(np.asarray(vals, dtype=np.float64)[idx], steps[idx]) if np.isfinite(v)]
    log_items(c, run_id, metrics=items)
    return len(items)


@service_op()
def log_artifacts(c, run_id: str, paths: Iterable[os.PathLike | str], artifact_path: str | None = None) -> None:
    """Log files (at the artifact root unless ``artifact_path``); missing files are skipped."""
    for p in paths:
        p = Path(p)
        if p.is_file():
            c.log_artifact(run_id, str(p), artifact_path=artifact_path)


@service_op()
def end_run(c, run_id: str, status: str = "FINISHED") -> None:
    """Set the run's final status: FINISHED, FAILED or KILLED."""
    c.set_terminated(run_id, status=status)


# --- sweeps -------------------------------------------------------------------------------------
def read_sweep_info(sweep_dir: os.PathLike | str) -> dict | None:
    """The parent-run record a :class:`~pipelines.sweep_callback.TrackingCallback` wrote into
    ``sweep_dir``, or None."""
    path = Path(sweep_dir) / SWEEP_FILE
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def new_sweep_id() -> str:
    """A readable, unique sweep id: ``YYYYmmdd-HHMMSS-xxxxxx``."""
    return time.strftime("%Y%m%d-%H%M%S") + "-" + secrets.token_hex(3)


#: Sweeps whose parent run is open in this process (parent run id -> info), closed at exit.
_OPEN_SWEEPS: dict[str, dict] = {}


def finish_sweep(info: dict, *, failed: bool = False) -> str:
    """Summarise the children of a sweep on its parent run and end it; returns the status."""
    run_id = info["parent_run_id"]
    if _OPEN_SWEEPS.pop(run_id, None) is None:
        return "already finished"
    c = client(info["tracking_uri"])
    children = sweep_children(c, info["experiment_id"], info["sweep_id"])
    failed_runs = [r for r in children if r["status"] != "FINISHED"]
    n_failed = len(failed_runs)
    if failed_runs:
        listing = ", ".join(f"job {r['job_num'] or '?'} (run {r['run_id']}, {r['status']})"
                            for r in sorted(failed_runs, key=lambda r: str(r["job_num"] or "")))
        logger.error("sweep %s: %d of %d jobs did not finish: %s", info["sweep_id"], n_failed, len(children), listing)
        set_tags(c, run_id, {"failed_jobs": listing[:5000]})
    best = [(r["best_mse"], r["run_id"]) for r in children
            if r["status"] == "FINISHED" and math.isfinite(r["best_mse"])]
    # the parent's aggregates under their own names, so sorting by best_mse sorts jobs only
    metrics = {"sweep_n_jobs": len(children), "sweep_n_failed": n_failed}
    if best:
        metrics["sweep_best_mse"] = min(best)[0]
        set_tags(c, run_id, {"best_run_id": min(best)[1]})
    relaunch = relaunch_counts(info["sweep_dir"])
    if relaunch:
        metrics.update({f"sweep_n_{k}": v for k, v in relaunch.items()})
        logger.info("sweep %s relaunched: %s", info["sweep_id"],
                    ", ".join(f"{v} {k}" for k, v in sorted(relaunch.items())))
    # jobs launched that left no run here (their store was unreachable when they started): say so
    expected = info.get("n_jobs_launched")
    missing = 0
    if expected is not None:
        missing = max(0, int(expected) - len(children) - relaunch.get("skipped", 0))
        metrics["sweep_n_launched"] = int(expected)
        metrics["sweep_n_missing"] = missing
        if missing:
            logger.error("sweep %s: %d of %d launched jobs left no run in %s (see their job logs in %s)",
                         info["sweep_id"], missing, expected, info["tracking_uri"], info["sweep_dir"])
    log_metrics(c, run_id, metrics)
    log_artifacts(c, run_id, [Path(info["sweep_dir"]) / "multirun.yaml"])
    status = "FAILED" if (failed or n_failed or missing) else "FINISHED"
    end_run(c, run_id, status)
    logger.info("sweep %s: %d jobs, %d failed; parent run %s %s", info["sweep_id"], len(children),
                n_failed, run_id, status)
    return status


@service_op()
def sweep_children(c, experiment_id: str, sweep_id: str) -> list[dict]:
    """The job runs of sweep ``sweep_id`` (:func:`_run_summary` each)."""
    runs = c.search_runs([experiment_id], filter_string=f"tags.sweep_id = '{sweep_id}' and tags.`{KIND_TAG}` = 'synthesize'",
                         max_results=50000)
    return [_run_summary(r) for r in runs]


def _run_summary(run) -> dict:
    """What a sweep's end and a relaunch read of a job's run, as plain values (a store operation's
    answer): ``{"run_id", "status", "job_num", "best_mse"}``, ``job_num`` None when untagged,
    ``best_mse`` NaN when not logged."""
    return {"run_id": run.info.run_id, "status": run.info.status, "job_num": run.data.tags.get("job_num"),
            "best_mse": float(run.data.metrics.get("best_mse", math.nan))}


RELAUNCH_DIR = "relaunch"


def record_relaunch(sweep_dir, num, action: str, run_id: str | None) -> None:
    """Note what a relaunched sweep's job ``num`` did (``skipped``, ``resumed``, ``rerun``)."""
    d = Path(sweep_dir) / RELAUNCH_DIR
    d.mkdir(parents=True, exist_ok=True)
    (d / f"{num}.json").write_text(json.dumps({"action": action, "run_id": run_id}), encoding="utf-8")


def relaunch_counts(sweep_dir) -> dict[str, int]:
    out: dict[str, int] = {}
    for p in sorted((Path(sweep_dir) / RELAUNCH_DIR).glob("*.json")):
        try:
            a = json.loads(p.read_text(encoding="utf-8"))["action"]
        except (OSError, ValueError, KeyError):
            continue
        out[a] = out.get(a, 0) + 1
    return out


@service_op()
def previous_runs(c, experiment_id: str, config_hash_: str) -> list[dict]:
    """Synthesis runs of the experiment with this config hash, newest first (:func:`_run_summary` each)."""
    runs = c.search_runs([experiment_id], filter_string=(f"tags.config_hash = '{config_hash_}' and "
                                                         f"tags.`{KIND_TAG}` = 'synthesize'"),
                         order_by=["attributes.start_time DESC"], max_results=100)
    return [_run_summary(r) for r in runs]


def _finish_open_sweeps_at_exit() -> None:
    for info in list(_OPEN_SWEEPS.values()):
        try:
            finish_sweep(info, failed=True)
        except Exception as e:  # noqa: BLE001 - at exit, report and go on
            logger.warning("could not close the parent run of sweep %s: %s", info.get("sweep_id"), e)


atexit.register(_finish_open_sweeps_at_exit)


#: Called (no arguments) when a sweep's jobs are done, before its parent run is finished; the
#: recorder registers one (its runs still waiting for their last files), so this module needs
#: not import it.
BEFORE_SWEEP_END: list = []


def swept_keys(overrides: Iterable[str]) -> list[str]:
    """The keys a sweep varies (values with a comma, or range/choice/glob sweeps)."""
    out = []
    for o in overrides:
        key, sep, value = o.partition("=")
        if sep and ("," in value or value.startswith(("range(", "choice(", "glob(", "interval("))):
            out.append(key.lstrip("+~"))
    return out


def override_pairs(overrides: Iterable[str]) -> dict[str, str]:
    """``key -> value`` of a command line's ``key=value`` overrides (``+``/``~`` prefixes dropped;
    the last of a repeated key wins, as in Hydra)."""
    out = {}
    for o in overrides:
        key, sep, value = o.partition("=")
        if sep:
            out[key.lstrip("+~")] = value
    return out


# --- reading back (for the report) --------------------------------------------------------------
def search_runs(uri: str, experiment: str, filter_string: str = ""):
    """Runs of ``experiment`` matching ``filter_string`` as a pandas DataFrame (``run_id``,
    ``status``, ``start_time``, ``metrics.*``, ``params.*``, ``tags.*``), newest first.

    Raises:
        LookupError: the experiment does not exist.
    """
    mlflow = _mlflow()
    exp_id = experiment_id(uri, experiment)
    if exp_id is None:
        raise LookupError(f"mlflow.experiment {experiment!r} does not exist in {uri}")
    # mlflow.search_runs reads the process-wide tracking URI: point it at ``uri`` for the call
    previous = mlflow.get_tracking_uri() if mlflow.is_tracking_uri_set() else None
    mlflow.set_tracking_uri(uri)
    try:
        return mlflow.search_runs(experiment_ids=[exp_id], filter_string=filter_string or "",
                                  output_format="pandas", max_results=100000,
                                  order_by=["attributes.start_time DESC"])
    finally:
        mlflow.set_tracking_uri(previous)


def metric_history(uri: str, run_id: str, key: str = "mse"):
    """``(steps, values)`` of a metric, sorted by step (numpy arrays)."""
    import numpy as np

    hist = client(uri).get_metric_history(run_id, key)
    hist = sorted(hist, key=lambda m: (m.step, m.timestamp))
    return (np.array([m.step for m in hist], dtype=np.int64), np.array([m.value for m in hist], dtype=np.float64))


def download_artifact(uri: str, run_id: str, path: str, dst: os.PathLike | str) -> Path:
    """Download one artifact of a run into ``dst``; returns the local path."""
    Path(dst).mkdir(parents=True, exist_ok=True)
    return Path(client(uri).download_artifacts(run_id, path, str(dst)))


def log_report(uri: str, experiment: str, files: Iterable[Path], *, params: Mapping[str, str],
               tags: Mapping[str, str]) -> str:
    """A run named ``report`` (tag ``ndf2hf.kind=report``) holding ``files`` at its root."""
    c = client(uri)
    exp_id = ensure_store(uri, experiment)
    run_id = start_run(c, exp_id, run_name="report", tags={KIND_TAG: "report", **tags},
                       params=params, source="pipelines.report")
    try:
        log_artifacts(c, run_id, files)
    except BaseException:
        end_run(c, run_id, "FAILED")
        raise
    end_run(c, run_id, "FINISHED")
    return run_id
