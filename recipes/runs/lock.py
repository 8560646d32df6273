"""One training process per run directory: an exclusive advisory lock held while the run lives.

The lock is ``fcntl.flock`` on ``<run_dir>/run.lock``; the kernel drops it when the process
ends, however it ends (SIGKILL included), so a killed run leaves nothing that blocks its
resume. The file stays (removing it would let a second process lock a fresh inode while a
third still holds the old one) and holds the pid of the last holder, for the refusal message.
Worker processes (collector, evaluation) are spawned without the descriptor and never take it.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

LOCK_FILE = "run.lock"


class RunLocked(RuntimeError):
    """The run directory is held by another live process."""

    def __init__(self, run_dir: Path, pid: str) -> None:
        super().__init__(
            f"error: {run_dir} is in use by another training process (pid {pid}); "
            "nothing was changed"
        )
        self.run_dir, self.pid = run_dir, pid


class RunLock:
    """Holds the run directory for this process (:meth:`acquire`, or ``with RunLock(dir):``),
    or raises :class:`RunLocked` at once (no waiting) when another process holds it. The
    directory is created if needed; nothing else in it is touched."""

    def __init__(self, run_dir: str | Path) -> None:
        self.path = Path(run_dir) / LOCK_FILE
        self._fd: int | None = None
        self.created = False

    def acquire(self) -> RunLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.created = not self.path.exists()  # a refused start removes what it created
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)  # not inherited by children
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise RunLocked(self.path.parent, holder) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
