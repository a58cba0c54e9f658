"""Frame store: add/query, provenance, path safety, and crash safety under a kill mid-write."""
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from ugna.cameras import Camera, intrinsics_matrix, look_at
from ugna.data import Frame, FrameStore, Provenance
from ugna.data.store import MANIFEST
from ugna.errors import DataError

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run

K = intrinsics_matrix(40, 40, 31.5, 23.5)


def cam(x=0.0):
    return Camera(look_at([x, 0, 0], [x + 1, 0, 0]), K, 64, 48)


def img(v):
    return np.full((48, 64, 3), v, np.uint8)


@pytest.fixture
def store(tmp_path):
    with FrameStore.create(tmp_path / "ds", {"format": "test", "pos_dist": 5.0}) as s:
        yield s


def test_add_and_query_by_split_role_session_synthetic(store):
    store.add([(Frame("a.png", cam(0), session="s1"), img(10)),
               (Frame("b.png", cam(1), session="s2", role="query"), img(20)),
               (Frame("c.png", cam(2), split="test", role="query"), img(30))])
    prov = Provenance("oracle", epoch=3, source_id=2, uncertainty=0.7)
    (syn,) = store.add([(Frame("r0", cam(3), synthetic=True, provenance=prov), img(40))])
    assert len(store) == 4
    assert [f.name for f in store.frames(split="train")] == ["a.png", "b.png", "r0"]
    assert [f.name for f in store.frames(role="query")] == ["b.png", "c.png"]
    assert [f.name for f in store.frames(session="s2")] == ["b.png"]
    assert [f.name for f in store.frames(synthetic=True)] == ["r0"]
    got = store.get(syn.id)
    assert got.provenance == prov and got.path.startswith("synthetic/")
    assert store.image(got)[0, 0, 0] == 40
    assert np.array_equal(store.frames(split="test")[0].camera.c2w, cam(2).c2w)


def test_reopen_keeps_everything(tmp_path, store):
    store.add([(Frame("a.png", cam(0)), img(1))])
    store.close()
    with FrameStore.open(tmp_path / "ds") as s:
        assert s.meta["pos_dist"] == 5.0 and len(s) == 1


def test_remove_deletes_rows_and_files(store):
    added = store.add([(Frame(f"f{i}", cam(i)), img(i)) for i in range(3)])
    path = store.image_path(added[1])
    assert store.remove([added[1]]) == 1
    assert not path.exists() and [f.name for f in store.frames()] == ["f0", "f2"]


def test_duplicate_name_is_rejected_and_nothing_added(store):
    store.add([(Frame("a.png", cam(0)), img(1))])
    with pytest.raises(DataError, match="duplicate"):
        store.add([(Frame("x.png", cam(1)), img(2)), (Frame("a.png", cam(2)), img(3))],
                  subdir="other")
    assert [f.name for f in store.frames()] == ["a.png"]


@pytest.mark.parametrize("name", ["../evil.png", "/etc/passwd", "a/../../b.png"])
def test_paths_outside_the_root_are_refused(store, name):
    with pytest.raises(DataError, match="escapes the dataset root"):
        store.add([(Frame(name, cam(0)), img(1))])


def test_image_size_must_match_camera(store):
    with pytest.raises(DataError, match="64x48"):
        store.add([(Frame("a.png", cam(0)), np.zeros((10, 10, 3), np.uint8))])


def test_open_rejects_a_non_store_and_a_corrupt_manifest(tmp_path):
    with pytest.raises(DataError, match="not a frame store"):
        FrameStore.open(tmp_path)
    (tmp_path / MANIFEST).write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(DataError, match="manifest.sqlite"):
        FrameStore.open(tmp_path)


WRITER = textwrap.dedent("""
    import sys, numpy as np
    from ugna.cameras import Camera, intrinsics_matrix
    from ugna.data import Frame, FrameStore
    s = FrameStore.open(sys.argv[1])
    cam = Camera(np.eye(4), intrinsics_matrix(200, 200, 255.5, 255.5), 512, 512)
    rng = np.random.default_rng(0)
    for b in range(10_000):
        s.add([(Frame(f"b{b}-{i}", cam), rng.integers(0, 255, (512, 512, 3), dtype=np.uint8))
               for i in range(4)])
        print(b, flush=True)
""")


def test_kill_mid_write_leaves_no_partial_frame(tmp_path):
    root = tmp_path / "ds"
    FrameStore.create(root, {"format": "test"}).close()
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(root)], stdout=subprocess.PIPE,
                            text=True)
    for _ in range(3):  # let a few batches commit, then kill it in the middle of the next one
        proc.stdout.readline()
    time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    conn = sqlite3.connect(root / MANIFEST)
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    conn.close()
    with FrameStore.open(root) as s:
        frames = s.frames()
        assert len(frames) >= 12 and len(frames) % 4 == 0  # whole batches only
        for f in frames:
            assert s.image(f).shape == (512, 512, 3)  # every visible frame decodes completely
        on_disk = {p.relative_to(root).as_posix() for p in (root / "images").rglob("*") if p.is_file()}
        assert on_disk == {f.path for f in frames}  # orphans and temp files were cleaned
        assert not any(p.name.startswith(".tmp-") for p in root.rglob("*"))
        s.add([(Frame("after", frames[0].camera), np.zeros((512, 512, 3), np.uint8))])
        assert len(s) == len(frames) + 1


def test_rejected_batch_never_overwrites_an_existing_image(store):
    (a,) = store.add([(Frame("a.png", cam(0)), img(7))])
    with pytest.raises(DataError, match="duplicate frame path"):
        store.add([(Frame("other", cam(1), path=a.path), img(99))])
    assert store.image(store.get(a.id))[0, 0, 0] == 7


def test_atomic_writes_get_the_permissions_a_plain_write_would(tmp_path):
    """Stores, reports and checkpoints are shared between users: not the temp file's 0600."""
    from ugna.data.imageio import atomic_write_bytes

    (tmp_path / "plain").write_bytes(b"x")
    atomic_write_bytes(tmp_path / "atomic", b"x")
    assert (tmp_path / "atomic").stat().st_mode & 0o777 == (tmp_path / "plain").stat().st_mode & 0o777
    assert sorted(p.name for p in tmp_path.iterdir()) == ["atomic", "plain"]  # no temp file left
