"""One writer per directory: run, experiment, renderer and UE directories and frame stores.

A second writer is refused at once with one line naming the directory and the holder's PID;
the OS drops a SIGKILLed holder's lock, so a killed run resumes with no clean-up; opening a
store never deletes the files another process is staging in it."""
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from _killing import running_until_killed

from ugna.cameras import Camera, intrinsics_matrix
from ugna.data import Frame, FrameStore
from ugna.data.locking import LOCK_FILE, acquire, hold, try_acquire
from ugna.errors import BusyError
from _cli import cli

REPO = Path(__file__).resolve().parents[1]

HOLD = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from ugna.data.locking import hold
    with hold(sys.argv[1], create=True):
        Path(sys.argv[2]).write_text("held")
        time.sleep(600)
""")

STALLED_CLI = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import ugna.run.loop as loop

    def stalled(ctx, hooks, state):  # set up, config saved, lock held: it never trains
        Path(sys.argv[1]).write_text("running")
        time.sleep(600)

    loop.train_loop = stalled
    from ugna.cli import main
    sys.exit(main(sys.argv[2:]))
""")


def refusal(what: str, path: Path, pid: int) -> str:
    return (f"ugna: error: {what} {path} is in use by another process (PID {pid}); wait for it "
            "to finish or stop it\n")


def held(directory: Path, tmp_path: Path):
    """Another process holding `directory`'s lock (until the block ends: then SIGKILLed)."""
    marker = tmp_path / f"held-{directory.name}"
    return running_until_killed(HOLD, [directory, marker], marker, REPO, what="holding the lock")


def tiny_args(world) -> list:
    return ["train", "--paradigm", "regular", "--size", "tiny", "--data", world, "--epochs", "1",
            "--quiet"]


# -- the lock ------------------------------------------------------------------------------------
@pytest.mark.fast
def test_a_held_lock_refuses_at_once_and_a_killed_holder_releases_it(tmp_path):
    d = tmp_path / "dir"
    with held(d, tmp_path) as holder:
        with pytest.raises(BusyError) as info:
            acquire(d, "run directory")
        assert info.value.pid == holder.pid
        assert str(info.value) == refusal("run directory", d, holder.pid)[len("ugna: error: "):-1]
        assert try_acquire(d) is None
    with hold(d) as lock:  # SIGKILLed: the OS released it, nothing to clean up
        assert lock.first and (d / LOCK_FILE).read_text().strip().isdigit()
    assert not (d / LOCK_FILE).exists()  # a clean release leaves the directory as it was


@pytest.mark.fast
def test_a_second_hold_in_the_same_process_is_refused_unless_shared(tmp_path):
    """Locking a directory twice in one process is a bug that shows (refused, naming this
    PID); frame stores ask for a shared hold and get one, the outermost marked `first`."""
    with hold(tmp_path):
        with pytest.raises(BusyError, match=f"this process \\(PID {os.getpid()}\\) already"):
            acquire(tmp_path, "run directory")
    with acquire(tmp_path, reentrant=True) as outer, acquire(tmp_path, reentrant=True) as inner:
        assert outer.first and not inner.first
    with hold(tmp_path) as again:
        assert again.first


