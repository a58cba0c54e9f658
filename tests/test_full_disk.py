"""A full file system ends in one line naming the file, with nothing half-written left: the
operating system's "no space left on device" is planted where it surfaces (the flush to disk,
`os.fsync`), since a test cannot fill a real disk on every machine."""
import errno
import os

import numpy as np
import pytest

from ugna.errors import UgnaError

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run


def no_space(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_an_atomic_write_on_a_full_disk_is_one_error_naming_the_file(tmp_path, monkeypatch):
    from ugna.data.imageio import atomic_write_bytes

    target = tmp_path / "out" / "frame.png"
    monkeypatch.setattr(os, "fsync", no_space)
    with pytest.raises(UgnaError, match=r"frame\.png: no space left on the device") as e:
        atomic_write_bytes(target, b"x" * 1000)
    assert "\n" not in str(e.value)
    assert list((tmp_path / "out").iterdir()) == []  # neither the file nor its temporary


def test_a_checkpoint_on_a_full_disk_is_one_error_and_the_old_one_stays(tmp_path, monkeypatch):
    import torch

    from ugna.vpr.checkpoint import atomic_save

    path = tmp_path / "last.pt"
    atomic_save({"epoch": 1, "w": torch.zeros(3)}, path)
    monkeypatch.setattr(os, "fsync", no_space)
    with pytest.raises(UgnaError, match=r"last\.pt: no space left on the device"):
        atomic_save({"epoch": 2, "w": torch.ones(3)}, path)
    monkeypatch.undo()
    kept = torch.load(path, weights_only=True)
    assert kept["epoch"] == 1 and np.array_equal(kept["w"].numpy(), np.zeros(3))
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]


def test_the_cli_says_a_full_disk_in_one_line_and_removes_the_partial_store(tmp_path,
                                                                            monkeypatch, capsys):
    from ugna.cli import main

    out = tmp_path / "world"
    monkeypatch.setattr(os, "fsync", no_space)
    code = main(["data", "synth", str(out), "--preset", "tiny", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert err.startswith("ugna: error: ") and "no space left on the device" in err
    assert not out.exists()


def test_full_disks_are_told_from_other_failures():
    import sqlite3

    from ugna.cli import _disk_full

    assert _disk_full(OSError(errno.ENOSPC, "No space left on device"))
    assert _disk_full(OSError(errno.EDQUOT, "Disk quota exceeded"))
    assert _disk_full(sqlite3.OperationalError("database or disk is full"))
    assert not _disk_full(OSError(errno.EACCES, "Permission denied"))
    assert not _disk_full(sqlite3.OperationalError("no such table: frames"))
    assert not _disk_full(RuntimeError("disk is full"))
