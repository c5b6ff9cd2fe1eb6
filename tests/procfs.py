"""Reading other processes through /proc, for the tests that look for worker processes.

Every reader treats a process (or thread) that ends between listing and reading as gone: the
short-lived children of a trainer or an evaluation pool (a shell its imports run, a worker that
just exited) do that often enough to fail a run now and then.
"""
from __future__ import annotations

import os


def children(pid: int) -> list[int]:
    """Pids of ``pid``'s children, across all of its threads (each thread has its own list)."""
    found = []
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except FileNotFoundError:
        return []
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                found += [int(p) for p in f.read().split()]
        except FileNotFoundError:
            pass
    return found


def cmdline(pid: int) -> str:
    """A process's command line with spaces between its arguments; "" once it has exited."""
    try:
        with open(f"/proc/{pid}/cmdline") as f:
            return f.read().replace("\0", " ")
    except (FileNotFoundError, ProcessLookupError):
        return ""


def alive(pid: int) -> bool:
    """Whether ``pid`` runs: it exists and is not a zombie (field 3 of its stat, after the name)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
