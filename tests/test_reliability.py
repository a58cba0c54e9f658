"""A bad file or value is one line naming it, never a traceback, and nothing half-made is left.

- every image mode a file can hold is converted correctly (16-bit grey scaled, not clipped at
  255) or refused by name;
- every user-facing load (renderer.json, renderer weights, --weights, UE files, checkpoints,
  configs) fails with one line naming the file, and PyTorch's own text - its advice to retry
  with weights_only=False above all - never reaches the user;
- every `ugna train` option, given a bad value, fails at config time with one line (or
  argparse's usage error) and creates nothing; numeric options show their range in --help.
"""
from __future__ import annotations

import io
import os
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from _importer_data import write_nerfstudio
from PIL import Image

from ugna.cli import _CONFIG_OPTIONS, build_parser, main
from ugna.data.imageio import CONVERTED_MODES, SIXTEEN_BIT_GREY, _to_rgb, decode_image
from ugna.data.store import FrameStore
from ugna.errors import DataError, UgnaError
from ugna.presets import field_range
from _cli import cli

BASE = np.stack(np.meshgrid(np.arange(8) * 30, np.arange(8) * 20, indexing="ij"), -1)
BASE = np.concatenate([BASE, np.full((8, 8, 1), 90)], -1).astype(np.uint8)  # [8, 8, 3] RGB
GREY16 = (np.arange(64, dtype=np.uint32).reshape(8, 8) * 1000 + 137).astype(np.uint16)


