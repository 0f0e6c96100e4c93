"""The run recorder: one MLflow run from its start to FINISHED, FAILED or KILLED, losing nothing.

Every entry point records through this class (``synthesize`` per job, ``ambiguity`` for its parent
and every surface, ``tune`` for its study and trials, ``report``)::

    with RunRecorder.start(uri, experiment_id, run_name="...", tags={...}, params={...},
                           local_dir=out) as rec:
        rec.log(metrics={...}, tags={...}, history=history)   # one store transaction
        np.save(rec.local_dir / "heightfield.npy", h)   # written locally first
        rec.log_files()                                   # then recorded

On leaving the block the run ends FINISHED, or KILLED (``KeyboardInterrupt``/``SystemExit``), or
FAILED (any other exception; tag ``error``, ``error.txt`` logged). Files are always written to
``local_dir`` first: when the run's artifact store is a local folder, ``local_dir`` *is* the run's
artifact folder (nothing is copied twice); otherwise the files are uploaded by :meth:`log_files`.

If recording itself fails (the server went away, the artifact folder became read-only), the
recorder logs one line naming the local folder that still holds everything, tries to end the run
FAILED, and raises :class:`RecordingError`; the files are not deleted. The one exception is the
run's params, sent just after the run is created: should the store drop them (a tracking server
restarting at that moment), the run goes on and they are sent again before its next record; the
run never ends FINISHED without them.
"""

from __future__ import annotations

import logging
import shutil
import traceback
from pathlib import Path
from typing import Any, Iterable, Mapping

from . import tracking

logger = logging.getLogger(__name__)


class RecordingError(RuntimeError):
    """Recording to MLflow failed; ``local_dir`` still holds every file written so far."""

    def __init__(self, msg: str, local_dir: Path | None):
        super().__init__(msg)
        self.local_dir = local_dir


def _local_artifact_dir(artifact_uri: str) -> Path | None:
    from urllib.parse import unquote, urlparse

    if artifact_uri.startswith("file:"):
        return Path(unquote(urlparse(artifact_uri).path))
    if "://" not in artifact_uri and artifact_uri.startswith("/"):
        return Path(artifact_uri)
    return None


