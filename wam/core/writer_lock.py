"""One writer per folder: an exclusive lock that names its holder.

Every command that writes a run or a dataset incrementally — ``wam-eval`` (``OUT/metrics.json``),
``wam-data collect`` / ``dagger`` / ``augment`` (the dataset), ``wam-advantage label``, ``wam-train`` (its
``output_dir``) — holds :class:`WriterLock` on its folder for as long as it writes. A second process that
tries is refused at once with :class:`FolderLocked`, which names the holder (pid, host, command, start
time), instead of both running and the last writer silently dropping the other's work.

The lock is ``fcntl.flock`` on ``FOLDER/.wam-lock`` (advisory, one per open file), so it is released when its
holder exits, however it exits: a crashed run leaves no stale lock, only the file, which records the last
holder and is reused. The file is never deleted (deleting it would let a third process lock a new file while
a second still holds the old one).
"""

from __future__ import annotations

import datetime
import fcntl
import json
import os
import socket
import sys
from pathlib import Path

LOCK_NAME = ".wam-lock"


class FolderLocked(ValueError):
    """Another process holds the folder's writer lock (the message names it). A ``ValueError``, so every
    command reports it as a named refusal (exit status 2), like any other input it cannot take."""


class WriterLock:
    """``with WriterLock(folder, "wam-eval"):`` — exclusive writing of ``folder`` (module docstring).

    The folder is created if needed (``create=False``: it must exist, else ``FileNotFoundError``).
    Re-entrant within one process for the same folder is not supported: take the lock once, at the top of
    the command.
    """

    def __init__(self, folder: str | Path, what: str, create: bool = True):
        self.folder, self.what, self.create = Path(folder), what, create
        self.path = self.folder / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> WriterLock:
        if self.create:
            self.folder.mkdir(parents=True, exist_ok=True)
        elif not self.folder.is_dir():
            raise FileNotFoundError(f"{self.folder}: no such folder")
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise FolderLocked(
                f"{self.folder} is being written by another process ({holder}); one writer per folder: "
                "wait for it to finish, or write elsewhere"
            ) from None
        holder = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "what": self.what,
            "command": " ".join(sys.argv)[:500],
            "since": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(holder).encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __del__(self) -> None:  # an abandoned holder (a writer object dropped mid-run) frees the folder
        self.release()

    def __enter__(self) -> WriterLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _read_holder(fd: int) -> str:
    try:
        raw = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
    except (OSError, ValueError):
        raw = {}
    if not raw:
        return "holder unknown"
    return f"{raw.get('what', '?')}, pid {raw.get('pid')} on {raw.get('host')}, since {raw.get('since')}: " \
           f"{raw.get('command', '')}"