# -- run directories -------------------------------------------------------------------------------
def test_two_concurrent_trains_into_one_folder_exactly_one_runs(tiny_world, tmp_path):
    run = tmp_path / "run"
    procs = [subprocess.Popen([sys.executable, "-m", "ugna.cli", *map(str, tiny_args(tiny_world)),
                               "--out", str(run), "--seed", str(seed)], cwd=REPO, text=True,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
             for seed in (1, 2)]
    results = [(p.wait(120), p.stderr.read()) for p in procs]
    assert sorted(rc for rc, _ in results) == [0, 2], results
    (winner, _), = [(i, err) for i, (rc, err) in enumerate(results) if rc == 0]
    (loser_err,) = [err for rc, err in results if rc == 2]
    assert loser_err.count("\n") == 1 and loser_err.startswith("ugna: error: run directory")
    assert "in use by another process (PID" in loser_err or "not empty" in loser_err
    assert f"seed: {winner + 1}\n" in (run / "config.yaml").read_text()  # the winner's alone
    assert (run / "eval-test.json").is_file() and not (run / LOCK_FILE).exists()


def test_a_running_run_refuses_train_and_resume_and_a_killed_one_resumes(tiny_world, tmp_path,
                                                                         capsys):
    run, args = tmp_path / "run", tiny_args(tiny_world)
    marker = tmp_path / "first"
    with running_until_killed(STALLED_CLI, [marker, *args, "--out", run], marker, REPO) as first:
        assert cli([*args, "--out", run, "--seed", 5], capsys) == (
            2, refusal("run directory", run, first.pid))
        assert cli(["train", "--resume", run, "--quiet"], capsys) == (
            2, refusal("run directory", run, first.pid))
    marker = tmp_path / "second"  # the SIGKILLed run resumes; a second resume beside it cannot
    with running_until_killed(STALLED_CLI, [marker, "train", "--resume", run, "--quiet"], marker,
                              REPO) as second:
        assert cli(["train", "--resume", run, "--quiet"], capsys) == (
            2, refusal("run directory", run, second.pid))
    assert cli(["train", "--resume", run, "--quiet"], capsys)[0] == 0
    assert (run / "eval-test.json").is_file() and "seed: 0\n" in (run / "config.yaml").read_text()


# -- experiment, renderer and UE directories ---------------------------------------------------------
@pytest.mark.fast
def test_a_held_experiment_directory_is_refused(tiny_world, tmp_path, capsys):
    spec = tmp_path / "spec.yaml"
    spec.write_text("size: tiny\nbase: {train: {epochs: 1}}\nrows: [{label: a, paradigm: regular}]\n")
    out = tmp_path / "exp"
    with held(out, tmp_path) as holder:
        assert cli(["experiment", spec, "--out", out, "--data", tiny_world, "--quiet"], capsys) == (
            2, refusal("experiment directory", out, holder.pid))
    assert not (out / "a").exists()


@pytest.mark.fast
def test_a_held_renderer_directory_is_refused(tiny_world, tmp_path, capsys):
    out = tmp_path / "oracle"
    with held(out, tmp_path) as holder:
        assert cli(["fit", out, "--renderer", "oracle", "--preset", "tiny", "--data", tiny_world,
                    "--quiet"], capsys) == (2, refusal("renderer directory", out, holder.pid))
    assert {p.name for p in out.iterdir()} <= {LOCK_FILE}  # a killed holder's stale lock file


def test_a_held_ue_directory_is_refused(finished_run, tmp_path, capsys):
    out = tmp_path / "ue"
    with held(out, tmp_path) as holder:
        assert cli(["ue", "train", finished_run, "--out", out, "--quiet"], capsys) == (
            2, refusal("UE directory", out, holder.pid))
    assert {p.name for p in out.iterdir()} <= {LOCK_FILE}  # a killed holder's stale lock file


# -- frame stores ---------------------------------------------------------------------------------
STAGING_WRITER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import numpy as np
    from ugna.cameras import Camera, intrinsics_matrix
    from ugna.data import Frame, FrameStore
    from ugna.data.imageio import atomic_write_bytes, encode_png

    root = Path(sys.argv[1])
    store = FrameStore.open(root)
    image = np.zeros((48, 64, 3), np.uint8)
    store.add([(Frame("committed", Camera(np.eye(4), intrinsics_matrix(40, 40, 31.5, 23.5), 64, 48)),
                image)])
    atomic_write_bytes(root / "images" / "staged.png", encode_png(image))  # its row comes next
    (root / "images" / ".tmp-half").write_bytes(b"half")
    Path(sys.argv[2]).write_text("staged")
    time.sleep(600)
""")


@pytest.mark.fast
def test_opening_a_store_keeps_a_live_writers_staged_files(tmp_path):
    """E.g. the training-pose render cache beside a fitted renderer, shared by runs."""
    root, marker = tmp_path / "cache", tmp_path / "staged"
    FrameStore.create(root, {"format": "test"}).close()
    staged = [root / "images" / "staged.png", root / "images" / ".tmp-half"]
    frame = (Frame("mine", Camera(np.eye(4), intrinsics_matrix(40, 40, 31.5, 23.5), 64, 48)),
             np.zeros((48, 64, 3), np.uint8))
    with running_until_killed(STAGING_WRITER, [root, marker], marker, REPO) as writer:
        with FrameStore.open(root) as store:
            assert all(p.is_file() for p in staged) and len(store) == 1
            with pytest.raises(BusyError, match=rf"^frame store {root} is in use by another "
                                                rf"process \(PID {writer.pid}\)"):
                store.add([frame])
            with pytest.raises(BusyError):
                store.remove_orphans()
        assert all(p.is_file() for p in staged)
    with FrameStore.open(root) as store:  # the writer died: its leftovers are orphans now
        assert not any(p.exists() for p in staged)
        store.add([frame])
        assert [f.name for f in store.frames()] == ["committed", "mine"]
