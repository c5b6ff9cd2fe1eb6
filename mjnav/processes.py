"""Helpers for mjnav's worker processes."""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.connection
import os
import signal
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


@contextlib.contextmanager
def sigterm_as_interrupt():
    """While the block runs, SIGTERM raises KeyboardInterrupt in the main thread, as Ctrl-C does.

    A polite kill (a scheduler's preemption, ``kill PID``) then stops work the way Ctrl-C does:
    checkpoints are saved and finished results kept.  Outside the main thread, where Python
    cannot install signal handlers, it changes nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_sigterm(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
