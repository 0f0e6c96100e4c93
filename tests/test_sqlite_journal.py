"""The local sqlite store's journal (pipelines.sqlite_journal): the stores we create are WAL on
a local filesystem and rollback-journal on a shared one; existing stores keep their journal; WAL
stores are synced at checkpoints (synchronous=NORMAL), on our connections only; runs recorded in
one are read back whole by a fresh process."""

from __future__ import annotations

import sqlite3
import subprocess
import sys

from pipelines import sqlite_journal, tracking

MOUNTINFO = """\
22 1 8:1 / / rw,relatime shared:1 - ext4 /dev/sda1 rw
30 22 0:40 / /shared rw,relatime shared:9 - nfs4 server:/export rw,vers=4.2
31 30 0:41 / /shared/scratch rw,relatime shared:10 - tmpfs tmpfs rw
32 22 0:42 / /mnt/with\\040space rw - lustre 10.0.0.1@tcp:/fs rw
"""


def test_filesystem_type_is_the_longest_mount_above_the_path(tmp_path):
    info = tmp_path / "mountinfo"
    info.write_text(MOUNTINFO)
    assert sqlite_journal.filesystem_type("/home/u/x.db", info) == "ext4"
    assert sqlite_journal.filesystem_type("/shared/runs/x.db", info) == "nfs4"
    assert sqlite_journal.filesystem_type("/shared/scratch/x.db", info) == "tmpfs"
    assert sqlite_journal.filesystem_type("/sharedx/x.db", info) == "ext4"  # a prefix is not a mount
    assert sqlite_journal.filesystem_type("/mnt/with space/x.db", info) == "lustre"
    assert sqlite_journal.filesystem_type("/x", tmp_path / "missing") is None


def test_a_new_store_is_wal_and_synced_at_checkpoints(tmp_path):
    uri = f"sqlite:///{tmp_path / 's' / 'runs.db'}"
    tracking.ensure_store(uri, "ndf2hf")
    assert sqlite_journal.journal_mode(tmp_path / "s" / "runs.db") == "wal"
    store = tracking.client(uri)._tracking_client.store
    with store.engine.connect() as con:
        assert con.exec_driver_sql("PRAGMA synchronous").fetchone()[0] == 1  # NORMAL
    # a plain connection (another program's) keeps sqlite's default
    assert sqlite3.connect(tmp_path / "s" / "runs.db").execute("PRAGMA synchronous").fetchone()[0] == 2


def test_a_new_store_on_a_shared_filesystem_keeps_the_rollback_journal(tmp_path, monkeypatch):
    monkeypatch.setattr(sqlite_journal, "filesystem_type", lambda path, *a: "nfs4")
    uri = f"sqlite:///{tmp_path / 'runs.db'}"
    tracking.ensure_store(uri, "ndf2hf")
    assert sqlite_journal.journal_mode(tmp_path / "runs.db") == "delete"
    store = tracking.client(uri)._tracking_client.store
    with store.engine.connect() as con:
        assert con.exec_driver_sql("PRAGMA synchronous").fetchone()[0] == 2  # FULL, as sqlite sets it


def test_an_existing_store_keeps_its_journal(tmp_path):
    db = tmp_path / "runs.db"
    con = sqlite3.connect(db)
    con.execute("CREATE TABLE t (x)")  # someone's file, in the default journal
    con.close()
    assert sqlite_journal.new_store(db) is False
    assert sqlite_journal.journal_mode(db) == "delete"


def test_runs_in_a_wal_store_read_back_whole_from_a_fresh_process(tmp_path):
    """What one process committed (and left without a checkpoint, killed) another one reads."""
    uri = f"sqlite:///{tmp_path / 'runs.db'}"
    exp = tracking.ensure_store(uri, "ndf2hf")
    code = f"""
import os
from pipelines import tracking
c = tracking.client({uri!r})
r = c.create_run({exp!r})
c.log_param(r.info.run_id, "p", "v")
for i in range(50):
    c.log_metric(r.info.run_id, "m", float(i), step=i)
c.set_terminated(r.info.run_id)
print(r.info.run_id, flush=True)
os._exit(0)  # no close, no checkpoint
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    rid = p.stdout.split()[-1]
    assert (tmp_path / "runs.db-wal").exists()
    c = tracking.client(uri)
    run = c.get_run(rid)
    assert run.info.status == "FINISHED" and run.data.params == {"p": "v"}
    assert [m.value for m in c.get_metric_history(rid, "m")] == [float(i) for i in range(50)]


def test_a_store_sqlite_cannot_open_is_left_to_mlflow(tmp_path, monkeypatch):
    def refused(*a, **k):
        raise sqlite3.OperationalError("unable to open database file")

    monkeypatch.setattr(sqlite_journal.sqlite3, "connect", refused)
    assert sqlite_journal.new_store(tmp_path / "runs.db") is False
    assert not (tmp_path / "runs.db").exists()
