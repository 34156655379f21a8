"""What a run directory holds: the names of a run's outputs (docs/outputs.md).

Light on purpose (no dolfinx, no PETSc): the command line checks --out with it on rank 0
before any rank imports the stack, which has to be initialised on all ranks or none.
"""

from __future__ import annotations

import errno
import fcntl
import logging
import os
import socket
import sys
import time
from pathlib import Path

log = logging.getLogger(__name__)

#: The files and folders a run writes in its directory (relax and stretch, docs/outputs.md).
RUN_FILES = ("scene.toml", "summary.json", "steps.csv", "attempts.csv", "steps_superseded.csv",
             "attempts_superseded.csv", "face_reactions.csv",
             "face_reactions_superseded.csv", "particles.pvd", "particles.csv", "particles.vtk",
             "matrix.xdmf", "matrix.h5", "matrix_series.xdmf", "matrix_series.h5")
RUN_FOLDERS = ("states", "particles_series", "checkpoint", "mesh", "matrix_series",
               "hard_steps")


def holds_run(out: Path) -> str | None:
    """The first file or folder of an earlier run in `out`, or None."""
    out = Path(out)
    return next((n for n in RUN_FILES + RUN_FOLDERS if (out / n).exists()), None)


#: The lock file a run holds in its directory while it writes there (`RunLock`).
LOCK_NAME = ".ferrofem.lock"

#: errno values of a file system without POSIX record locks (the run goes on unlocked).
_NO_LOCKS = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL}


class RunDirInUse(RuntimeError):
    """Another live process runs in the directory (it holds `LOCK_NAME`)."""


class RunLock:
    """An exclusive POSIX record lock (``fcntl.lockf``) on `LOCK_NAME` in a run directory.

    Two processes writing the same checkpoint, steps.csv and states would corrupt both runs
    (a job submitted twice, a requeued job whose first instance still runs); the lock makes
    the second one stop before it writes anything. The kernel (and an NFS lock manager)
    drops the lock when its process ends in any way, SIGKILL at a wall-time limit included,
    so a requeued job never finds a stale lock. The file stays and names its last holder
    (host, pid, start, command line), which the refusal quotes. On a file system without
    record locks the run goes on unlocked, with a warning.

    A process does not conflict with its own lock (POSIX record locks are per process).
    """

    def __init__(self, out: Path):
        self.path = Path(out) / LOCK_NAME
        self._fd = None

    def acquire(self) -> str | None:
        """Take the lock; None on success (or unlockable), else who holds it."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno in (errno.EAGAIN, errno.EACCES):
                holder = os.pread(fd, 4096, 0).decode(errors="replace").strip()
                os.close(fd)
                return holder or "another process (it has not written its name yet)"
            if err.errno in _NO_LOCKS:
                os.close(fd)
                log.warning("%s: this file system has no record locks (%s); make sure no "
                            "other run writes in %s", self.path, err.strerror,
                            self.path.parent)
                return None
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, (f"host {socket.gethostname()} pid {os.getpid()} since "
                       f"{time.strftime('%Y-%m-%d %H:%M:%S')}: "
                       f"{' '.join(sys.argv)}\n").encode(), 0)
        self._fd = fd
        return None

    def release(self) -> None:
        """Drop the lock (the file stays, naming its last holder)."""
        if self._fd is not None:
            os.close(self._fd)  # (closing drops the process's record locks)
            self._fd = None


def lock_holder(out: Path) -> str | None:
    """Who holds the run lock of `out` now (None: nobody, or no directory yet)."""
    if not (Path(out) / LOCK_NAME).exists():
        return None
    lock = RunLock(out)
    holder = lock.acquire()
    lock.release()
    return holder


def hold(out: Path, comm) -> RunLock:
    """Take the run lock of `out` for all ranks of `comm` (collective; rank 0 holds it).

    Raises:
        RunDirInUse: on every rank, where another live process holds it.
    """
    lock = RunLock(out)
    holder = comm.bcast(lock.acquire() if comm.rank == 0 else None, root=0)
    if holder is not None:
        raise RunDirInUse(f"{out} is in use by {holder} (its lock {lock.path}); wait for "
                          "that run to end, or choose another directory")
    return lock