def one_line(err: str, *needles: str) -> str:
    assert err.startswith("ugna: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err and "weights_only" not in err, err
    for needle in needles:
        assert needle in err, err
    return err


def save(im: Image.Image, fmt: str) -> bytes:
    buf = io.BytesIO()
    im.save(buf, format=fmt)
    return buf.getvalue()


# -- image modes ---------------------------------------------------------------------------------
def grey8(rgb: np.ndarray) -> np.ndarray:  # ITU-R 601-2 luma, as Pillow
    return np.asarray(Image.fromarray(rgb).convert("L"))


MODES = {  # Pillow mode -> (file bytes in that mode, expected RGB, tolerance)
    "1": lambda: (save(Image.fromarray(BASE[..., 0] > 100), "PNG"),
                  np.repeat(np.where(BASE[..., :1] > 100, 255, 0), 3, 2), 0),
    "L": lambda: (save(Image.fromarray(BASE).convert("L"), "PNG"),
                  np.repeat(grey8(BASE)[..., None], 3, 2), 0),
    "LA": lambda: (save(Image.fromarray(BASE).convert("LA"), "PNG"),
                   np.repeat(grey8(BASE)[..., None], 3, 2), 0),
    "P": lambda: (save(Image.fromarray(BASE).quantize(256), "PNG"), BASE, 0),
    "PA": lambda: (save(Image.fromarray(BASE).quantize(256).convert("PA"), "TIFF"), BASE, 0),
    "RGB": lambda: (save(Image.fromarray(BASE), "PNG"), BASE, 0),
    "RGBA": lambda: (save(Image.fromarray(BASE).convert("RGBA"), "PNG"), BASE, 0),
    "CMYK": lambda: (save(Image.fromarray(BASE).convert("CMYK"), "TIFF"), BASE, 0),
    "YCbCr": lambda: (save(Image.fromarray(BASE).convert("YCbCr"), "TIFF"), BASE, 3),
    "I;16": lambda: (cv2.imencode(".png", GREY16)[1].tobytes(),
                     np.repeat(np.round(GREY16 / 257)[..., None], 3, 2), 0),
    "I;16B": lambda: (save(Image.frombytes("I;16B", (8, 8), GREY16.astype(">u2").tobytes()), "TIFF"),
                      np.repeat(np.round(GREY16 / 257)[..., None], 3, 2), 0),
}


@pytest.mark.fast
@pytest.mark.parametrize("mode", sorted(MODES))
def test_every_accepted_mode_decodes_to_its_rgb(mode):
    data, expected, tol = MODES[mode]()
    assert Image.open(io.BytesIO(data)).mode == mode  # the file really holds that mode
    rgb = decode_image(data, "x.img")
    assert rgb.dtype == np.uint8 and rgb.shape == (8, 8, 3)
    assert np.abs(rgb.astype(int) - expected.astype(int)).max() <= tol


@pytest.mark.fast
def test_the_mode_list_is_what_the_tests_cover():
    assert set(MODES) | {"RGBX"} == set(CONVERTED_MODES) | {"I;16", "I;16B"}
    assert {"I;16", "I;16B"} <= set(SIXTEEN_BIT_GREY)
    rgbx = Image.fromarray(BASE).convert("RGBX")  # no file format writes it; a decoder may
    assert np.array_equal(_to_rgb(rgbx, "x", None), BASE)


@pytest.mark.fast
def test_16_bit_rgb_png_keeps_its_values():
    rgb16 = np.repeat(GREY16[..., None], 3, 2)
    rgb = decode_image(cv2.imencode(".png", rgb16)[1].tobytes(), "x.png")
    assert np.abs(rgb.astype(int) - np.round(rgb16 / 257).astype(int)).max() <= 1


REFUSED = {  # mode -> (a TIFF in that mode, what the refusal calls it)
    "I": (lambda: Image.fromarray(GREY16.astype(np.int32)), "32-bit integer"),
    "F": (lambda: Image.fromarray(GREY16.astype(np.float32)), "32-bit floating-point"),
    "LAB": (lambda: Image.fromarray(BASE).convert("LAB"), r"CIE L\*a\*b\*"),
}


@pytest.mark.fast
@pytest.mark.parametrize("mode", sorted(REFUSED))
def test_modes_without_a_faithful_conversion_are_refused_by_name(mode):
    image, kind = REFUSED[mode]
    data = save(image(), "TIFF")
    assert Image.open(io.BytesIO(data)).mode == mode
    with pytest.raises(DataError, match=rf"x.tif \[f0\]: image has {kind} pixels \(Pillow mode "
                                        rf"{mode}\); convert it to 8-bit RGB"):
        decode_image(data, "x.tif", "f0")


@pytest.mark.fast
def test_a_16_bit_grey_png_imports_and_reads_back_its_grey(tmp_path, capsys):
    src, _ = write_nerfstudio(tmp_path / "src", n=4)
    grey = (np.linspace(0, 65535, 24 * 32).reshape(24, 32)).astype(np.uint16)  # mean 32767
    cv2.imwrite(str(tmp_path / "src" / "images" / "f01.png"), grey)
    assert main(["data", "import", "nerfstudio", str(src), str(tmp_path / "dst")]) == 0
    with FrameStore.open(tmp_path / "dst") as store:
        frame = next(f for f in store.frames() if f.name.endswith("f01.png"))
        assert abs(store.image(frame).mean() - grey.mean() / 257) < 0.5  # not 255 (clipped)


# -- user-facing loads -----------------------------------------------------------------------------
class _RunsCode:
    def __reduce__(self):
        return (os.system, ("echo this must never run",))


def malicious(path: Path) -> Path:
    """A torch.save file that would run a shell command if loaded without weights_only."""
    torch.save({"model": _RunsCode()}, path)
    return path


@pytest.fixture
def nerf_dir(tmp_path) -> Path:
    """A saved nerf-h renderer directory (one scene, unfitted: only its files matter here)."""
    from backends.nerf.renderer import FittedScene
    from backends.nerf.scene import SceneFrame
    from ugna.render import create_renderer, renderer_config, save_fitted

    r = create_renderer("nerf-h", renderer_config("nerf-h", "tiny"))
    frame = SceneFrame(np.zeros(3), 1.0, 0.1, 2.0, -np.ones(3), np.ones(3), "config")
    r._scenes = {"s0": FittedScene("s0", r._new_model(frame), np.zeros((1, 3)), {})}
    save_fitted(r, tmp_path / "nerf", {"data": "none", "preset": "tiny"})
    return tmp_path / "nerf"


def test_the_undamaged_nerf_dir_loads(nerf_dir):
    from ugna.render import load_fitted

    assert list(load_fitted(nerf_dir)._scenes) == ["s0"]


def render(renderer_dir, tmp_path, capsys):
    return cli(["render", renderer_dir, tmp_path / "pngs", "--cameras", tmp_path / "c.json",
                "--quiet"], capsys)


@pytest.mark.parametrize("content,needle", [
    (lambda p: torch.save(torch.zeros(3), p), "nerf-h weights must hold a dict, got Tensor"),
    (lambda p: torch.save({"s0": [1, 2]}, p), "no state dict (parameter name -> tensor) for scene 's0'"),
    (lambda p: torch.save({"s0": {"w": torch.zeros(2)}}, p),
     "the weights of scene 's0' do not fit the network nerf.json describes"),
    (lambda p: p.write_bytes(b"not a checkpoint"), "nerf-h weights is not a readable PyTorch file"),
    (malicious, "refused: nerf-h weights holds a Python object (posix.system)"),
])
def test_a_bad_nerf_weights_file_is_one_line(nerf_dir, tmp_path, capsys, content, needle):
    content(nerf_dir / "nerf.pt")
    rc, err = render(nerf_dir, tmp_path, capsys)
    assert rc == 2
    one_line(err, f"{nerf_dir / 'nerf.pt'}: ", needle)


@pytest.mark.parametrize("text,needle", [
    ('{"renderer": "nerf-h",\n', "renderer.json:2: renderer.json is not valid JSON"),
    ("[1, 2]", "renderer.json must be a JSON object, got list"),
    ('{"preset": "tiny"}', "renderer.json names no renderer"),
])
def test_a_broken_renderer_json_is_one_line(nerf_dir, tmp_path, capsys, text, needle):
    (nerf_dir / "renderer.json").write_text(text)
    rc, err = render(nerf_dir, tmp_path, capsys)
    assert rc == 2
    one_line(err, needle)


def test_a_broken_nerf_json_is_one_line(nerf_dir, tmp_path, capsys):
    (nerf_dir / "nerf.json").write_text("{")
    rc, err = render(nerf_dir, tmp_path, capsys)
    assert rc == 2
    one_line(err, f"{nerf_dir / 'nerf.json'}:1: nerf.json is not valid JSON")


def copy_run(run: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(run, tmp_path / "run"))


def test_a_malicious_checkpoint_is_refused_in_our_words(finished_run, tmp_path, capsys):
    run = copy_run(finished_run, tmp_path)
    malicious(run / "checkpoints" / "best.pt")
    rc, err = cli(["eval", run, "--quiet"], capsys)
    assert rc == 2
    one_line(err, f"{run / 'checkpoints' / 'best.pt'}: refused: checkpoint holds a Python object "
                  "(posix.system) that is not a tensor or plain data; reading it could run code")


def test_a_truncated_checkpoint_and_a_broken_config_are_one_line(finished_run, tmp_path, capsys):
    run = copy_run(finished_run, tmp_path)
    last = run / "checkpoints" / "last.pt"
    last.write_bytes(last.read_bytes()[:300])
    rc, err = cli(["train", "--resume", run, "--quiet"], capsys)
    assert rc == 2
    one_line(err, f"{last}: checkpoint is not a readable PyTorch file")
    (run / "config.yaml").write_text("seed: [1\n")
    rc, err = cli(["train", "--resume", run, "--quiet"], capsys)
    assert rc == 2
    one_line(err, f"{run / 'config.yaml'}:2: not valid YAML")


def test_damaged_ue_files_are_one_line(finished_run, tmp_path):
    from ugna.ue.train import INFO, WEIGHTS, load_ue
    from ugna.run.config import load_run_config
    from ugna.vpr.model import build_model

    vpr = build_model(load_run_config(finished_run).model, load_weights=False)
    ue = tmp_path / "ue"
    ue.mkdir()
    with pytest.raises(UgnaError, match=r"ue.pt: refused: UE network holds a Python object "
                                        r"\(posix.system\)") as info:
        load_ue(malicious(ue / WEIGHTS).parent, vpr)
    assert "weights_only" not in str(info.value)
    from ugna.ue.train import FORMAT, VERSION

    torch.save({"format": FORMAT, "version": VERSION}, ue / WEIGHTS)
    with pytest.raises(UgnaError, match=r"ue.pt: damaged UE network \(KeyError reading it\)"):
        load_ue(ue, vpr)
    (ue / INFO).write_text("{")
    with pytest.raises(UgnaError, match=r"ue.json:1: ue.json is not valid JSON"):
        load_ue(ue, vpr)


@pytest.mark.fast
def test_a_bad_weights_file_leaves_no_run_folder(tiny_world, tmp_path, capsys):
    out = tmp_path / "run"
    base = ["train", "--paradigm", "regular", "--size", "tiny", "--data", tiny_world, "--out", out,
            "--quiet"]
    for weights, needle in [(malicious(tmp_path / "evil.pt"), "refused: weights file holds"),
                            (tmp_path / "missing.pt", "weights file missing.pt does not exist")]:
        rc, err = cli([*base, "--weights", weights], capsys)
        assert rc == 2 and not out.exists()
        one_line(err, needle.replace("missing.pt", str(tmp_path / "missing.pt")))
    torch.save({"conv1.weight": torch.zeros(1)}, tmp_path / "foreign.pt")
    rc, err = cli([*base, "--weights", tmp_path / "foreign.pt"], capsys)
    assert rc == 2 and not out.exists()
    one_line(err, f"{tmp_path / 'foreign.pt'}: ")


# -- every `ugna train` option -----------------------------------------------------------------------
def _train_parser():
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    return sub.choices["train"]


def _bad_renderer_dir(tmp_path: Path) -> Path:
    (tmp_path / "rdir").mkdir()
    (tmp_path / "rdir" / "renderer.json").write_text("{oops")
    return tmp_path / "rdir"


ARGPARSE = "ugna train: error: "
OPTION_CASES = [  # (option, extra argv (callable of tmp_path for files), what stderr says)
    ("--paradigm", ["--paradigm", "magic"], ARGPARSE + "argument --paradigm: invalid choice"),
    ("--renderer", ["--paradigm", "zhou", "--renderer", "nosuch"], "unknown renderer 'nosuch'"),
    ("--renderer-preset", ["--paradigm", "zhou", "--renderer", "oracle", "--renderer-preset", "huge"],
     "unknown oracle preset 'huge'"),
    ("--renderer-dir", lambda t: ["--paradigm", "zhou", "--renderer", "oracle", "--renderer-dir",
                                  _bad_renderer_dir(t)], "renderer.json:1: renderer.json is not valid JSON"),
    ("--organisation", ["--organisation", "magic"], ARGPARSE + "argument --organisation"),
    ("--M", ["--M", "0"], "synthesis: M must be >= 1, got 0"),
    ("--M", ["--M", "many"], ARGPARSE + "argument --M: invalid int value"),
    ("--K", ["--K", "-2"], "synthesis: K must be >= 1, got -2"),
    ("--K", ["--M", "3", "--K", "5"], "synthesis.K=5 exceeds synthesis.M=3"),
    ("--failures", ["--failures", "0"], "synthesis: failures must be >= 1, got 0"),
    ("--selection", ["--selection", "best"], ARGPARSE + "argument --selection"),
    ("--confidence-weight", ["--confidence-weight", "-1"],
     "synthesis: confidence_weight must be >= 0, got -1.0"),
    ("--retain", ["--retain=yes"], ARGPARSE + "argument --retain"),
    ("--no-retain", ["--no-retain=no"], ARGPARSE + "argument --retain"),
    ("--ue-epoch", ["--ue-epoch", "0"], "synthesis: ue_epoch must be >= 1, got 0"),
    ("--backbone", ["--backbone", "vgg"], ARGPARSE + "argument --backbone"),
    ("--data", lambda t: ["--data", t / "nowhere"], "not a frame store (no manifest.sqlite)"),
    ("--out", lambda t: ["--out", t], "is not empty"),
    ("--size", ["--size", "huge"], "unknown mixvpr preset 'huge'"),
    ("--preset", ["--preset", "slow"], "unknown runs preset 'slow'"),
    ("--epochs", ["--epochs", "0"], "train: epochs must be >= 1, got 0"),
    ("--seed", ["--seed", "-1"], "seed must be in [0, 4294967295], got -1"),
    ("--lr", ["--lr", "-1"], "train: lr must be > 0, got -1.0"),
    ("--lr", ["--lr", "nan"], "train: lr must be > 0, got nan"),
    ("--lr", ["--lr", "inf"], "train: lr must be > 0, got inf"),
    ("--batch-queries", ["--batch-queries", "0"], "train: batch_queries must be >= 1, got 0"),
    ("--image-size", ["--image-size", "8", "8"], "model: image_size must be in [16, 4096] (each "
                                                 "value), got (8, 8)"),
    ("--image-size", ["--image-size", "48"], ARGPARSE + "argument --image-size"),
    ("--trunk", ["--trunk", "vgg"], ARGPARSE + "argument --trunk"),
    ("--weights", lambda t: ["--weights", malicious(t / "evil.pt")], "refused: weights file holds"),
    ("--train-from", ["--train-from", "layer2"], "freezes randomly initialised stages"),
    ("--train-from", ["--train-from", "head"], ARGPARSE + "argument --train-from"),
    ("--threads", ["--threads", "0"], "train: num_threads must be in [1, 256], got 0"),
    ("--device", ["--device", "tpu"], "train.device (--device) 'tpu' is not a device"),
    ("--nproc", ["--nproc", "0"], ARGPARSE + "argument --nproc: must be an integer >= 1"),
    ("--set", ["--set", "train.lr=-1"], "train: lr must be > 0, got -1"),
    ("--set", ["--set", "train.lr"], "--set expects KEY=VALUE"),
    ("--set", ["--set", "train.weight_decay=[1"], "the value is not valid YAML"),
    ("--set", ["--set", "train.lr_gamma=0"], "train: lr_gamma must be in (0, 1], got 0"),
    ("--resume", lambda t: ["--resume", t / "nowhere"], "is not a VPR run directory"),
    ("--quiet", ["--quiet=1"], ARGPARSE + "argument --quiet"),
]


@pytest.mark.fast
def test_the_option_table_covers_every_train_option():
    options = {s for a in _train_parser()._actions for s in a.option_strings} - {"-h", "--help"}
    assert options == {case[0] for case in OPTION_CASES}


@pytest.mark.parametrize("option,extra,needle", OPTION_CASES,
                         ids=[f"{c[0]}-{i}" for i, c in enumerate(OPTION_CASES)])
@pytest.mark.fast
def test_a_bad_train_option_is_refused_before_anything_is_made(option, extra, needle, tiny_world,
                                                              tmp_path, capsys):
    (tmp_path / "keep").write_text("an existing file")  # for --out tmp_path: not empty
    out = tmp_path / "run"
    extra = [str(a) for a in (extra(tmp_path) if callable(extra) else extra)]
    base = ["train", "--paradigm", "regular", "--size", "tiny", "--data", str(tiny_world),
            "--epochs", "1", "--out", str(out), "--quiet"]
    argv = ["train", *extra] if option == "--resume" else [*base, *extra]
    before = sorted(p.name for p in tmp_path.iterdir())
    rc, err = cli(argv, capsys)
    assert rc == 2 and needle in err, err
    assert "Traceback" not in err and "weights_only" not in err
    if needle.startswith(ARGPARSE):
        assert err.splitlines()[-1].startswith(ARGPARSE)
    else:
        one_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing made


@pytest.mark.fast
def test_numeric_train_options_show_their_range_in_help():
    from ugna.run.config import RunConfig

    numeric = [a for a in _train_parser()._actions if a.type in (int, float)]
    assert {a.dest for a in numeric} == {"M", "K", "failures", "confidence_weight", "ue_epoch",
                                         "epochs", "seed", "lr",
                                         "batch_queries", "image_size", "threads"}
    for action in numeric:
        obj = RunConfig()
        *parents, name = _CONFIG_OPTIONS[action.dest].split(".")
        for part in parents:
            obj = getattr(obj, part)
        rng = field_range(type(obj), name)
        assert rng is not None and f"({rng}; default" in " ".join(action.help.split()), action.dest


@pytest.mark.fast
def test_every_config_option_sets_its_field():
    """Each `ugna train` option declared for a RunConfig field lands on that field, typed
    (a tuple as its values, a bool as --x / --no-x, a Literal's choices)."""
    from ugna.cli import _train_overrides
    from ugna.presets import apply_overrides
    from ugna.run.config import RunConfig

    argv = ["--paradigm", "chen", "--renderer", "points", "--renderer-preset", "quick",
            "--renderer-dir", "r", "--organisation", "regular", "--M", "7", "--K", "2",
            "--failures", "4", "--selection", "random", "--confidence-weight", "0.5",
            "--no-retain", "--ue-epoch", "2", "--data", "d", "--epochs", "3", "--seed", "9",
            "--lr", "0.01", "--batch-queries", "4", "--image-size", "32", "48",
            "--trunk", "small", "--train-from", "stem", "--threads", "1", "--device", "cpu"]
    args = _train_parser().parse_args(argv)
    assert set(_CONFIG_OPTIONS) == {a.lstrip("-").replace("-", "_") for a in argv
                                    if a.startswith("--")} - {"no_retain"} | {"retain", "weights"}
    cfg = apply_overrides(RunConfig(), _train_overrides(args))
    s, t, m = cfg.synthesis, cfg.train, cfg.model
    assert (cfg.paradigm, s.renderer, s.renderer_preset, s.renderer_dir, s.organisation) == (
        "chen", "points", "quick", "r", "regular")
    assert (s.M, s.K, s.failures, s.selection, s.confidence_weight, s.retain, s.ue_epoch) == (
        7, 2, 4, "random", 0.5, False, 2)
    assert (cfg.data, t.epochs, cfg.seed, t.lr, t.batch_queries, t.num_threads, t.device) == (
        "d", 3, 9, 0.01, 4, 1, "cpu")
    assert (m.image_size, m.trunk.arch, m.trunk.train_from) == ((32, 48), "small", "stem")


@pytest.mark.fast
def test_every_torch_load_goes_through_the_one_guarded_reader():
    """ugna.data.files.load_torch: weights_only=True, and PyTorch's text never shown."""
    root = Path(__file__).resolve().parents[1]
    for path in [*(root / "ugna").rglob("*.py"), *(root / "backends").rglob("*.py")]:
        if path != root / "ugna" / "data" / "files.py":
            calls = re.findall(r"torch\.load\((?!weights_only=True\))", path.read_text())
            assert not calls, path

