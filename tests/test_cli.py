"""The command line as a user meets it: the README's commands, --help, and one-line errors."""
import json
import subprocess
import sys

import pytest

from conftest import SHARED_DATA


def ugna(*args, check=True):
    res = subprocess.run([sys.executable, "-m", "ugna.cli", *map(str, args)], capture_output=True,
                         text=True, timeout=600)
    if check and res.returncode != 0:
        raise AssertionError(f"ugna {' '.join(map(str, args))} failed:\n{res.stdout}\n{res.stderr}")
    return res


def test_help_documents_every_command():
    out = ugna("--help").stdout
    for cmd in ("data", "renderers", "fit", "render", "psnr"):
        assert cmd in out
    for sub in ("synth", "import", "info"):
        assert ugna("data", sub, "--help").stdout.startswith("usage:")


def test_synth_then_info(tmp_path):
    out = ugna("data", "synth", "--preset", "tiny", "--quiet", tmp_path / "w").stdout
    assert "positives per query" in out and "0 without a positive" in out
    info = json.loads(ugna("data", "info", tmp_path / "w", "--json").stdout)
    assert info["frames"] == sum(c["frames"] for c in info["counts"])
    assert all(p["without_positive"] == 0 for p in info["positives"].values())
    ugna("data", "info", tmp_path / "w", "--plot", tmp_path / "top.png")
    assert (tmp_path / "top.png").stat().st_size > 1000


def test_synth_refuses_existing_output_with_one_line(tmp_path):
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "x").write_text("keep me")
    res = ugna("data", "synth", "--preset", "tiny", "--quiet", tmp_path / "w", check=False)
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "already exists" in res.stderr
    assert (tmp_path / "w" / "x").read_text() == "keep me"


def test_info_on_a_non_store_is_one_clear_error(tmp_path):
    res = ugna("data", "info", tmp_path, check=False)
    assert res.returncode == 2 and "not a frame store" in res.stderr


@pytest.mark.skipif(not (SHARED_DATA / "fern").is_dir(), reason="shared/data/fern not present")
def test_import_llff_fern_and_info(tmp_path):
    out = ugna("data", "import", "llff", SHARED_DATA / "fern", tmp_path / "fern",
               "--split", "test=every:8").stdout
    assert "imported 20 frames" in out
    info = json.loads(ugna("data", "info", tmp_path / "fern", "--json").stdout)
    assert info["image_sizes"] == {"504x378": 20}
    assert sum(c["frames"] for c in info["counts"] if c["split"] == "test") == 3


def test_renderers_lists_builtins_with_availability():
    out = ugna("renderers").stdout
    assert "oracle" in out and "available" in out


def test_unknown_renderer_lists_known_ones(tmp_path, tiny_world):
    res = ugna("fit", tmp_path / "r", "--renderer", "nope", "--data", tiny_world, check=False)
    assert res.returncode == 2 and "known renderers:" in res.stderr and "oracle" in res.stderr


def test_fit_set_overrides_the_renderer_config_and_names_a_bad_field(tmp_path, tiny_world):
    ugna("fit", tmp_path / "o", "--renderer", "oracle", "--data", tiny_world, "--quiet",
         "--set", "session=train-db")
    info = json.loads((tmp_path / "o" / "renderer.json").read_text())
    assert info["config"]["session"] == "train-db" and info["overrides"] == {"session": "train-db"}
    res = ugna("fit", tmp_path / "bad", "--renderer", "oracle", "--data", tiny_world,
               "--set", "sesion=x", check=False)
    assert res.returncode == 2 and "sesion" in res.stderr and not (tmp_path / "bad").exists()


