"""The tracking store in a process of its own, so that a command's jobs never import MLflow.

Importing MLflow and its SQL store costs about 1.8 s of CPU (``import mlflow`` 1.2 s, the
SQLAlchemy store 0.6 s), and it lay on the critical path of every command: the command line's
check opens the store, a sweep its parent run, each job its run. ``python -m
pipelines.synthesize`` starts this service first thing (:func:`pipelines.startup.start_early`): it
imports them on the second core while the command imports Hydra and the core and composes its
jobs (about 1.7 s), then carries out the store operations of :mod:`pipelines.tracking` marked
:func:`~pipelines.tracking.service_op` for the command and for its parallel sweep's forked
workers, one request at a time (the store takes one writer at a time anyway), over a Unix
socket in a private temporary folder (mode 0700, never a network address). A job's process then
holds a :class:`pipelines.tracking.RemoteClient` instead of an ``MlflowClient``.

Requests and answers are plain values (strings, numbers, lists, dicts, numpy arrays and the
tracking module's named tuples), pickled between this package's own processes over their own
socket; never a user's file. An exception in the service comes back as one of the same name and
message (:class:`RemoteStoreError`; a built-in one as itself, say the ``ValueError`` of a
deleted experiment).

This module is the commands' side (start, requests, the end); the service's own process is
:mod:`pipelines.store_server`.

Only speed depends on it: a process that cannot reach the service (it did not start, it died)
carries out the operation itself, with MLflow imported then (one warning). Served are sqlite
stores (the default and the common case); a tracking server's URI is used in the job's process as
before. The service ignores Ctrl-C and SIGTERM (sent to the whole group, they end the jobs, which
then record their runs KILLED through it), ends when the command's pipe closes and its last
client has left (removing its socket), and the command waits for it, by its pid, at exit (then
SIGKILL by its pid, should it hang).
"""

from __future__ import annotations

import logging
import os
import pickle
import struct
import sys
import threading

logger = logging.getLogger(__name__)

_HEADER = struct.Struct(">I")
#: The service's socket, in the environment of the parallel launcher's loky workers
#: (:func:`worker_env`): they record through it too.
ENV = "NDF2HF_STORE_SERVICE"


class RemoteStoreError(RuntimeError):
    """An exception raised in the service (not a built-in one): its type's name and its message."""


class _Service:
    def __init__(self, proc, path: str):
        self.proc, self.path = proc, path


_SERVICE: _Service | None = _Service(None, os.environ[ENV]) if os.environ.get(ENV) else None  # None: a client only
_CONN: tuple[int, object] | None = None  # (pid, socket) of this process's connection
_DEAD: str | None = None  # why this process no longer uses the service
_LOCK = threading.Lock()  # one request at a time on this process's connection, whichever thread asks


def worker_env() -> dict[str, str]:
    """What a worker process started from this one needs in its environment to record through
    the service (nothing when this process does not)."""
    return {ENV: _SERVICE.path} if running() else {}


def served(uri: str) -> bool:
    """Whether the store at ``uri`` (resolved) is a kind this service serves: a sqlite file."""
    return uri.startswith("sqlite:///")


def serves(uri: str) -> bool:
    """Whether this process records to the store at ``uri`` through the service."""
    return running() and served(uri)


def start() -> None:
    """Start the service (idempotent; :func:`pipelines.startup.start_early` does, first thing in a
    synthesis command); it imports MLflow while this process goes on."""
    global _SERVICE
    if _SERVICE is not None:
        return
    import atexit
    import subprocess

    from . import local_socket
    from .paths import PROJECT_ROOT, child_env

    listener, path = local_socket.listen("ndf2hf-store-", 64)
    try:
        fd = listener.fileno()
        proc = subprocess.Popen([sys.executable, "-m", "pipelines.store_server", "--listen-fd", str(fd), path],
                                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, env=child_env(), cwd=PROJECT_ROOT,
                                pass_fds=(fd,))
    except OSError:
        local_socket.remove(path)
        raise
    finally:
        listener.close()  # the service's now
    _SERVICE = _Service(proc, path)
    atexit.register(close)  # registered first, so it runs last: after the sweep's and runs' ends


def running() -> bool:
    """Whether this process records through the service (it was started, and answers)."""
    return _SERVICE is not None and _DEAD is None


def after_fork() -> None:
    """In a forked child: the parent's connection is not ours (a new one is made at first use)."""
    global _CONN, _LOCK
    _CONN = None
    _LOCK = threading.Lock()


def _connection():
    global _CONN
    if _CONN is not None and _CONN[0] == os.getpid():
        return _CONN[1]
    import socket

    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.connect(_SERVICE.path)
    _CONN = (os.getpid(), sock)
    return sock


def _recv_exact(sock, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise EOFError("the store service closed the connection")
        buf += chunk
    return bytes(buf)


def send_message(sock, obj) -> None:
    """``obj`` pickled, after its length (4 bytes), to our own process at the other end."""
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    sock.sendall(_HEADER.pack(len(data)) + data)


def receive_message(sock):
    """The next message :func:`send_message` sent from the other end (our own process)."""
    (n,) = _HEADER.unpack(_recv_exact(sock, _HEADER.size))
    return pickle.loads(_recv_exact(sock, n))  # our own service's answer, over our own socket


def call(name: str, args: tuple, kwargs: dict) -> tuple[bool, object]:
    """Carry out the store operation ``name(*args, **kwargs)`` in the service: ``(True, result)``;
    its exception raised here; ``(False, None)`` when the service cannot be reached (then this
    process stops using it: the caller does the operation itself)."""
    global _DEAD
    if not running():
        return False, None
    try:
        with _LOCK:
            sock = _connection()
            send_message(sock, (name, args, kwargs))
            answer = receive_message(sock)
    except (OSError, EOFError, pickle.PickleError, struct.error) as e:
        _DEAD = f"{type(e).__name__}: {e}"
        logger.warning("store service unreachable (%s); recording in this process from now on", _DEAD)
        return False, None
    if answer[0] == "ok":
        return True, answer[1]
    _, type_name, message = answer
    import builtins

    exc_type = getattr(builtins, type_name, None)
    if isinstance(exc_type, type) and issubclass(exc_type, Exception):
        raise exc_type(message)
    raise type(type_name, (RemoteStoreError,), {})(message)


def close(timeout: float = 10.0) -> None:
    """At exit: this process's connection closed, the service's pipe closed, the service waited
    for (then stopped by its pid)."""
    global _SERVICE, _CONN
    if _CONN is not None and _CONN[0] == os.getpid():
        try:
            _CONN[1].close()
        except OSError:
            pass
    _CONN = None
    service, _SERVICE = _SERVICE, None
    if service is None:
        return
    import subprocess

    p = service.proc
    if p is None:  # a worker's: the service is its command's
        return
    try:
        p.stdin.close()
    except OSError:
        pass
    try:
        p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()  # it ignores SIGTERM (see the module docstring)
        p.wait()
    from . import local_socket

    local_socket.remove(service.path)
