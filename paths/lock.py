"""One process at a time in a programme directory: an OS file lock on ``DIR/.dem-lab.lock``.

``dem-lab run`` and ``dem-lab resume`` take the lock before they read or write the manifest and
hold it until they return, so a second run or resume of the same directory is refused instead of
running every test twice. The lock is ``flock(2)``: the kernel releases it when the holder exits,
however it exits (SIGKILL included), so a killed run never leaves a stale lock behind. The file
holds the pid of the holder, for the message of a refused second process; it stays in the
directory (removing it would race with a process taking it).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from dem_lab.bounds import InputError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no lock (docs/limits.md)
    fcntl = None

LOCK_NAME = ".dem-lab.lock"


class DirectoryBusy(InputError):
    """Another process holds the directory's lock."""


@contextlib.contextmanager
def locked(directory):
    """Hold the lock of ``directory`` (created if needed) for the ``with`` block, or raise DirectoryBusy."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / LOCK_NAME
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)   # not inherited by child processes (PEP 446)
    try:
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
                raise DirectoryBusy(f"{directory}: in use by another dem-lab run or resume (pid {holder}); "
                                    "wait for it to end or stop it first") from None
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield path
    finally:
        os.close(fd)   # releases the lock
