"""Presets: where they live, strict YAML, overrides onto config dataclasses."""
from __future__ import annotations

from dataclasses import dataclass

import pytest

from ugna.data.synth.config import DEFAULT_SESSIONS, SessionSpec, WorldConfig
from ugna.errors import UgnaError
from ugna.presets import (build_config, config_dir, config_to_plain, field_docs, list_presets,
                          load_preset)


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
    with pytest.raises(UgnaError, match="pos_dist < neg_dist"):
        build_config(WorldConfig, {"pos_dist": 20.0})
    sessions = [{"name": "a", "split": "train", "role": "database", "trajectory": "forward"}]
    cfg = build_config(WorldConfig, {"sessions": sessions})
    assert cfg.sessions == (SessionSpec("a", "train", "database", "forward"),)
    with pytest.raises(UgnaError, match="trajectory must be one of"):
        build_config(WorldConfig, {"sessions": [{**sessions[0], "trajectory": "zigzag"}]})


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
