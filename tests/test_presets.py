"""Presets: where they live, strict YAML, overrides onto config dataclasses."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import pytest

from ugna.data.synth.config import DEFAULT_SESSIONS, SessionSpec, WorldConfig
from ugna.errors import UgnaError
from ugna.presets import (build_config, config_dir, config_to_plain, field_docs, list_presets,
                          load_preset)

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run


def test_world_presets_exist_and_default_is_the_dataclass():
    assert {"default", "tiny", "large"} <= set(list_presets("world"))
    assert load_preset(WorldConfig, "world", "default") == WorldConfig()
    tiny = load_preset(WorldConfig, "world", "tiny")
    assert tiny.n_scenes == 2 and tiny.width == 160


def test_unknown_key_names_the_file_and_the_key(tmp_path, monkeypatch):
    (tmp_path / "world").mkdir()
    (tmp_path / "world" / "bad.yaml").write_text("n_scenes: 3\nstreet_lenght: 10\n")
    monkeypatch.setenv("UGNA_CONFIG_DIR", str(tmp_path))
    assert config_dir() == tmp_path
    with pytest.raises(UgnaError) as e:
        load_preset(WorldConfig, "world", "bad")
    assert "bad.yaml" in str(e.value) and "'street_lenght'" in str(e.value)
    with pytest.raises(UgnaError, match="unknown world preset 'nope'; known: bad"):
        load_preset(WorldConfig, "world", "nope")


def test_overrides_are_typed_and_validated():
    cfg = build_config(WorldConfig, {"street_length": 50, "test_yaw_range_deg": [20, 40]})
    assert cfg.street_length == 50.0 and cfg.test_yaw_range_deg == (20.0, 40.0)
    with pytest.raises(UgnaError, match="n_scenes: expected int"):
        build_config(WorldConfig, {"n_scenes": "two"})
    with pytest.raises(UgnaError, match="pos_dist must be below neg_dist"):
        build_config(WorldConfig, {"pos_dist": 20.0})
    sessions = [{"name": "a", "split": "train", "role": "database", "trajectory": "forward"}]
    cfg = build_config(WorldConfig, {"sessions": sessions})
    assert cfg.sessions == (SessionSpec("a", "train", "database", "forward"),)
    with pytest.raises(UgnaError, match="trajectory must be one of"):
        build_config(WorldConfig, {"sessions": [{**sessions[0], "trajectory": "zigzag"}]})


@pytest.mark.parametrize("cls, data, message", [
    ("backends.mesh.config:MeshConfig", {"depth_method": "lidar"},
     "depth_method must be one of sweep, sgbm, got 'lidar'"),
    ("backends.mesh.config:PointsConfig", {"ncc_window": 4}, "ncc_window must be odd and >= 3"),
    ("backends.gaussians.config:GaussiansConfig", {"train_max_size": 4},
     "train_max_size must be 0 or >= 8"),
    ("backends.gaussians.config:GaussiansConfig", {"tile_size": 12},
     "tile_size must be one of 8, 16, 32, got 12"),
    ("backends.gaussians.config:GaussiansConfig", {"densify_from": 900, "densify_until": 800},
     "densify_from must be <= densify_until"),
    ("backends.nerf.config:NerfConfig", {"grid_threshold": 1.0},
     "grid_threshold must be in \\(0, 1\\)"),
    ("backends.nerf.config:NerfConfig", {"near": 2.0, "far": 1.0}, "near must be below far"),
    ("ugna.vpr.config:TrunkConfig", {"arch": "vgg"}, "arch must be one of resnet18"),
    ("ugna.vpr.config:TrunkConfig", {"widths": [8, 16]}, "widths: expected 4 values"),
])
def test_each_field_declares_its_values_and_validate_keeps_the_rules_across_fields(
        cls, data, message):
    """Bounds and choices are declared on the fields (ranges, `Literal` types, tuple lengths)
    and refused where a config is built, in one line naming the field; `validate()` holds the
    rules that join fields."""
    import importlib

    module, name = cls.split(":")
    with pytest.raises(UgnaError, match=message):
        build_config(getattr(importlib.import_module(module), name), data, source="preset.yaml")
    assert build_config(getattr(importlib.import_module(module), name), {}) is not None


def test_plain_round_trip_and_field_docs():
    plain = config_to_plain(WorldConfig())
    assert plain["sessions"][0]["name"] == DEFAULT_SESSIONS[0].name
    assert build_config(WorldConfig, plain) == WorldConfig()
    docs = field_docs(WorldConfig)
    assert set(docs) == set(plain) and all(docs.values())


def test_component_presets_map_names_to_overrides(tmp_path, monkeypatch):
    @dataclass(frozen=True)
    class Cfg:
        width: int = 64
        """Width."""

    (tmp_path / "renderers").mkdir()
    (tmp_path / "renderers" / "toy.yaml").write_text("tiny:\n  width: 8\n")
    monkeypatch.setenv("UGNA_CONFIG_DIR", str(tmp_path))
    assert load_preset(Cfg, "renderers", "tiny", component="toy").width == 8
    assert load_preset(Cfg, "renderers", "default", component="toy").width == 64
    assert load_preset(Cfg, "renderers", "default", component="other").width == 64
    with pytest.raises(UgnaError, match="unknown toy preset 'big'"):
        load_preset(Cfg, "renderers", "big", component="toy")


def test_a_non_editable_install_finds_its_presets(tmp_path):
    """`pip install .` (not editable) ships configs/ as package data: the installed package
    loads a run preset and an experiment spec from its own folder."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    src = tmp_path / "src"
    skip = {".git", ".venv", "build", "runs", ".pytest_cache", "tests", "tools"}
    shutil.copytree(repo, src, ignore=lambda d, names: [
        n for n in names if (Path(d) == repo and n in skip) or n == "__pycache__"
        or n.endswith(".egg-info")])
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--no-build-isolation", "--target", str(target), str(src)],
                   check=True, capture_output=True, timeout=300)
    shutil.rmtree(src)  # nothing may come from the source tree
    code = ("import ugna.presets as p, ugna.run.experiment as e; "
            "print(p.config_dir()); print(p.preset_path('runs', 'quick')); "
            "print(e.load_spec('claims')['title'])")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120, env={"PYTHONPATH": str(target), "PATH": ""})
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0] == str(target / "ugna" / "configs")
    assert lines[1] == str(target / "ugna" / "configs" / "runs" / "quick.yaml")
    assert "claims" in lines[2]


