"""The store service's process (:mod:`pipelines.store_service` starts it and talks to it).

``python -m pipelines.store_server --listen-fd FD PATH``: imports MLflow and its SQL store
(:func:`pipelines.tracking.warm_store`), then answers the requests of the clients that connect
to the listening socket ``FD`` (its path ``PATH``, removed when it ends), one at a time: each a
store operation of :mod:`pipelines.tracking` (``SERVICE_OPS``), carried out with an
``MlflowClient`` per tracking URI kept for the process's life. It ends once its standard input
(the command's pipe) is closed and no client is connected.
"""

from __future__ import annotations

import logging
import os
import sys

from .local_socket import remove
from .store_service import receive_message, send_message


def serve(listener, control_fd: int) -> int:
    """Answer each client's requests (:func:`pipelines.store_service.call`) until ``control_fd`` (the command's pipe)
    closes and no client is connected."""
    import selectors
    import signal

    # Ctrl-C or a scheduler's SIGTERM reach the whole group: the jobs then record their runs KILLED,
    # through this process, which leaves once they and the command have gone
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    from . import tracking
    from .cli import release_gc

    tracking.warm_store()  # MLflow and its SQL store, before the first request
    release_gc()
    clients: dict[str, object] = {}  # tracking URI -> MlflowClient
    sel = selectors.DefaultSelector()
    sel.register(listener, selectors.EVENT_READ, "accept")
    sel.register(control_fd, selectors.EVENT_READ, "control")
    control_open, n_conns = True, 0
    while control_open or n_conns:
        for key, _ in sel.select():
            if key.data == "accept":
                conn, _ = listener.accept()
                conn.setblocking(True)
                sel.register(conn, selectors.EVENT_READ, "client")
                n_conns += 1
            elif key.data == "control":
                if not os.read(control_fd, 4096):  # the command has closed its end
                    sel.unregister(control_fd)
                    control_open = False
            else:
                conn = key.fileobj
                try:
                    request = receive_message(conn)
                except (OSError, EOFError):
                    sel.unregister(conn)
                    conn.close()
                    n_conns -= 1
                    continue
                try:
                    send_message(conn, _answer(tracking, clients, request))
                except OSError:  # that client is gone
                    pass
    return 0


def _answer(tracking, clients: dict, request) -> tuple:
    name, args, kwargs = request
    try:
        fn, first = tracking.SERVICE_OPS[name]
        if first == "client":
            uri, *rest = args
            if uri not in clients:
                clients[uri] = tracking.mlflow_client(uri)
            result = fn(clients[uri], *rest, **kwargs)
        else:
            result = fn(*args, **kwargs)
        return ("ok", result)
    except Exception as e:  # noqa: BLE001 - every error goes back to the asking process
        return ("error", type(e).__name__, str(e))


if __name__ == "__main__":
    from pipelines.cli import hold_gc

    hold_gc()  # released once MLflow is in
    logging.basicConfig(level=logging.WARNING, format="[store service] %(levelname)s %(message)s")
    import socket as _socket

    from pipelines.cli import exit_now

    _i = sys.argv.index("--listen-fd")
    _listener = _socket.socket(fileno=int(sys.argv[_i + 1]))
    try:
        _code = serve(_listener, sys.stdin.fileno())
    finally:
        remove(sys.argv[_i + 2])  # the socket and its folder, whoever ends first
    exit_now(_code)  # without the teardown of MLflow's modules (about 1 s)
