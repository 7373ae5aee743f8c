"""One process per run directory: an exclusive lock held for a whole ``d2r optimize`` run.

Two processes writing the same run directory interleave their step logs (every step twice), and a later resume
would read the damaged log. :class:`RunDirectoryLock` takes an ``fcntl.flock`` on ``RUN/.lock`` (the kernel drops
it when the process dies, so a killed run leaves no stale lock) and writes its holder there, which the refusal
names. Whoever loads models for a run takes the lock first (``d2r optimize`` does, then passes it to
:meth:`~torchrl_d2r.optim.Demo2RewardOptimizer.run`), so a busy directory is refused in a moment, not after the
models load.
"""
from __future__ import annotations

import fcntl
import json
import os
import socket
import sys
import time
from pathlib import Path

from torchrl_d2r.run_files import RunFiles

__all__ = ["RunDirectoryBusy", "RunDirectoryLock"]


class RunDirectoryBusy(RuntimeError):
    """Another process holds the run directory."""


class RunDirectoryLock:
    """An exclusive, non-blocking lock on a run directory, as a context manager.

    Args:
        run_dir: the run directory (created if missing).

    Raises:
        RunDirectoryBusy: on entry, when another process (or another open lock in this one) holds it; the
            message names the holder's pid, host, start time and command.
        ValueError: on entry, when ``run_dir`` is a file.

    Examples:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as run:
        ...     with RunDirectoryLock(run):
        ...         try:
        ...             RunDirectoryLock(run).__enter__()
        ...         except RunDirectoryBusy as err:
        ...             print("refused:", "is in use by process" in str(err))
        refused: True
    """

    def __init__(self, run_dir: str | Path) -> None:
        self.run_dir = Path(run_dir)
        self.path = RunFiles(run_dir).lock
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        """Whether this lock is taken (entered and not yet left)."""
        return self._fd is not None

    def holds(self, run_dir: str | Path) -> bool:
        """Whether this lock is taken and on ``run_dir`` (the same directory, however it is spelled)."""
        return self.held and self.run_dir.resolve() == Path(run_dir).resolve()

    def __enter__(self) -> "RunDirectoryLock":
        if self.run_dir.exists() and not self.run_dir.is_dir():
            raise ValueError(f"the run directory {str(self.run_dir)!r} is a file, not a directory: give a new or an "
                             "existing run directory.")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 4096).decode(errors="replace")
            os.close(fd)
            raise RunDirectoryBusy(f"{self.path.parent} is in use by {self._describe(holder)}: wait for it to "
                                   "finish (or stop it), or give another run directory.") from None
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": time.strftime(
            "%Y-%m-%d %H:%M:%S"), "command": " ".join(sys.argv)}).encode())
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    @staticmethod
    def is_held(run_dir: str | Path) -> bool:
        """Whether a process holds ``run_dir``'s lock now (a run in progress), without taking it."""
        path = RunFiles(run_dir).lock
        if not path.is_file():
            return False
        fd = os.open(path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            fcntl.flock(fd, fcntl.LOCK_UN)
            return False
        except BlockingIOError:
            return True
        finally:
            os.close(fd)

    @staticmethod
    def _describe(holder: str) -> str:
        try:
            h = json.loads(holder)
            return f"process {h['pid']} on {h['host']} (since {h['since']}: {h['command']})"
        except (json.JSONDecodeError, KeyError, TypeError):
            return "another process"