def test_an_unquoted_off_means_the_choice_off():
    """YAML 1.1 reads `grid_seed: off` (or `--set grid_seed=off`) as False; a choice field
    takes it as the choice spelled "off"."""
    import yaml

    @dataclass(frozen=True)
    class Choice:
        seed: Literal["off", "points"] = "points"
        flag: bool = True

    cfg = build_config(Choice, yaml.safe_load("seed: off\nflag: off\n"))
    assert cfg.seed == "off" and cfg.flag is False


def test_every_shipped_preset_is_within_its_declared_ranges():
    """Each renderer preset of every backend, world preset, VPR size, UE size and run preset
    builds (its values inside the fields' ranges and choices, the cross-field rules hold)."""
    import importlib.metadata as metadata

    from ugna.data.synth.config import load_world_config
    from ugna.presets import component_presets
    from ugna.render import renderer_config
    from ugna.run.config import resolve_config
    from ugna.ue import resolve_ue_config

    built = []
    for ep in metadata.entry_points(group="ugna.renderers"):
        for preset in component_presets("renderers", ep.name):
            built.append(renderer_config(ep.name, preset))
    built += [load_world_config(p) for p in list_presets("world")]
    built += [resolve_ue_config(p) for p in list_presets("ue")]
    built += [resolve_config(net, size, run) for net in list_presets("vpr")
              for size in component_presets("vpr", net) for run in list_presets("runs")]
    assert len(built) >= 30
