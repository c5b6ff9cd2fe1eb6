"""Helpers for mjnav's worker processes."""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import threading


def exit_with_parent() -> None:
    """Starts a daemon thread that ends this process as soon as its parent is gone.

    A killed parent never reads a worker's results nor closes its queue, so an orphaned worker
    would otherwise wait, or keep computing, forever.  In a child started by ``multiprocessing``
    the thread waits on the parent's sentinel, which also catches a parent that died while this
    process was still starting up (when ``os.getppid()`` already names init); elsewhere it polls
    the parent's pid.
    """
    parent = multiprocessing.parent_process()
    if parent is not None:
        def watch():
            multiprocessing.connection.wait([parent.sentinel])
            os._exit(1)
    else:
        parent_pid = os.getppid()

        def watch():
            while os.getppid() == parent_pid:
                threading.Event().wait(1.0)
            os._exit(1)

    threading.Thread(target=watch, daemon=True).start()
