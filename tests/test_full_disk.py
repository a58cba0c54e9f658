"""A full file system ends in one line naming the file, with nothing half-written left: the
operating system's "no space left on device" is planted where it surfaces (the flush to disk,
`os.fsync`), since a test cannot fill a real disk on every machine."""
import errno
import os

import numpy as np
import pytest

from ugna.errors import UgnaError



def no_space(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


@pytest.mark.fast
def test_an_atomic_write_on_a_full_disk_is_one_error_naming_the_file(tmp_path, monkeypatch):
    from ugna.data.imageio import atomic_write_bytes

    target = tmp_path / "out" / "frame.png"
    monkeypatch.setattr(os, "fsync", no_space)
    with pytest.raises(UgnaError, match=r"frame\.png: no space left on the device") as e:
        atomic_write_bytes(target, b"x" * 1000)
    assert "\n" not in str(e.value)
    assert list((tmp_path / "out").iterdir()) == []  # neither the file nor its temporary


@pytest.mark.fast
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


@pytest.mark.fast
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


@pytest.mark.fast
def test_full_disks_are_told_from_other_failures():
    import sqlite3

    from ugna.cli import _disk_full

    assert _disk_full(OSError(errno.ENOSPC, "No space left on device"))
    assert _disk_full(OSError(errno.EDQUOT, "Disk quota exceeded"))
    assert _disk_full(sqlite3.OperationalError("database or disk is full"))
    assert not _disk_full(OSError(errno.EACCES, "Permission denied"))
    assert not _disk_full(sqlite3.OperationalError("no such table: frames"))
    assert not _disk_full(RuntimeError("disk is full"))


@pytest.mark.fast
def test_a_frame_store_add_on_a_full_disk_commits_nothing_and_leaves_no_orphans(tmp_path,
                                                                                 monkeypatch):
    """The views store and the render cache are frame stores: a full disk while their images
    are written is one error naming the image; no row names a missing image, and the images
    written before it are swept when the store is next opened to write."""
    from ugna.cameras import Camera, intrinsics_matrix, look_at
    from ugna.data import Frame, FrameStore
    from ugna.data.frame import Provenance

    cam = Camera(look_at((0, 0, 1.5), (0, 10, 1.5)), intrinsics_matrix(40, 40, 15.5, 11.5), 32, 24)
    img = np.full((24, 32, 3), 128, np.uint8)
    frames = [Frame(name=f"v{i}", camera=cam, scene="s", session="a", split="train",
                    role="database", synthetic=True, provenance=Provenance("oracle", 1))
              for i in range(3)]
    store = FrameStore.create(tmp_path / "views", {"pos_dist": 1.0})
    store.add([(frames[0], img)])
    calls = {"n": 0}

    def second_fills_the_disk(fd):
        calls["n"] += 1
        if calls["n"] >= 2:
            no_space()

    monkeypatch.setattr(os, "fsync", second_fills_the_disk)
    with pytest.raises(UgnaError, match=r"\.png: no space left on the device"):
        store.add([(f, img) for f in frames[1:]])
    monkeypatch.undo()
    store.close()
    with FrameStore.open(tmp_path / "views") as again:
        assert [f.name for f in again.frames()] == ["v0"]
        assert again.remove_orphans() == 0  # opening as the writer swept the staged image
        files = sorted(p.name for p in (tmp_path / "views").rglob("*.png"))
        assert len(files) == 1


@pytest.mark.fast
def test_a_renderer_fit_saved_on_a_full_disk_is_not_a_fit_and_refits(tiny_world, tmp_path,
                                                                      monkeypatch):
    """`renderer.json` is written last: a fit whose saving hits a full disk is one error, the
    directory is not taken for a fitted renderer, and the next run fits again."""
    from ugna.data.store import FrameStore
    from ugna.render import fit_or_load, fitted_info

    out = tmp_path / "oracle"
    with FrameStore.open(tiny_world) as store:
        monkeypatch.setattr(os, "fsync", no_space)
        with pytest.raises(UgnaError, match="no space left on the device"):
            fit_or_load("oracle", store, out, "tiny", progress=False)
        monkeypatch.undo()
        assert fitted_info(out) is None
        renderer, _ = fit_or_load("oracle", store, out, "tiny", progress=False)
    assert fitted_info(out)["renderer"] == "oracle"


def test_a_run_that_fills_the_disk_stops_in_one_line_and_resumes_to_the_same_numbers(
        tiny_world, tmp_path, monkeypatch, capsys):
    """`ugna train` whose epoch-1 checkpoint hits a full disk: one line, exit 2; once there is
    space, `--resume` ends with the records of a run that never stopped."""
    import json

    import ugna.run.loop as loop
    from ugna.cli import main

    args = ["train", "--paradigm", "regular", "--size", "tiny", "--data", str(tiny_world),
            "--epochs", "3", "--set", "train.patience=10", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "reference")]) == 0
    real_write = loop.write_metrics

    def write_then_fill(run_dir, history):
        real_write(run_dir, history)
        if len(history) == 2:  # epoch 1's metrics are written; its checkpoint will not be
            monkeypatch.setattr(os, "fsync", no_space)

    monkeypatch.setattr(loop, "write_metrics", write_then_fill)
    capsys.readouterr()
    run = tmp_path / "full"
    assert main([*args, "--out", str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "last.pt: no space left on the device" in err, err
    monkeypatch.undo()
    assert main(["train", "--resume", str(run), "--quiet"]) == 0

    def records(d):
        return [{k: v for k, v in json.loads(line).items() if k != "time_s"}
                for line in (d / "metrics.jsonl").read_text().splitlines()]
    assert records(run) == records(tmp_path / "reference")