def test_fit_render_psnr_with_the_oracle(tmp_path, tiny_world):
    ugna("fit", tmp_path / "oracle", "--renderer", "oracle", "--data", tiny_world, "--quiet")
    ugna("render", tmp_path / "oracle", tmp_path / "png", "--data", tiny_world, "--depth", "--quiet")
    from ugna.data.store import FrameStore

    with FrameStore.open(tiny_world) as store:  # one RGB and one depth PNG per test frame
        n_test = len(store.frames(split="test", synthetic=False))
    assert len(list((tmp_path / "png").glob("*.depth.png"))) == n_test > 0
    out = ugna("psnr", tmp_path / "report", "--renderers", "oracle", "--data", tiny_world,
               "--max-frames", "4", "--quiet").stdout
    rep = json.loads((tmp_path / "report" / "report.json").read_text())
    assert rep["rows"][0]["renderer"] == "oracle" and rep["rows"][0]["PSNR"] > 40
    # the lighting-blind ceiling: the same geometry under each training session's lighting
    ceiling = {r["renderer"]: r["PSNR"] for r in rep["rows"][1:3]}
    assert set(ceiling) == {"oracle, train-db lighting", "oracle, train-query lighting"}
    assert all(10 < p < rep["rows"][0]["PSNR"] for p in ceiling.values())
    # the baselines that know nothing, last: below the oracle under any training lighting
    base = {r["renderer"]: r["PSNR"] for r in rep["rows"][3:]}
    assert set(base) == {"flat (training mean colour)", "nearest training image"}
    assert all(5 < p < min(ceiling.values()) for p in base.values())
    assert (tmp_path / "report" / "sheet.png").is_file() and "PSNR" in out
    assert rep["warnings"] == [] and rep["appearance"] == "own"
    assert (tmp_path / "report" / "report.md").read_text().startswith("# Renderer comparison")


def test_floor_warnings_name_each_backend_below_a_baseline():
    """A backend below the flat image or the nearest training image is named on the report's
    first lines, with both numbers; the oracle's lighting rows and the baselines never are."""
    from ugna.render_eval import floor_warnings

    rows = [{"renderer": "mesh", "PSNR": 12.8}, {"renderer": "points", "PSNR": 13.9},
            {"renderer": "gaussians", "PSNR": 25.0}, {"renderer": "oracle, s0 lighting", "PSNR": 9.0, "ceiling": True},
            {"renderer": "flat (training mean colour)", "PSNR": 13.9},
            {"renderer": "nearest training image", "PSNR": 23.5}]
    assert floor_warnings(rows) == [
        "WARNING: mesh (12.80 dB PSNR) is below the flat image (13.90 dB) and the nearest "
        "training image (23.50 dB) on this capture",
        "WARNING: points (13.90 dB PSNR) is below the nearest training image (23.50 dB) on "
        "this capture"]


def test_psnr_appearance_session_uses_another_frame_of_the_session(tiny_store):
    """`--appearance session`: the nearest other real frame of the held-out frame's session
    (its lighting without its pixels); `none`: no appearance; `own`: the frame itself."""
    import numpy as np

    from ugna.render_eval import appearance_for

    f = tiny_store.frames(split="test", synthetic=False)[3]
    own = appearance_for(tiny_store, f, "own")
    assert own.session == f.session and np.array_equal(own.image, tiny_store.image(f))
    assert appearance_for(tiny_store, f, "none") is None
    other = appearance_for(tiny_store, f, "session")
    same = [g for g in tiny_store.frames(session=f.session, synthetic=False) if g.id != f.id]
    d = [np.linalg.norm(g.camera.center - f.camera.center) for g in same]
    assert other.session == f.session
    assert np.array_equal(other.image, tiny_store.image(same[int(np.argmin(d))]))
    assert not np.array_equal(other.image, own.image)


@pytest.mark.skipif(not (SHARED_DATA / "fern").is_dir(), reason="shared/data/fern not present")
def test_psnr_reports_what_runs_and_says_why_the_oracle_cannot(tmp_path):
    ugna("data", "import", "llff", SHARED_DATA / "fern", tmp_path / "fern", "--split", "test=every:8")
    res = ugna("psnr", tmp_path / "typo", "--renderers", "mesh,orcale", "--data", tmp_path / "fern",
               check=False)
    assert res.returncode == 2 and "known renderers" in res.stderr
    assert not (tmp_path / "typo").exists()  # nothing fitted or written before the name check
    res = ugna("psnr", tmp_path / "only", "--renderers", "oracle", "--data", tmp_path / "fern",
               check=False)
    assert res.returncode == 2 and "embedded-world" in res.stderr
    assert not (tmp_path / "only" / "report.json").exists()
    res = ugna("psnr", tmp_path / "rep", "--renderers", "oracle,mesh", "--data", tmp_path / "fern",
               "--preset", "tiny", "--quiet")
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert [r["renderer"] for r in rep["rows"]] == ["mesh", "flat (training mean colour)",
                                                    "nearest training image"]
    assert rep["rows"][0]["frames"] == 3
    assert "embedded-world" in rep["skipped"]["oracle"] and "oracle: not evaluated" in res.stderr
    assert "`oracle` not evaluated" in (tmp_path / "rep" / "report.md").read_text()
