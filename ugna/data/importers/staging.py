"""Staging: an import is built in ``DST.partial-<pid>`` and renamed to DST, or removed.

Nothing half-imported is ever visible at DST: the staging folder is renamed into place only once
every frame is written; any exception (KeyboardInterrupt included) removes it. ``--force`` swaps
an existing store out (rename away, rename the new one in, delete the old one). Leftovers of a
killed process (whose pid no longer runs on this machine) are cleaned up by the next import to
the same DST: a stale ``.partial-`` folder is deleted, a stale ``.old-`` one is put back if DST
is missing (the kill came between the two renames) and deleted otherwise.
"""
from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ugna.data.store import MANIFEST
from ugna.errors import DataError

PARTIAL = ".partial-"
OLD = ".old-"


def check_destination(dst: Path, force: bool) -> None:
    """Refuse an existing DST unless `force` and DST is a frame store (an empty folder is fine)."""
    if dst.parent.is_dir():
        remove_stale(dst)
    if not dst.exists() and not dst.is_symlink():
        return
    if dst.is_dir() and not dst.is_symlink() and not any(dst.iterdir()):
        return
    if not force:
        raise DataError(dst, "destination already exists; pass --force to replace it")
    if dst.is_symlink() or not (dst / MANIFEST).is_file():
        raise DataError(dst, "destination exists and is not a frame store; refusing to replace "
                             "it, even with --force")


@contextmanager
def staged(dst: Path, force: bool) -> Iterator[Path]:
    """Yield an empty staging folder beside `dst`; it becomes `dst` on success, else is removed."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f"{dst.name}{PARTIAL}{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
        check_destination(dst, force)  # again: DST may have appeared in the meantime
        _commit(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _commit(tmp: Path, dst: Path) -> None:
    if not dst.exists():
        os.rename(tmp, dst)
        return
    old = dst.with_name(f"{dst.name}{OLD}{os.getpid()}")
    os.rename(dst, old)
    try:
        os.rename(tmp, dst)
    except BaseException:
        os.rename(old, dst)
        raise
    shutil.rmtree(old, ignore_errors=True)


def remove_stale(dst: Path) -> None:
    """Clean up staging folders that killed imports to `dst` left behind."""
    for marker in (OLD, PARTIAL):
        for p in dst.parent.glob(f"{_glob_escape(dst.name)}{marker}*"):
            pid = p.name[len(dst.name) + len(marker):]
            if not pid.isdigit() or int(pid) == os.getpid() or _alive(int(pid)):
                continue
            if marker == OLD and not dst.exists():
                os.rename(p, dst)
            else:
                shutil.rmtree(p, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _glob_escape(name: str) -> str:
    return "".join(f"[{c}]" if c in "*?[]" else c for c in name)
