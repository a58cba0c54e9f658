"""`ugna data import vpr-folder`: the VPR evaluation tools' folder format (database/ + queries/,
UTM in the file names) for regular training and `ugna eval --data`, on a folder this test
writes from the tiny embedded world (its frames' true positions and headings in the names)."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from ugna.cli import main
from ugna.data.importers import import_dataset
from ugna.data.store import FrameStore
from ugna.errors import DataError

EAST0, NORTH0 = 500000.0, 4100000.0


def vpr_name(frame, index: int) -> str:
    east, north = frame.camera.center[:2] + (EAST0, NORTH0)
    fwd = frame.camera.forward
    heading = np.degrees(np.arctan2(fwd[0], fwd[1])) % 360  # clockwise from north
    return f"@{east:.2f}@{north:.2f}@33@T@@@{index:05d}@@{heading:.2f}@@@@@@.png"


def write_vpr_folder(world: Path, out: Path, splits=("train", "val", "test")) -> dict:
    """world's real frames as out/SPLIT/{database,queries}/@...@.png; name -> frame."""
    written = {}
    with FrameStore.open(world) as store:
        for i, f in enumerate(store.frames(synthetic=False)):
            if f.split not in splits:
                continue
            parent = out / f.split if len(splits) > 1 else out
            folder = parent / ("database" if f.role == "database" else "queries")
            folder.mkdir(parents=True, exist_ok=True)
            name = vpr_name(f, i)
            shutil.copyfile(store.image_path(f), folder / name)
            written[(folder / name).relative_to(out).as_posix()] = f
    return written


@pytest.fixture(scope="module")
def vpr(tiny_world, tmp_path_factory):
    root = tmp_path_factory.mktemp("vpr")
    written = write_vpr_folder(tiny_world, root / "src")
    report = import_dataset("vpr-folder", root / "src", root / "store")
    return root, written, report


@pytest.mark.fast
def test_positions_headings_roles_and_thresholds_come_from_the_names(vpr):
    root, written, report = vpr
    with FrameStore.open(root / "store") as store:
        frames = {f.name: f for f in store.frames()}
        meta = store.meta
    assert set(frames) == set(written)
    origin = np.array([min(f.camera.center[0] for f in written.values()),
                       min(f.camera.center[1] for f in written.values())])
    for name, f in frames.items():
        src = written[name]
        np.testing.assert_allclose(f.camera.center[:2], src.camera.center[:2] - origin, atol=0.01)
        assert f.camera.center[2] == 0.0
        level = src.camera.forward[:2] / np.linalg.norm(src.camera.forward[:2])
        np.testing.assert_allclose(f.camera.forward, [*level, 0.0], atol=1e-3)  # level, heading
        assert (f.split, f.role) == (src.split, src.role)
        assert f.session == ("database" if src.role == "database" else "queries")
    assert (meta["pos_dist"], meta["neg_dist"], meta["pos_angle"], meta["units"]) == \
        (25.0, 25.0, None, "m")
    assert meta["poses"] == "position" and meta["utm_zone"] == "33T"
    assert "positions only" in report.summary()


def test_regular_training_and_eval_on_another_folder_with_data(vpr, tiny_world, tmp_path, capsys):
    root, _, _ = vpr
    run = tmp_path / "run"
    assert main(["train", "--paradigm", "regular", "--backbone", "mixvpr", "--size", "tiny",
                 "--data", str(root / "store"), "--out", str(run), "--epochs", "1",
                 "--quiet"]) == 0
    # an evaluation-only folder: database/ + queries/ at the top are the test split
    write_vpr_folder(tiny_world, tmp_path / "eval-src", splits=("test",))
    import_dataset("vpr-folder", tmp_path / "eval-src", tmp_path / "eval-store")
    with FrameStore.open(tmp_path / "eval-store") as store:
        n_queries = len(store.frames(split="test", role="query"))
        assert {f.split for f in store.frames()} == {"test"}
    capsys.readouterr()
    assert main(["eval", str(run), "--data", str(tmp_path / "eval-store"), "--quiet"]) == 0
    result = json.loads((run / "eval-test.json").read_text())
    assert result["groups"]["all"]["queries"] == n_queries
    assert "<=25m,any" in capsys.readouterr().out


@pytest.mark.fast
def test_synthesis_paradigms_refuse_a_positions_only_store_in_one_line(vpr, tmp_path, capsys):
    root, _, _ = vpr
    capsys.readouterr()
    code = main(["train", "--paradigm", "ugna", "--renderer", "points", "--size", "tiny",
                 "--data", str(root / "store"), "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "needs 6-DoF camera poses" in err and "ugna data import images" in err
    assert not (tmp_path / "run").exists()


@pytest.mark.fast
@pytest.mark.parametrize("name, needle", [
    ("photo.png", "carries no UTM position"),
    ("@abc@4100000@33@T@@@@@@@@@@@@.png", "carries no UTM position"),
    ("@500000@4100000@33@T@@@@@north@@@@@@.png", "heading field 'north' is not a number"),
])
def test_bad_names_are_one_error_naming_the_file(tiny_world, tmp_path, name, needle):
    src = tmp_path / "src"
    write_vpr_folder(tiny_world, src, splits=("test",))
    first = next((src / "queries").iterdir())
    shutil.copyfile(first, src / "queries" / name)
    with pytest.raises(DataError, match=needle) as e:
        import_dataset("vpr-folder", src, tmp_path / "store")
    assert name in str(e.value) and not (tmp_path / "store").exists()


@pytest.mark.fast
def test_mixed_utm_zones_and_a_folder_without_roles_are_refused(tiny_world, tmp_path):
    src = tmp_path / "src"
    write_vpr_folder(tiny_world, src, splits=("test",))
    first = next((src / "queries").iterdir())
    shutil.copyfile(first, src / "queries" / first.name.replace("@33@T@", "@34@T@"))
    with pytest.raises(DataError, match="several UTM zones"):
        import_dataset("vpr-folder", src, tmp_path / "store")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="expected database/ and queries/"):
        import_dataset("vpr-folder", tmp_path / "empty", tmp_path / "store2")