class RunRecorder:
    """One MLflow run (see the module docstring). Create with :meth:`start`."""

    def __init__(self, client, uri: str, run_id: str, local_dir: Path, direct: bool, fallback_dir: Path):
        self.client, self.uri, self.run_id = client, uri, run_id
        self.local_dir = local_dir
        self.direct = direct  # local_dir is the run's own artifact folder
        self.fallback_dir = fallback_dir
        self.status: str | None = None
        self._logged: set[Path] = set()
        self._later = None  # files still being written elsewhere (finish_later)
        self._unsent_params: dict[str, str] | None = None  # the store dropped them at the start

    # --- lifecycle --------------------------------------------------------------------------------
    @classmethod
    def start(cls, uri: str, experiment_id: str, *, run_name: str, tags: Mapping[str, Any],
              params: Mapping[str, str] | None = None, local_dir: Path, source: str = "pipelines.synthesize",
              client=None) -> "RunRecorder":
        """Create the run (RUNNING) with its tags and params. Files go to the run's own artifact
        folder when it is local and writable, else to ``local_dir`` (uploaded by :meth:`log_files`).

        Raises whatever the store raised if the run could not be created (then there is no run).
        Once it exists, a failure to send its params does not raise: they are sent again before
        the run's next record (see the module docstring)."""
        c = client if client is not None else tracking.client(uri)
        info = tracking.create_run(c, experiment_id, run_name=run_name, tags=tags, source=source)
        run_id = info.run_id
        local_dir = Path(local_dir)
        art = _local_artifact_dir(info.artifact_uri)
        direct = False
        if art is not None:
            try:
                art.mkdir(parents=True, exist_ok=True)
                direct = True
            except OSError:
                direct = False
        target = art if direct else local_dir
        target.mkdir(parents=True, exist_ok=True)
        rec = cls(c, uri, run_id, target, direct, local_dir)
        if params:
            try:
                tracking.log_params(c, run_id, params)
            except Exception as e:  # noqa: BLE001 - the run exists: it must not be left RUNNING unseen
                rec._unsent_params = dict(params)
                logger.warning("run %s: its params were not recorded (%s: %s); sending them again before its "
                               "next record", run_id, type(e).__name__, tracking.first_line(e))
        return rec

    def __enter__(self) -> "RunRecorder":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc is None:
            if self._later is not None and self.status is None and not self._later.done():
                _defer(self)  # ended FINISHED by finish_deferred() once its files are in
                return False
            self._finish_later_files()
            self.end("FINISHED")
            return False
        try:
            self._finish_later_files()
        except Exception as e:  # noqa: BLE001 - already failing: keep the first error
            logger.warning("run %s: %s", self.run_id, e)
        status = "KILLED" if isinstance(exc, (KeyboardInterrupt, SystemExit)) else "FAILED"
        if isinstance(exc, RecordingError):
            self.end("FAILED", quiet=True)
            return False
        try:
            self.write_text("error.txt", "".join(traceback.format_exception(exc)))
            self.set_tags({"error": f"{type(exc).__name__}: {exc}"[:5000]})
            self.log_files()
        except Exception as e:  # noqa: BLE001 - already failing: keep the first error
            logger.warning("could not record the error of run %s: %s", self.run_id, e)
        self.end(status, quiet=True)
        return False

    def end(self, status: str, *, quiet: bool = False) -> None:
        """End the run (once) with ``status``."""
        if self.status is not None:
            return
        if not quiet:
            self._send_params()  # a FINISHED run has its params, else RecordingError
        try:
            tracking.end_run(self.client, self.run_id, status)
            self.status = status
        except Exception as e:  # noqa: BLE001
            if not quiet:
                raise self._failed(f"ending run {self.run_id} {status}", e) from None
            logger.warning("could not end run %s as %s: %s", self.run_id, status, e)

    def finish_later(self, batch) -> None:
        """Files still being written elsewhere (a :class:`pipelines.figure_drawer.Batch`: its
        ``done()`` and ``wait() -> paths``): the run ends FINISHED only once they are recorded.
        Leaving the block before they are written hands the run to :func:`finish_deferred`. A
        second batch joins the first."""
        self._later = batch if self._later is None else self._later.joined(batch)

    def _finish_later_files(self) -> None:
        batch, self._later = self._later, None
        if batch is not None:
            self.log_files(batch.wait())

    # --- recording -------------------------------------------------------------------------------
    def _failed(self, what: str, e: BaseException) -> RecordingError:
        keep = self.local_dir
        if self.direct:
            # the run's artifact folder may be the problem: copy what we have next to the job
            try:
                shutil.copytree(self.local_dir, self.fallback_dir, dirs_exist_ok=True)
                keep = self.fallback_dir
            except OSError:
                pass
        msg = (f"recording to {self.uri} failed while {what} ({type(e).__name__}: {tracking.first_line(e)}); "
               f"everything computed is kept in {keep}")
        return RecordingError(msg, keep)

    def _send_params(self) -> None:
        """The params the store dropped when the run started, before anything else of the run."""
        if self._unsent_params:
            try:
                tracking.log_params(self.client, self.run_id, self._unsent_params)
            except Exception as e:  # noqa: BLE001 - mlflow raises many kinds
                raise self._failed("logging params", e) from None
            self._unsent_params = None

    def _guard(self, what: str, fn, *args, **kwargs):
        self._send_params()
        try:
            return fn(*args, **kwargs)
        except RecordingError:
            raise
        except Exception as e:  # noqa: BLE001 - mlflow raises many kinds
            raise self._failed(what, e) from None

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        self._guard("setting tags", tracking.set_tags, self.client, self.run_id, tags)

    def log_params(self, params: Mapping[str, str]) -> None:
        self._guard("logging params", tracking.log_params, self.client, self.run_id, params)

    def log_metrics(self, metrics: Mapping[str, float], *, step: int = 0) -> None:
        self._guard("logging metrics", tracking.log_metrics, self.client, self.run_id, metrics, step=step)

    def log(self, *, metrics: Mapping[str, float] | None = None, tags: Mapping[str, Any] | None = None,
            history=None, **curve_kwargs) -> None:
        """Summary metrics (step 0), tags and the curves of ``history``
        (:func:`tracking.curve_items` with ``curve_kwargs``) in as few store transactions as the
        limits allow."""
        items = tracking.curve_items(history, **curve_kwargs) if history is not None else []
        items += tracking.metric_items(metrics or {})
        self._guard("logging metrics and tags", tracking.log_items, self.client, self.run_id, metrics=items,
                    tags=tracking.tag_items(tags or {}))

    def log_series(self, series: Mapping[str, Any], steps) -> int:
        return self._guard("logging curves", tracking.log_series, self.client, self.run_id, series, steps)

    def path(self, name: str) -> Path:
        """Where to write the artifact ``name`` (under :attr:`local_dir`)."""
        p = self.local_dir / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def write_text(self, name: str, text: str) -> Path:
        p = self.path(name)
        try:
            p.write_text(text, encoding="utf-8")
        except OSError as e:
            raise self._failed(f"writing {name}", e) from None
        return p

    def log_files(self, paths: Iterable[Path] | None = None, artifact_path: str | None = None) -> None:
        """Record files. Files under :attr:`local_dir` are already in place when it is the run's
        own artifact folder; others (and everything for remote stores) are uploaded, once."""
        if paths is None:
            paths = sorted(p for p in self.local_dir.rglob("*") if p.is_file())
        for p in paths:
            p = Path(p)
            if not p.is_file():
                continue
            inside = self.direct and self.local_dir in p.resolve().parents
            if inside and artifact_path is None:
                continue
            if p in self._logged and artifact_path is None:
                continue
            sub = artifact_path
            if sub is None and self.local_dir in p.resolve().parents:
                rel = p.resolve().parent.relative_to(self.local_dir.resolve())
                sub = None if str(rel) == "." else str(rel)
            if self.direct:  # a copy into the run's own folder, as MLflow's local repository makes
                self._guard(f"logging {p.name}", _copy_into, p, self.local_dir / sub if sub else self.local_dir)
            else:
                self._guard(f"logging {p.name}", tracking.log_artifacts, self.client, self.run_id, [p], artifact_path=sub)
            self._logged.add(p)


