"""One writer per directory: an exclusive `fcntl.flock` on ``DIR/.lock``.

Owns: `hold` / `acquire` (refuse at once, naming the holder's PID, when another process holds
the lock) and `try_acquire` (None instead of refusing). The OS releases a flock when its
process dies, so a SIGKILLed writer never blocks the next one and nothing needs cleaning up by
hand. The lock file holds the holder's PID (for the refusal message only); a clean release
removes it, and an acquirer checks after locking that the path still names the file it locked,
so a release racing with another acquire never gives two holders.

The lock is not re-entrant: a second acquire of a directory this process already holds is
refused like another process's (naming this PID), so code that locks twice shows. Frame stores
alone ask for a shared hold (``reentrant=True``): one store opened by two readers-and-writers
of one process (a render cache and the store inside it) is one writer, and `DirLock.first`
tells the outermost hold. Used by run and experiment directories, fitted renderer and UE
directories, and frame stores being written.
Does not own: what a directory holds.
"""
from __future__ import annotations

import errno
import fcntl
import os
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from ugna.errors import BusyError

LOCK_FILE = ".lock"

_held: dict[str, "_Hold"] = {}  # resolved directory -> this process's hold
_guard = threading.Lock()


class _Hold:
    def __init__(self, fd: int, path: Path, reentrant: bool):
        self.fd, self.path, self.count, self.reentrant = fd, path, 0, reentrant


class DirLock:
    """This process's hold on one directory's lock; `release` once (or use it as a context)."""

    def __init__(self, key: str, first: bool):
        self._key, self.first, self._released = key, first, False

    @property
    def directory(self) -> Path:
        return Path(self._key)

    def release(self) -> None:
        if self._released:
            return
        self._released = True
        with _guard:
            hold = _held[self._key]
            hold.count -= 1
            if hold.count == 0:
                del _held[self._key]
                hold.path.unlink(missing_ok=True)  # still locked: nobody can take it meanwhile
                os.close(hold.fd)

    def __enter__(self) -> "DirLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def try_acquire(directory: str | Path, reentrant: bool = False) -> DirLock | None:
    """The lock of `directory` (which must exist), or None if another process holds it or the
    lock file cannot be made (a read-only dataset)."""
    try:
        return _acquire(Path(directory), reentrant)
    except BusyError:
        return None
    except OSError:
        return None


def acquire(directory: str | Path, what: str = "directory", create: bool = False,
            reentrant: bool = False) -> DirLock:
    """Lock `directory` (made first when `create`); `BusyError` at once if another process -
    or, unless `reentrant`, this one - holds it, naming the directory and the holder's PID."""
    directory = Path(directory)
    if create:
        directory.mkdir(parents=True, exist_ok=True)
    try:
        return _acquire(directory, reentrant)
    except BusyError as e:
        raise BusyError(directory, e.pid, what) from None


def wait_acquire(directory: str | Path, what: str = "directory", create: bool = False,
                 poll_s: float = 0.5, timeout_s: float = 3600.0,
                 reentrant: bool = False) -> DirLock:
    """`acquire`, waiting while another process holds the lock (for shared caches that
    concurrent runs fill: the second waits and then finds the first one's work); `BusyError`
    after `timeout_s`."""
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return acquire(directory, what, create, reentrant)
        except BusyError:
            if time.monotonic() > deadline:
                raise
            time.sleep(poll_s)


@contextmanager
def hold(directory: str | Path, what: str = "directory", create: bool = False) -> Iterator[DirLock]:
    """`acquire` for the block."""
    lock = acquire(directory, what, create)
    try:
        yield lock
    finally:
        lock.release()


def _acquire(directory: Path, reentrant: bool = False) -> DirLock:
    key = str(directory.resolve())
    with _guard:
        if key in _held:
            if not (reentrant and _held[key].reentrant):
                raise BusyError(directory, os.getpid())
            _held[key].count += 1
            return DirLock(key, first=False)
        path = Path(key) / LOCK_FILE
        for _ in range(10):  # a holder releasing meanwhile removes the file it locked: retry
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                pid = _read_pid(fd)
                os.close(fd)
                if e.errno in (errno.EWOULDBLOCK, errno.EACCES):
                    raise BusyError(directory, pid) from None
                raise
            if _same_file(fd, path):
                break
            os.close(fd)
        else:
            raise BusyError(directory, None)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        hold = _held[key] = _Hold(fd, path, reentrant)
        hold.count = 1
        return DirLock(key, first=True)


def _same_file(fd: int, path: Path) -> bool:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return False
    own = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (own.st_dev, own.st_ino)


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode().strip()
        return int(text) if text.isdigit() else None
    except (OSError, ValueError):
        return None

