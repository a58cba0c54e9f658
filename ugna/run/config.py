"""The run configuration: one training run composed of its parts, every default once on its
dataclass field (no torch imported here).

Resolution order of a training run (later wins):

1. the dataclass defaults (`RunConfig` and the configs it composes: `ugna.vpr.config`,
   `ugna.synthesis.config`, `ugna.ue.config`);
2. the network preset, ``configs/vpr/<network>.yaml`` (a mapping ``preset -> overrides``:
   ``tiny`` for tests, ``default`` sized for a 2-core CPU, ``paper`` the published trunk/size);
3. the run preset, ``configs/runs/<preset>.yaml`` (``default`` = nothing, ``quick`` = a smaller,
   faster version of the same run);
4. command-line options.

A run saves the result as plain YAML (`save_run_config`) with `SCHEMA_VERSION` and loads it
back (`load_run_config`) without executing anything.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import ClassVar

import yaml

from ugna.data.imageio import atomic_write_bytes
from ugna.errors import UgnaError
from ugna.presets import (Range, apply_overrides, build_config, component_preset,
                          config_to_plain, load_yaml, preset_path)
from ugna.synthesis.config import AUTO_ORGANISATION, SynthesisConfig
from ugna.ue.config import UEConfig
from ugna.vpr.config import ModelConfig, TrainConfig

SCHEMA_VERSION = 1
CONFIG_FILE = "config.yaml"


@dataclass(frozen=True)
class RunConfig:
    """One training run: data, paradigm, network, optimisation, seed."""

    paradigm: str = "ugna"
    """Training paradigm (`ugna.synthesis.paradigms.PARADIGMS`)."""
    data: str = ""
    """Dataset directory (frame store); empty = the embedded default world."""
    seed: int = 0
    """Random seed of everything (init, shuffling, mining subsets, dropout)."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """The VPR network."""
    train: TrainConfig = field(default_factory=TrainConfig)
    """Optimisation and mining."""
    synthesis: SynthesisConfig = field(default_factory=SynthesisConfig)
    """View synthesis (renderer, budget, candidates, organisation); unused by `regular`."""
    ue: UEConfig = field(default_factory=UEConfig)
    """The uncertainty-estimation network (used by the ugna paradigm with selection ue)."""
    RANGES: ClassVar[dict[str, Range]] = {"seed": Range(0, 2 ** 32 - 1)}

    def validate(self) -> None:
        from ugna.synthesis.paradigms import PARADIGMS  # the registry: the names live there

        PARADIGMS.check(self.paradigm, "paradigm")

    def organisation(self) -> str:
        """The data organisation in effect (resolves ``auto``)."""
        org = self.synthesis.organisation
        if org == AUTO_ORGANISATION:
            return "ugna" if self.paradigm == "ugna" else "regular"
        return org


def resolve_config(network: str, size: str = "default", preset: str = "default",
                   overrides: dict | None = None) -> RunConfig:
    """RunConfig for `network` with its `size` preset, the run `preset`, then `overrides`."""
    from ugna.vpr.aggregators import AGGREGATORS

    AGGREGATORS.lookup(network)
    cfg = RunConfig(model=ModelConfig(network=network))
    data, source = component_preset("vpr", network, size)
    cfg = apply_overrides(cfg, data, source)
    path = preset_path("runs", preset)
    cfg = apply_overrides(cfg, load_yaml(path), str(path))
    cfg = apply_overrides(cfg, overrides or {}, "command line")
    if cfg.model.network != network:
        raise UgnaError(f"a preset or override changed model.network to {cfg.model.network!r}; "
                        "choose the network with --backbone")
    return cfg


def save_run_config(cfg: RunConfig, run_dir: Path) -> Path:
    """Write ``run_dir/config.yaml``: plain data with `schema_version` (atomic)."""
    doc = {"schema_version": SCHEMA_VERSION, **config_to_plain(cfg)}
    path = Path(run_dir) / CONFIG_FILE
    atomic_write_bytes(path, yaml.safe_dump(doc, sort_keys=False).encode())
    return path


def load_run_config(run_dir: str | Path) -> RunConfig:
    """The RunConfig saved in `run_dir` (refuses another schema version)."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise UgnaError(f"{run_dir} is not a VPR run directory (no {CONFIG_FILE})")
    doc = load_yaml(path)
    version = doc.pop("schema_version", None)
    if version != SCHEMA_VERSION:
        raise UgnaError(f"{path}: schema version {version!r}, this ugna reads {SCHEMA_VERSION}")
    return build_config(RunConfig, doc, source=str(path))


def with_data(cfg: RunConfig, data: str) -> RunConfig:
    """`cfg` with its dataset path replaced."""
    return replace(cfg, data=data)