def _copy_into(path: Path, folder: Path) -> None:
    """``path`` copied into ``folder`` (made if missing), as ``log_artifact`` copies into a local
    artifact folder, without asking the store where that folder is (a query per file)."""
    folder.mkdir(parents=True, exist_ok=True)
    dst = folder / path.name
    if dst.exists() and dst.samefile(path):
        return
    tmp = folder / f".{path.name}.partial"
    shutil.copy2(path, tmp)  # whole, then in place: a reader never sees half a file
    tmp.replace(dst)


# --- runs whose last files are still being written (finish_later) -----------------------------------
_DEFERRED: list[RunRecorder] = []
_AT_EXIT = False  # finish_deferred registered with atexit
#: At most this many runs wait for their files; the oldest is then waited for (back-pressure).
MAX_DEFERRED = 2
#: Seconds between two looks at the runs waiting for their files, for a process that waits for
#: something else meanwhile (a parallel sweep's parent for its workers' jobs, an idle worker for
#: its next job): else a run done early stays RUNNING until that wait ends.
POLL_S = 0.2


def _finish_all() -> None:
    finish_deferred(block=True)


tracking.BEFORE_SWEEP_END.append(_finish_all)  # a sweep's parent ends after its jobs' runs


def _defer(rec: RunRecorder) -> None:
    global _AT_EXIT
    if not _AT_EXIT:
        import atexit

        atexit.register(finish_deferred, block=True)  # after a sweep's end, Ctrl-C or an error too
        _AT_EXIT = True
    _DEFERRED.append(rec)
    while len(_DEFERRED) > MAX_DEFERRED:
        _finish(_DEFERRED.pop(0))


def finish_deferred(*, block: bool = False) -> int:
    """End FINISHED the runs whose late files are now written (all of them with ``block``, waiting);
    returns how many are still waiting."""
    for rec in list(_DEFERRED):
        if block or rec._later is None or rec._later.done():
            _DEFERRED.remove(rec)
            _finish(rec)
    return len(_DEFERRED)


def _finish(rec: RunRecorder) -> None:
    try:
        rec._finish_later_files()
        rec.end("FINISHED")
    except RecordingError as e:
        logger.error("%s", e)
        rec.end("FAILED", quiet=True)
    except Exception as e:  # noqa: BLE001 - a figure could not be drawn at all: the run lacks it
        logger.error("run %s: its last files could not be written (%s: %s)", rec.run_id, type(e).__name__, e)
        rec.set_tags({"error": f"{type(e).__name__}: {e}"[:5000]})
        rec.end("FAILED", quiet=True)
