"""Unix sockets between this package's own processes (a figure drawer's copies for the forked
workers, the store service): each in a new private temporary folder (mode 0700; never a network
address), removed with it."""

from __future__ import annotations

import os


def listen(prefix: str, backlog: int = 16):
    """A listening Unix socket in a new private folder (``prefix`` names it): ``(socket, path)``."""
    import socket
    import tempfile

    path = os.path.join(tempfile.mkdtemp(prefix=prefix), "socket")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.bind(path)
        sock.listen(backlog)
    except OSError:
        sock.close()
        remove(path)
        raise
    return sock, path


def remove(path: str) -> None:
    """The socket at ``path`` and its private folder, whatever of them is still there."""
    for remove_one, what in ((os.unlink, path), (os.rmdir, os.path.dirname(path))):
        try:
            remove_one(what)
        except OSError:
            pass
