"""Safe results files: atomic writes, and one writer per results directory.

A file is written to a temporary name in its own directory, flushed to disk, then moved over
the target with ``os.replace`` (atomic on POSIX), so a killed run leaves either the old file or
the new one.  A :class:`DirectoryLock` keeps a second process out of a directory that one is
writing (two evaluations appending to one ``episodes.jsonl`` would mix their episodes).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import tempfile
import time
from pathlib import Path
from typing import BinaryIO, Callable


def atomic_write(path, write: Callable[[BinaryIO], object]) -> None:
    """Writes ``path`` by calling ``write(f)`` on a binary file object, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes files 0600; results are for reading.
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_text(path, text: str) -> None:
    """Writes the UTF-8 ``text`` to ``path`` atomically."""
    atomic_write(path, lambda f: f.write(text.encode()))


LOCK_FILE = ".mjnav.lock"


class DirectoryLocked(OSError):
    """Another live process holds the lock of a results directory."""


class DirectoryLock:
    """An exclusive lock on a results directory, held by one process while it writes there.

    The lock is ``fcntl.flock`` on ``DIR/.mjnav.lock``: the kernel drops it when its process
    ends, however it ends (``kill -9`` included), so a stale lock of a dead process is simply
    taken over.  The file holds the holder's pid and command, for the message a second process
    gets.  The descriptor is not inherited by worker processes (Python opens files
    non-inheritable), so only the process that took the lock holds it.  Use as a context manager::

        with DirectoryLock("results/eval", "mjnav eval"):
            ...
    """

    def __init__(self, directory, what: str):
        self.directory, self.what = Path(directory), what
        self._fd: int | None = None

    def __enter__(self) -> "DirectoryLock":
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self.directory / LOCK_FILE
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 4096, 0).decode(errors="replace")
            os.close(fd)
            try:
                info = json.loads(holder)
                who = f"pid {info['pid']} ({info['what']}, since {info['since']})"
            except (ValueError, KeyError, TypeError):
                who = "another process"
            raise DirectoryLocked(
                f"{self.directory} is in use by {who}; wait for it to finish or stop it, "
                "or write to another directory") from None
        record = {"pid": os.getpid(), "what": self.what,
                  "since": time.strftime("%Y-%m-%d %H:%M:%S")}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(record).encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.close(self._fd)  # Closing the descriptor releases the flock.
            self._fd = None


def file_sha256(path) -> str:
    """The hex SHA-256 of the file at ``path``."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
