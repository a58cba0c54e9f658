"""VPR network and training configuration: every default once, on its dataclass field (no
torch imported here). Composed into a run by `ugna.run.config.RunConfig`; presets per network
in ``configs/vpr/<network>.yaml``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import ClassVar, Literal, get_args

from ugna.devices import DEFAULT_DEVICE, check_device_text
from ugna.presets import Range, require

Trunk = Literal["resnet18", "resnet50", "small"]
Stage = Literal["stem", "layer1", "layer2", "layer3", "layer4"]
TRUNKS: tuple[str, ...] = get_args(Trunk)
STAGES: tuple[str, ...] = get_args(Stage)

_check = partial(require, family="VPR config")


@dataclass(frozen=True)
class TrunkConfig:
    """The CNN trunk that produces the feature map."""

    arch: Trunk = "resnet18"
    """resnet18 | resnet50 (torchvision module names, so its weights load) | small (a fast CNN)."""
    stage: Stage = "layer3"
    """Cut the trunk after this stage (stem | layer1 | layer2 | layer3 | layer4)."""
    weights: str | None = None
    """Local weights (a torchvision-style state dict), read with torch.load(weights_only=True)."""
    train_from: Stage = "stem"
    """First trainable stage; earlier stages are frozen (weights and BatchNorm statistics)."""
    widths: tuple[int, int, int, int] = (32, 64, 128, 256)
    """Channels of layer1..layer4 of the `small` trunk (ignored by the ResNets)."""
    RANGES: ClassVar[dict[str, Range]] = {"widths": Range(1)}

    def validate(self) -> None:
        """Rules across fields (`arch` and the stages are their types' choices)."""
        _check(STAGES.index(self.train_from) <= STAGES.index(self.stage),
               f"trunk.train_from={self.train_from} lies after trunk.stage={self.stage}: "
               "nothing would train; choose an earlier train_from")
        _check(self.weights is not None or self.train_from == "stem",
               f"trunk.train_from={self.train_from} freezes randomly initialised stages; pass "
               "--weights PATH or set --train-from stem")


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
    """VPR network (the paper's "backbone"; `ugna.vpr.aggregators.AGGREGATORS`)."""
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
        from ugna.vpr.aggregators import AGGREGATORS  # the registry: the names live there

        AGGREGATORS.check(self.network, "model.network")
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
    margin: float = 0.2
    """Triplet margin on L2 distances between descriptors. The paper's 0.1 (the `paper`
    presets) fine-tunes ImageNet weights; trained from scratch on a small capture, 0.1 lets
    the hinge go silent after about three epochs (almost no triplet violates it), so the
    network ends where its first few dozen steps left it and the seed decides the result.
    0.2 was chosen on a held-out world (RESULTS.md, "Runs a user can trust")."""
    lr: float = 3e-4
    """Adam learning rate (the paper's 1e-5 assumes ImageNet weights; this trains from scratch)."""
    weight_decay: float = 1e-3
    """Adam weight decay (L2, as the paper)."""
    lr_gamma: float = 0.99
    """ExponentialLR decay per epoch."""
    patience: int = 10
    """Stop after this many epochs without a validation Recall@1 gain."""
    average: float = 0.0
    """Weight averaging: evaluate an exponential moving average of the network taken at each
    epoch's end (avg <- average x avg + (1 - average) x weights, BatchNorm statistics too;
    0 = evaluate the weights as trained). Validation, early stopping, the best checkpoint and
    the test use the average; training, mining, failure finding and the UE use the trained
    weights."""
    queries_per_epoch: int = 0
    """Train on a random subset of this many queries each epoch (0 = all)."""
    eval_batch: int = 32
    """Images per forward pass when embedding; CricaVPR's descriptors depend on it."""
    num_threads: int = 2
    """torch / faiss CPU threads (fixed: results depend on it)."""
    rank_threads: int = 0
    """torch / faiss CPU threads of each process of a distributed run (--nproc, torchrun;
    num_threads is one process's); 0 = this machine's cores / the run's processes on it."""
    device: str = DEFAULT_DEVICE
    """Torch device of the run: auto | cpu | cuda | cuda:N (auto = CUDA when available). The
    VPR and UE networks train and embed there and the run's renderer fits and renders there;
    on CUDA their forward passes run in mixed precision (ugna.devices) and results are not
    bit-reproducible."""
    time_limit_min: float = 0.0
    """Stop after the epoch that passes this many minutes of training (0 = no limit); when it
    triggers, how many epochs ran depends on the machine's speed."""
    RANGES: ClassVar[dict[str, Range]] = {
        "epochs": Range(1), "batch_queries": Range(1), "negatives": Range(1), "margin": Range(),
        "lr": Range(0, low_open=True), "weight_decay": Range(0),
        "lr_gamma": Range(0, 1, low_open=True),
        "patience": Range(1), "average": Range(0, 1, high_open=True), "queries_per_epoch": Range(0), "eval_batch": Range(1),
        "num_threads": Range(1, 256), "rank_threads": Range(0, 256), "time_limit_min": Range(0)}

    def validate(self) -> None:
        check_device_text(self.device, "train.device (--device)")
