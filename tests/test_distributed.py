"""Distributed training (issue 18): `ugna train --nproc 2` on the CPU (gloo) writes the run a
1-process run writes, with numbers that match it within a stated tolerance, and a 2-process
run killed mid-run resumes and finishes.

Tolerance, and why: before any optimiser step the two runs are the same network, and the ranks
share embedding in whole batches, so epoch 0 (validation) and epoch 1's mining (triplets,
failing queries) are *equal*. The 2-process step is the 1-process step (the global-batch rule
of `ugna.vpr.epoch`) except that BatchNorm normalises each rank's half of the batch with that
half's statistics; that moves epoch 1's loss by a few per cent (seen: 5-9 %) - allowed: 20 %.
After that the runs diverge like two seeds of one run, so validation Recall@1 may differ by
about one query of the tiny world's 14 validation queries (7.1 points) - allowed: 15 points.
"""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from ugna.cli import main
from ugna.distributed import World, rank_threads

REPO = Path(__file__).resolve().parents[1]


def records(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def layout(run_dir: Path) -> set[str]:
    """Every path of a run directory except the views' image files (their names carry ids)."""
    return {str(p.relative_to(run_dir)) for p in run_dir.rglob("*")
            if "synthetic" not in p.relative_to(run_dir).parts}


def train_args(world: Path, out: Path, renderer_dir: Path, *extra: str) -> list[str]:
    return ["train", "--paradigm", "ugna", "--renderer", "oracle", "--renderer-dir",
            str(renderer_dir), "--backbone", "mixvpr", "--size", "tiny", "--data", str(world),
            "--out", str(out), "--epochs", "2", "--quiet", *extra]


@pytest.fixture(scope="module")
def runs(tiny_world, tmp_path_factory) -> tuple[Path, Path]:
    """The ugna paradigm (oracle renders, UE network, views store) with 1 and with 2 processes."""
    root = tmp_path_factory.mktemp("ddp")
    one, two = root / "one", root / "two"
    assert main(train_args(tiny_world, one, root / "oracle")) == 0
    assert main(train_args(tiny_world, two, root / "oracle", "--nproc", "2")) == 0
    return one, two


def test_two_processes_write_one_run_directory_like_one_process(runs):
    one, two = runs
    assert layout(two) == layout(one)
    assert [r["epoch"] for r in records(two)] == [0, 1, 2]  # one record per epoch, one writer
    assert {p.name for p in (two / "checkpoints").iterdir()} == {"best.pt", "last.pt"}
    n_views = [sum(1 for _ in (run / "views" / "synthetic").rglob("*.*")) for run in runs]
    assert n_views[0] == n_views[1] > 0  # the same budget of views, rendered in halves
    assert json.loads((two / "run-info.json").read_text())["world_size"] == 2
    assert json.loads((one / "run-info.json").read_text())["world_size"] == 1
    assert "processes: 2" in (two / "report.md").read_text()


def test_two_processes_match_one_within_the_stated_tolerance(runs):
    a, b = (records(r) for r in runs)
    drop = ("time_s", "render_s")
    assert {k: v for k, v in a[0].items() if k not in drop} == \
        {k: v for k, v in b[0].items() if k not in drop}  # same network, shared embedding
    for key in ("triplets", "active_queries", "queries", "database", "failing_queries"):
        assert a[1][key] == b[1][key], key  # mined from the same epoch-0 network
    assert b[1]["loss"] == pytest.approx(a[1]["loss"], rel=0.2)
    for ra, rb in zip(a, b):
        assert abs(ra["val_recall@1"] - rb["val_recall@1"]) <= 15.0
        assert ra.get("views_added") == rb.get("views_added")
    test_a, test_b = (json.loads((r / "eval-test.json").read_text()) for r in runs)
    assert abs(test_a["groups"]["all"]["recall"]["1"]
               - test_b["groups"]["all"]["recall"]["1"]) <= 15.0


PROBE = textwrap.dedent("""
    import hashlib, os, sys
    from pathlib import Path
    import ugna.synthesis.paradigms as P

    class Probe(P.Regular):  # every rank writes a digest of its parameters after each epoch
        def after_epoch(self, ctx, epoch, record):
            super().after_epoch(ctx, epoch, record)
            blob = b"".join(p.detach().cpu().numpy().tobytes() for p in ctx.model.parameters())
            Path(os.environ["PROBE_DIR"], f"rank{ctx.world.rank}-epoch{epoch}").write_text(
                hashlib.sha256(blob).hexdigest())

    P.PARADIGMS["regular"] = Probe  # the spawned ranks run this module again: patched there too

    if __name__ == "__main__":
        from ugna.cli import main
        sys.exit(main(sys.argv[1:]))
""")


def test_every_rank_holds_the_same_parameters_after_every_epoch(tiny_world, tmp_path):
    """DistributedDataParallel averages the gradient over the ranks, so after each epoch both
    ranks hold bit-identical parameters (each rank trained on its own half of every batch: one
    that skipped the average would drift away from rank 0)."""
    probe, digests = tmp_path / "probe.py", tmp_path / "digests"
    probe.write_text(PROBE)
    digests.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE")}
    done = subprocess.run(
        [sys.executable, str(probe), "train", "--paradigm", "regular", "--backbone", "mixvpr",
         "--size", "tiny", "--data", str(tiny_world), "--out", str(tmp_path / "run"),
         "--epochs", "2", "--quiet", "--nproc", "2"],
        cwd=REPO, env={**env, "PROBE_DIR": str(digests)}, capture_output=True, text=True,
        timeout=900)
    assert done.returncode == 0, done.stderr
    for epoch in (1, 2):
        a, b = ((digests / f"rank{r}-epoch{epoch}").read_text() for r in (0, 1))
        assert a == b, f"epoch {epoch}: the ranks' parameters differ"
    assert (digests / "rank0-epoch1").read_text() != (digests / "rank0-epoch2").read_text()


def _gone(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


def test_killed_two_process_run_resumes_to_the_uninterrupted_numbers(tiny_world, tmp_path):
    """A 2-process run killed after epoch 2 (launcher and both ranks at once) resumes with its
    recorded world size and ends with the records and test recall of the same 2-process run
    left alone: the checkpoint carries the optimiser, scheduler, RNGs and stopping state."""
    run, reference = tmp_path / "killed", tmp_path / "reference"
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE")}
    common = ["--paradigm", "regular", "--backbone", "mixvpr", "--size", "tiny", "--data",
              str(tiny_world), "--epochs", "4", "--set", "train.patience=10", "--quiet"]
    args = [sys.executable, "-m", "ugna", "train", *common, "--out", str(run)]
    left_alone = subprocess.run([sys.executable, "-m", "ugna", "train", *common, "--out",
                                 str(reference), "--nproc", "2"], cwd=REPO, env=env,
                                capture_output=True, text=True, timeout=900)
    assert left_alone.returncode == 0, left_alone.stderr
    proc = subprocess.Popen([*args, "--nproc", "2"], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    deadline = time.monotonic() + 900  # an epoch takes ~10-30 s; only a hang gets this far
    # past epoch 2's record: epoch 1's checkpoint is on disk, its generators already drawn from
    while not ((run / "metrics.jsonl").is_file() and len(records(run)) >= 3):
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline, "the 2-process run did not finish epoch 2 in 15 min"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the launcher and both ranks, at once
    proc.wait(30)
    while not _gone(proc.pid):
        time.sleep(0.05)
    done = len(records(run))
    assert done < 5 and not (run / "eval-test.json").exists()

    resumed = subprocess.run([sys.executable, "-m", "ugna", "train", "--resume", str(run),
                              "--quiet"], cwd=REPO, env=env, capture_output=True, text=True,
                             timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert [r["epoch"] for r in records(run)] == list(range(5))
    drop = ("time_s", "render_s")
    assert [{k: v for k, v in r.items() if k not in drop} for r in records(run)] == \
        [{k: v for k, v in r.items() if k not in drop} for r in records(reference)]
    test_run, test_ref = (json.loads((r / "eval-test.json").read_text()) for r in (run, reference))
    assert test_run["epochs_run"] == 4
    assert test_run["groups"]["all"]["recall"] == test_ref["groups"]["all"]["recall"]
    info = json.loads((run / "run-info.json").read_text())
    assert info["world_sizes"] == [2, 2]  # resumed with the world size it last ran with


def test_nproc_under_torchrun_is_refused(monkeypatch, capsys, tmp_path):
    for key, value in {"RANK": "0", "WORLD_SIZE": "2", "LOCAL_RANK": "0"}.items():
        monkeypatch.setenv(key, value)
    assert main(["train", "--out", str(tmp_path / "x"), "--nproc", "2"]) == 2
    assert "torchrun starts the processes; drop --nproc" in capsys.readouterr().err


def test_world_from_torchrun_environment(monkeypatch):
    for key, value in {"RANK": "3", "WORLD_SIZE": "4", "LOCAL_RANK": "1",
                       "LOCAL_WORLD_SIZE": "2"}.items():
        monkeypatch.setenv(key, value)
    world = World.from_env()
    assert (world.rank, world.size, world.local_rank, world.local_size) == (3, 4, 1, 2)
    assert not world.is_main and world.distributed
    assert rank_threads(world, 0, cpu_count=16) == 8  # cores / processes on this machine
    assert rank_threads(world, 3, cpu_count=16) == 3  # train.rank_threads says otherwise


def test_blocks_cover_the_items_in_order_in_whole_units():
    for n, unit, size in [(10, 1, 2), (7, 3, 2), (33, 8, 3), (1, 8, 2), (0, 4, 2)]:
        blocks = [World(r, size).block(n, unit) for r in range(size)]
        assert blocks[0][0] == 0 and blocks[-1][1] == n
        assert all(a[1] == b[0] for a, b in zip(blocks, blocks[1:]))
        assert all(lo % unit == 0 or lo == n for lo, _ in blocks)  # cut at whole batches
