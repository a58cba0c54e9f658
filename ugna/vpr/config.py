"""VPR run configuration: every default once, on its dataclass field (no torch imported here).

Resolution order of a training run (later wins):

1. the dataclass defaults below;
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

from ugna.errors import UgnaError
from ugna.ue.config import UEConfig
from ugna.presets import (Range, apply_overrides, build_config, config_dir, config_to_plain,
                          load_yaml, preset_path)

SCHEMA_VERSION = 1
NETWORKS = ("mixvpr", "eigenplaces", "cricavpr")
TRUNKS = ("resnet18", "resnet50", "small")
STAGES = ("stem", "layer1", "layer2", "layer3", "layer4")
CONFIG_FILE = "config.yaml"


@dataclass(frozen=True)
class TrunkConfig:
    """The CNN trunk that produces the feature map."""

    arch: str = "resnet18"
    """resnet18 | resnet50 (torchvision module names, so its weights load) | small (a fast CNN)."""
    stage: str = "layer3"
    """Cut the trunk after this stage (stem | layer1 | layer2 | layer3 | layer4)."""
    weights: str | None = None
    """Local weights (a torchvision-style state dict), read with torch.load(weights_only=True)."""
    train_from: str = "stem"
    """First trainable stage; earlier stages are frozen (weights and BatchNorm statistics)."""
    widths: tuple[int, ...] = (32, 64, 128, 256)
    """Channels of layer1..layer4 of the `small` trunk (ignored by the ResNets)."""
    RANGES: ClassVar[dict[str, Range]] = {"widths": Range(1)}

    def validate(self) -> None:
        _check(self.arch in TRUNKS, f"trunk.arch must be one of {TRUNKS}, got {self.arch!r}")
        for key in ("stage", "train_from"):
            _check(getattr(self, key) in STAGES,
                   f"trunk.{key} must be one of {STAGES}, got {getattr(self, key)!r}")
        _check(STAGES.index(self.train_from) <= STAGES.index(self.stage),
               f"trunk.train_from={self.train_from} lies after trunk.stage={self.stage}: "
               "nothing would train; choose an earlier train_from")
        _check(self.weights is not None or self.train_from == "stem",
               f"trunk.train_from={self.train_from} freezes randomly initialised stages; pass "
               "--weights PATH or set --train-from stem")
        _check(len(self.widths) == 4 and min(self.widths) > 0,
               f"trunk.widths needs 4 positive channel counts, got {self.widths}")


@dataclass(frozen=True)
class MixVPRConfig:
    """MixVPR (Ali-bey et al. 2023): Feature-Mixer blocks, channel and row projections."""

    mix_depth: int = 4
    """Number of Feature-Mixer blocks over the flattened spatial axis."""
    mlp_ratio: float = 1.0
    """Hidden width of each Feature-Mixer MLP relative to H*W."""
    out_rows: int = 2
    """Row projection size; channel projection = descriptor_dim / out_rows."""
    RANGES: ClassVar[dict[str, Range]] = {
        "mix_depth": Range(0), "mlp_ratio": Range(0, low_open=True), "out_rows": Range(1)}


@dataclass(frozen=True)
class EigenPlacesConfig:
    """EigenPlaces (Berton et al. 2023): per-location L2, GeM, FC, L2."""

    gem_p: float = 3.0
    """Initial GeM exponent (learnable)."""
    RANGES: ClassVar[dict[str, Range]] = {"gem_p": Range(0, low_open=True)}


@dataclass(frozen=True)
class CricaVPRConfig:
    """CricaVPR (Lu et al. 2024): 14 pooled tokens per image, a transformer across the batch."""

    d_model: int = 256
    """Token width of the cross-image encoder (trunk channels are projected to it if different)."""
    heads: int = 8
    """Attention heads of the cross-image encoder."""
    layers: int = 2
    """Transformer encoder layers (the paper: 2)."""
    ffn: int = 1024
    """Feed-forward width of each encoder layer."""
    dropout: float = 0.1
    """Dropout inside the encoder (the paper: 0.1)."""
    gem_p: float = 3.0
    """Initial GeM exponent of the region pooling (learnable)."""
    RANGES: ClassVar[dict[str, Range]] = {
        "d_model": Range(1), "heads": Range(1), "layers": Range(1), "ffn": Range(1),
        "dropout": Range(0, 1, high_open=True), "gem_p": Range(0, low_open=True)}


@dataclass(frozen=True)
class ModelConfig:
    """A VPR network: trunk -> feature map -> aggregator -> L2-normalised descriptor."""

    network: str = "mixvpr"
    """VPR network (the paper's "backbone"): mixvpr | eigenplaces | cricavpr."""
    trunk: TrunkConfig = field(default_factory=TrunkConfig)
    """The CNN trunk."""
    image_size: tuple[int, int] = (96, 128)
    """Network input (height, width) in pixels; frames are resized to it."""
    descriptor_dim: int = 512
    """Descriptor dimension (the paper: 512 for every network)."""
    mixvpr: MixVPRConfig = field(default_factory=MixVPRConfig)
    """MixVPR aggregator settings (used when network = mixvpr)."""
    eigenplaces: EigenPlacesConfig = field(default_factory=EigenPlacesConfig)
    """EigenPlaces aggregator settings (used when network = eigenplaces)."""
    cricavpr: CricaVPRConfig = field(default_factory=CricaVPRConfig)
    """CricaVPR aggregator settings (used when network = cricavpr)."""
    RANGES: ClassVar[dict[str, Range]] = {"image_size": Range(16, 4096), "descriptor_dim": Range(1)}

    def validate(self) -> None:
        _check(self.network in NETWORKS, f"unknown VPR network {self.network!r}; known: "
               f"{', '.join(NETWORKS)}")
        _check(min(self.image_size) >= 16, f"image_size must be >= 16 px, got {self.image_size}")
        _check(self.descriptor_dim > 0, "descriptor_dim must be positive")
        if self.network == "mixvpr":
            _check(self.descriptor_dim % self.mixvpr.out_rows == 0,
                   f"descriptor_dim={self.descriptor_dim} must be divisible by "
                   f"mixvpr.out_rows={self.mixvpr.out_rows}")
        if self.network == "cricavpr":
            _check(self.cricavpr.d_model % self.cricavpr.heads == 0,
                   "cricavpr.d_model must be divisible by cricavpr.heads")


@dataclass(frozen=True)
class TrainConfig:
    """Triplet training with hard-negative mining (paper section III-C)."""

    epochs: int = 30
    """Maximum number of epochs."""
    batch_queries: int = 8
    """Training queries per optimiser step (the paper: 8)."""
    negatives: int = 10
    """Hardest negatives per query that violate the margin (the paper: 10)."""
    margin: float = 0.1
    """Triplet margin on L2 distances between descriptors (the paper: 0.1)."""
    lr: float = 3e-4
    """Adam learning rate (the paper's 1e-5 assumes ImageNet weights; this trains from scratch)."""
    weight_decay: float = 1e-3
    """Adam weight decay (L2, as the paper)."""
    lr_gamma: float = 0.99
    """ExponentialLR decay per epoch."""
    patience: int = 10
    """Stop after this many epochs without a validation Recall@1 gain."""
    queries_per_epoch: int = 0
    """Train on a random subset of this many queries each epoch (0 = all)."""
    eval_batch: int = 32
    """Images per forward pass when embedding; CricaVPR's descriptors depend on it."""
    num_threads: int = 2
    """torch / faiss CPU threads (fixed: results depend on it)."""
    time_limit_min: float = 0.0
    """Stop after the epoch that passes this many minutes of training (0 = no limit); when it
    triggers, how many epochs ran depends on the machine's speed."""
    RANGES: ClassVar[dict[str, Range]] = {
        "epochs": Range(1), "batch_queries": Range(1), "negatives": Range(1), "margin": Range(),
        "lr": Range(0, low_open=True), "weight_decay": Range(0),
        "lr_gamma": Range(0, 1, low_open=True),
        "patience": Range(1), "queries_per_epoch": Range(0), "eval_batch": Range(1),
        "num_threads": Range(1, 256), "time_limit_min": Range(0)}

    def validate(self) -> None:
        _check(self.epochs >= 1, "train.epochs must be >= 1")
        _check(self.batch_queries >= 1 and self.negatives >= 1 and self.eval_batch >= 1,
               "train.batch_queries, train.negatives and train.eval_batch must be >= 1")
        _check(self.patience >= 1, "train.patience must be >= 1")
        _check(self.num_threads >= 1, "train.num_threads must be >= 1")


ORGANISATIONS = ("auto", "regular", "ugna", "ugna-literal")
"""auto plus the names of `ugna.organisation.ORGANISATIONS` (a test keeps them in step)."""
SELECTIONS = ("ue", "random")


@dataclass(frozen=True)
class CandidateConfig:
    """Candidate poses around a failing query (paper section III-C), in the query camera's own
    axes (x right, y down, z forward); distances are multiples of the dataset's positive radius
    ``pos_dist`` so that one setting fits every dataset (the embedded world: 6 m)."""

    lateral: float = 0.4
    """Sideways offset drawn uniformly in +-lateral x pos_dist."""
    forward: float = 0.4
    """Offset along the viewing direction, uniformly in +-forward x pos_dist."""
    vertical: float = 0.02
    """Up/down offset, uniformly in +-vertical x pos_dist."""
    yaw_deg: float = 45.0
    """Turn left/right, uniformly in +-yaw_deg degrees."""
    pitch_deg: float = 3.0
    """Tilt up/down, uniformly in +-pitch_deg degrees."""
    roll_deg: float = 2.0
    """Roll, uniformly in +-roll_deg degrees."""
    max_from_train: float = 0.5
    """Valid region: a candidate's centre must lie within max_from_train x pos_dist of a real
    training camera of its scene (drawn again until it does)."""
    RANGES: ClassVar[dict[str, Range]] = {
        **{k: Range(0)
           for k in ("lateral", "forward", "vertical", "yaw_deg", "pitch_deg", "roll_deg")},
        "max_from_train": Range(0, low_open=True)}

    def validate(self) -> None:
        for key in ("lateral", "forward", "vertical", "yaw_deg", "pitch_deg", "roll_deg"):
            _check(getattr(self, key) >= 0, f"synthesis.candidates.{key} must be >= 0")
        _check(self.max_from_train > 0, "synthesis.candidates.max_from_train must be > 0")


@dataclass(frozen=True)
class SynthesisConfig:
    """View synthesis during training: renderer, budget, candidate selection, organisation."""

    renderer: str = "nerf-h"
    """Synthesis backend (`ugna renderers` lists them); fitted on the real training frames
    once and cached (see renderer_dir)."""
    renderer_preset: str = "default"
    """Preset of the renderer (configs/renderers/NAME.yaml)."""
    renderer_dir: str = ""
    """Where the fitted renderer is kept ('' = $UGNA_CACHE or ~/.cache/ugna, under
    renderers/, keyed by the dataset path; reused by later runs on the same data)."""
    organisation: str = "auto"
    """Data organisation: regular (real queries vs the real database plus the synthetic views)
    | ugna (every real training image is a query; the database holds only synthetic views -
    renders at the training poses plus the paradigm's views - drawn in another session's
    appearance; no query is paired with a view of its own pose or, nearby, of its own session)
    | ugna-literal (the paper read literally: the same, every view in its own frame's
    appearance, no pair excluded) | auto (ugna for the ugna paradigm, else regular)."""
    failures: int = 20
    """Failing queries handled per epoch; the per-epoch synthetic budget of every paradigm is
    failures x K views (fewer failures: some are used more than once; none: random queries)."""
    M: int = 20
    """Candidate poses sampled per failure (the paper's best: 20)."""
    K: int = 3
    """Most uncertain candidates rendered per failure (the paper: 3)."""
    selection: str = "ue"
    """ue (rank the M candidates by the UE network's uncertainty) | random (the paper's
    'without UE' ablation: K of the M at random)."""
    retain: bool = False
    """Keep earlier epochs' synthetic views (the paper's Table II: not keeping them is as good)."""
    ue_epoch: int = 1
    """The UE network is trained after this epoch, against a frozen copy of the VPR network of
    that moment (cached in RUN_DIR/ue; the first failures are handled after the same epoch)."""
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    """How candidate poses are drawn around a failure."""
    RANGES: ClassVar[dict[str, Range]] = {k: Range(1) for k in ("failures", "M", "K", "ue_epoch")}

    def validate(self) -> None:
        _check(self.organisation in ORGANISATIONS,
               f"synthesis.organisation must be one of {ORGANISATIONS}, got {self.organisation!r}")
        _check(self.selection in SELECTIONS,
               f"synthesis.selection must be one of {SELECTIONS}, got {self.selection!r}")
        _check(self.failures >= 1 and self.M >= 1 and self.K >= 1,
               "synthesis.failures, synthesis.M and synthesis.K must be >= 1")
        _check(self.K <= self.M, f"synthesis.K={self.K} exceeds synthesis.M={self.M}: cannot "
               "select more candidates than are sampled")
        _check(self.ue_epoch >= 1, "synthesis.ue_epoch must be >= 1")
        self.candidates.validate()

    @property
    def budget(self) -> int:
        """Synthetic views each paradigm adds per epoch (failures x K)."""
        return self.failures * self.K


@dataclass(frozen=True)
class RunConfig:
    """One training run: data, paradigm, network, optimisation, seed."""

    paradigm: str = "ugna"
    """Training paradigm: regular | yu | zhou | chen | feldmann | ugna (see ugna.paradigms)."""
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

    def organisation(self) -> str:
        """The data organisation in effect (resolves ``auto``)."""
        org = self.synthesis.organisation
        if org == "auto":
            return "ugna" if self.paradigm == "ugna" else "regular"
        return org


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise UgnaError(f"VPR config: {message}")


def network_presets(network: str) -> list[str]:
    """Preset names in ``configs/vpr/<network>.yaml``."""
    path = config_dir() / "vpr" / f"{network}.yaml"
    return sorted({"default", *(load_yaml(path) if path.is_file() else {})})


def resolve_config(network: str, size: str = "default", preset: str = "default",
                   overrides: dict | None = None) -> RunConfig:
    """RunConfig for `network` with its `size` preset, the run `preset`, then `overrides`."""
    if network not in NETWORKS:
        raise UgnaError(f"unknown VPR network {network!r}; known: {', '.join(NETWORKS)}")
    cfg = RunConfig(model=ModelConfig(network=network))
    data, source = _network_preset(network, size)
    cfg = apply_overrides(cfg, data, source)
    path = preset_path("runs", preset)
    cfg = apply_overrides(cfg, load_yaml(path), str(path))
    cfg = apply_overrides(cfg, overrides or {}, "command line")
    if cfg.model.network != network:
        raise UgnaError(f"a preset or override changed model.network to {cfg.model.network!r}; "
                        "choose the network with --backbone")
    return cfg


def _network_preset(network: str, size: str) -> tuple[dict, str]:
    """Overrides of preset `size` in ``configs/vpr/<network>.yaml`` (``default`` may be absent)."""
    path = config_dir() / "vpr" / f"{network}.yaml"
    presets = load_yaml(path) if path.is_file() else {}
    if size not in presets:
        if size == "default":
            return {}, str(path)
        raise UgnaError(f"{path}: unknown {network} preset {size!r}; known: "
                        f"{', '.join(network_presets(network))}")
    data = presets[size] or {}
    if not isinstance(data, dict):
        raise UgnaError(f"{path}: preset {size!r} must be a mapping of RunConfig keys")
    return data, f"{path} [{size}]"


def save_run_config(cfg: RunConfig, run_dir: Path) -> Path:
    """Write ``run_dir/config.yaml``: plain data with `schema_version` (atomic)."""
    from ugna.data.imageio import atomic_write_bytes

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
