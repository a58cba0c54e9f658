"""Errors users see. Each names the file (and line or frame) and what is wrong with it."""
from __future__ import annotations

from pathlib import Path


class UgnaError(Exception):
    """Base of every error this package raises on purpose; the CLI prints it as one line."""


class DataError(UgnaError):
    """Bad input data: `path` is the offending file, `where` a line number or frame name."""

    def __init__(self, path: str | Path | None, message: str, where: str | int | None = None):
        self.path = None if path is None else str(path)
        self.where = where
        self.message = message
        loc = self.path or "<input>"
        if isinstance(where, int):
            loc += f":{where}"
        elif where is not None:
            loc += f" [{where}]"
        super().__init__(f"{loc}: {message}")


class BusyError(UgnaError):
    """Another process holds the lock of directory `path` (`pid`: its PID, None if unknown)."""

    def __init__(self, path: str | Path, pid: int | None, what: str = "directory"):
        self.path, self.pid, self.what = str(path), pid, what
        import os

        who = ("this process (PID %d) already" % pid if pid == os.getpid() else
               f"another process (PID {pid})" if pid else "another process")
        super().__init__(f"{what} {path} is in use by {who}; wait for it to finish or stop it")
