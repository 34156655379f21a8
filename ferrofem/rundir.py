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

#: The lock files this process holds (`lock_holder` must not probe them: see there).
_HELD: set[Path] = set()

#: errno values of a file system without file locks (the run goes on unlocked).
_NO_LOCKS = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL}


class RunDirInUse(RuntimeError):
    """Another live process runs in the directory (it holds `LOCK_NAME`)."""


class RunLock:
    """An exclusive lock (``flock(2)``) on `LOCK_NAME` in a run directory.

    Two processes writing the same checkpoint, steps.csv and states would corrupt both runs
    (a job submitted twice, a requeued job whose first instance still runs); the lock makes
    the second one stop before it writes anything. The kernel drops the lock when its
    process ends in any way, SIGKILL at a wall-time limit included; on NFS, where Linux
    maps flock to a POSIX lock of the NFS lock manager, a crashed node's lock lasts until
    the server reclaims it (NFSv4: its lease, about 90 s). The file stays and names its last
    holder (host, pid, start, command line), which the refusal quotes. On a file system
    without locks the run goes on unlocked, with a warning; a mount that keeps locks local
    to the node (NFS ``nolock`` or ``local_lock``, Lustre ``localflock``) protects against
    a second run on the same node only.

    On NFS a lock is POSIX's, per process, and closing any descriptor of the file in the
    holding process drops it; so this process's locks are kept in `_HELD`, `lock_holder`
    does not open a file of this process's, and a second run into it is refused.
    """

    def __init__(self, out: Path):
        self.path = Path(out) / LOCK_NAME
        self._fd = None

    def acquire(self) -> str | None:
        """Take the lock; None on success (or unlockable), else who holds it."""
        if self.path.resolve() in _HELD:  # a run inside a run of this process
            return f"this process (pid {os.getpid()})"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno in (errno.EAGAIN, errno.EACCES):
                holder = os.pread(fd, 4096, 0).decode(errors="replace").strip()
                os.close(fd)
                return holder or "another process (it has not written its name yet)"
            if err.errno in _NO_LOCKS:
                os.close(fd)
                log.warning("%s: this file system has no file locks (%s); make sure no "
                            "other run writes in %s", self.path, err.strerror,
                            self.path.parent)
                return None
            os.close(fd)
            raise
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, (f"host {socket.gethostname()} pid {os.getpid()} since "
                           f"{time.strftime('%Y-%m-%d %H:%M:%S')}: "
                           f"{' '.join(sys.argv)}\n").encode(), 0)
            os.fsync(fd)  # (read by processes on other nodes)
        except OSError:  # (a full disk: the lock is not kept, the caller raises)
            os.close(fd)
            raise
        self._fd = fd
        _HELD.add(self.path.resolve())
        return None

    def release(self) -> None:
        """Drop the lock (the file stays, naming its last holder)."""
        if self._fd is not None:
            os.close(self._fd)  # (closing drops the lock)
            self._fd = None
            _HELD.discard(self.path.resolve())


def lock_holder(out: Path) -> str | None:
    """Who holds the run lock of `out` now (None: nobody, no lock file, or unreadable).

    A probe that writes nothing: a shared lock tried on a read-only descriptor, which an
    exclusive holder refuses. In the process that holds the lock it answers without opening
    the file (closing a descriptor there would drop a POSIX lock on NFS: `RunLock`).
    """
    path = Path(out) / LOCK_NAME
    if not path.exists():
        return None
    if path.resolve() in _HELD:
        return f"this process (pid {os.getpid()})"
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None  # (the run's own checks name an unreadable directory)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return None
    except OSError as err:
        if err.errno in (errno.EAGAIN, errno.EACCES):
            return os.pread(fd, 4096, 0).decode(errors="replace").strip() or "another process"
        return None
    finally:
        os.close(fd)


def hold(out: Path, comm, resume: bool = False) -> RunLock:
    """Take the run lock of `out` for all ranks of `comm` (collective; rank 0 holds it).

    An error of rank 0 (a directory it cannot create, a full disk) is raised on every rank
    too, so that none waits for the others. With `resume` a missing directory is not made
    (there is nothing to continue, and the resume's own check says so).

    Raises:
        RunDirInUse: on every rank, where another live process holds it.
        OSError: on every rank, where rank 0 cannot make or write the lock file.
    """
    lock = RunLock(out)
    outcome = None
    if comm.rank == 0:
        try:
            outcome = ("held", None if resume and not Path(out).is_dir() else lock.acquire())
        except OSError as err:
            outcome = ("error", f"{lock.path}: {err}")
    kind, what = comm.bcast(outcome, root=0)
    if kind == "error":
        raise OSError(f"the run lock cannot be taken: {what}")
    if what is not None:
        raise RunDirInUse(f"{out} is in use by {what} (its lock {lock.path}); wait for "
                          "that run to end, or choose another directory")
    return lock
