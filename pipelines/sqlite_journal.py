"""The journal of a local sqlite tracking store: write-ahead (WAL) for the stores we create.

MLflow leaves a new sqlite file in sqlite's default rollback journal, in which every commit
writes and syncs a journal file, syncs the database and deletes the journal (about 55 ms for a
small run's create, params, metrics and end here), and a writer's commit blocks the readers of
the other processes of a parallel sweep. In WAL mode the commits append to ``FILE.db-wal``;
with ``synchronous=NORMAL`` (sqlite's recommended setting for WAL) they are not synced one by
one, only at checkpoints (about 27 ms for the same run), and readers never wait for a writer.

What that costs: a process that is killed or fails loses nothing it committed (the WAL is in
the operating system's hands); a power loss or an operating-system crash may roll back the last
commits before the next checkpoint, never corrupt the file. The file needs the ``-wal`` and
``-shm`` files beside it while it is open (sqlite removes them when the last connection closes),
so copy a store with MLflow closed, or with sqlite's ``.backup``.

Only stores this package creates are made WAL (:func:`new_store`), and only on a local
filesystem: WAL's shared-memory index does not work across machines (NFS, Lustre, GPFS, SMB,
sshfs...), where the rollback journal stays. A store that exists keeps the journal it has; a
WAL one (ours, or made WAL by its owner) gets ``synchronous=NORMAL`` on our connections
(:func:`install`).
"""

from __future__ import annotations

import logging
import os
import sqlite3
from pathlib import Path

logger = logging.getLogger(__name__)

#: Filesystem types (``/proc/self/mountinfo``) shared across machines: no WAL there.
NETWORK_FILESYSTEMS = frozenset({
    "nfs", "nfs4", "cifs", "smb3", "smbfs", "ncpfs", "afs", "9p", "lustre", "gpfs", "beegfs", "glusterfs",
    "ceph", "cephfs", "fuse.sshfs", "fuse.glusterfs", "fuse.cephfs", "fuse.s3fs", "fuse.gcsfuse", "panfs",
    "orangefs", "pvfs2", "fuse.beegfs", "wekafs", "davfs", "fuse.rclone",
})
_INSTALLED = False


def filesystem_type(path: os.PathLike | str, mountinfo: os.PathLike | str = "/proc/self/mountinfo") -> str | None:
    """The type of the filesystem holding ``path`` (the longest mount point above it in
    ``mountinfo``), or None where that is not known (no ``/proc``)."""
    p = os.path.realpath(path)
    best, kind = "", None
    try:
        with open(mountinfo, encoding="utf-8", errors="replace") as f:
            for line in f:
                left, _, right = line.partition(" - ")
                fields, rest = left.split(), right.split()
                if len(fields) < 5 or not rest:
                    continue
                mount = fields[4].replace("\\040", " ")
                inside = p == mount or p.startswith(mount.rstrip("/") + "/")
                if inside and len(mount) >= len(best):
                    best, kind = mount, rest[0]
    except OSError:
        return None
    return kind


def local_filesystem(path: os.PathLike | str) -> bool:
    """Whether ``path`` is on a filesystem of this machine alone (True where that is not known)."""
    kind = filesystem_type(path)
    return kind is None or kind not in NETWORK_FILESYSTEMS


def new_store(db: Path) -> bool:
    """Before MLflow creates the store ``db`` (a file that does not exist yet): make it an empty
    sqlite database in WAL mode, when its folder is on a local filesystem. Returns whether it did."""
    if db.exists() or not local_filesystem(db.parent):
        return False
    try:
        con = sqlite3.connect(db)
        try:
            mode = con.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error as e:  # MLflow, creating the store next, reports what is wrong in its words
        logger.debug("could not make %s a write-ahead store: %s", db, e)
        return False
    return str(mode).lower() == "wal"


def journal_mode(db: os.PathLike | str) -> str:
    """The journal mode of the sqlite file ``db`` (``wal``, ``delete``, ...), read-only."""
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5.0)
    try:
        return str(con.execute("PRAGMA journal_mode").fetchone()[0]).lower()
    finally:
        con.close()


def install() -> None:
    """Every sqlite connection SQLAlchemy makes in this process from now on (MLflow's stores):
    ``synchronous=NORMAL`` when its database is in WAL mode. Once per process."""
    global _INSTALLED
    if _INSTALLED:
        return
    from sqlalchemy import event
    from sqlalchemy.pool import Pool

    @event.listens_for(Pool, "connect")
    def _wal_sync(dbapi_connection, record):
        if not isinstance(dbapi_connection, sqlite3.Connection):
            return
        try:
            if str(dbapi_connection.execute("PRAGMA journal_mode").fetchone()[0]).lower() == "wal":
                dbapi_connection.execute("PRAGMA synchronous=NORMAL")
        except sqlite3.Error as e:  # left as sqlite opens it
            logger.debug("sqlite journal settings left alone: %s", e)

    _INSTALLED = True
