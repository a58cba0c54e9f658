"""UE configuration: every default once, on its dataclass field (no torch imported here).

Resolution (later wins): the dataclass defaults; a preset ``configs/ue/<size>.yaml`` (``default``
is the dataclass defaults sized for a 2-core CPU, ``quick`` a few-second version for tests and
smoke runs); overrides (e.g. from the command line). See `resolve_ue_config`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ugna.presets import Range, load_preset



@dataclass(frozen=True)
class UEConfig:
    """The uncertainty-estimation network (paper section III-A) and its self-supervised training
    (section III-B)."""

    # -- references and geometry ------------------------------------------------------------
    references: int = 5
    """N: reference frames per candidate, the N nearest real training frames (the paper: 5)."""
    rotation_weight: float = 0.25
    """Reference ranking distance = centre distance + this x scene_scale x (viewing angle / pi)."""
    plane_depth: float = 0.0
    """Depth (world units) of the fronto-parallel plane the warp assumes in front of the
    candidate; 0 = auto: the median camera-z depth of the store's ``sparse_points.npz`` seen by
    the training cameras, else `depth_fallback` x scene_scale."""
    depth_fallback: float = 2.5
    """Plane depth in units of scene_scale when the store has no sparse points (2.5 x pos_dist:
    15 m in the embedded world, whose street facades and ends lie 8-40 m ahead)."""
    scene_scale: float = 0.0
    """World units that relative translations are divided by before encoding; 0 = the
    dataset's positive radius ``pos_dist``."""
    far_references: float = 0.25
    """Share of training samples whose N references are taken further down the target's
    distance ranking (skip 1..2N nearest), so that the network also learns from poorly covered
    views, as candidates metres away from a failure are; 0 = always the N nearest."""

    # -- network ----------------------------------------------------------------------------
    pe_frequencies: int = 6
    """Positional-encoding frequencies of the relative translation: sin/cos(2^k pi t),
    k = 0..L-1, i.e. {1, 2, ..., 32} pi for L = 6 (the paper's {2..64} shifted down one octave
    because translations are scale-normalised), plus the raw input."""
    feat_width: int = 128
    """Width of MLP_feat and of its per-reference outputs f and w (the paper: 128)."""
    image_feature_width: int = 256
    """Width of the image feature: Dropout + Linear((C+1) h w -> this) of a warped reference map."""
    out_width: int = 256
    """Width of MLP_out's residual blocks (the paper: 256)."""
    dropout: float = 0.2
    """Dropout on the flattened warped feature map (the paper: 0.2)."""
    logvar_clamp: float = 5.0
    """Range +-c of the predicted log-variance around the labels' own per-dimension
    log-variance (the output is standardised, `UENetwork.init_output`), as c tanh(x / c), a
    smooth clamp (the paper: +-5, applied to the raw log-variance; raw, it would bind here:
    the labels' logit variance is ~e^-5..e^-6 for 64..512-d descriptors)."""
    eps: float = 1e-4
    """y = clamp((d + 1) / 2, eps, 1 - eps): the descriptor mapped into (0, 1), in training and
    scoring."""
    train_from: str = "last"
    """First trainable stage of the encoder (a copy of the VPR trunk); earlier stages are frozen.
    A stage name (stem | layer1 .. layer4) or ``last`` (only the trunk's final stage trains)."""

    # -- training ---------------------------------------------------------------------------
    epochs: int = 5
    """Training epochs over the real training frames (~20 s for 280 frames at 48x64 on 2 cores
    with the ResNet-18 trunk). Chosen on the validation split (RESULTS.md, "UE network"): on
    280 targets the network overfits with more epochs (held-out R^2 of mu 0.13 after 4 epochs,
    0.04 after 10)."""
    batch_size: int = 16
    """Target frames per optimiser step (each brings its N references)."""
    lr: float = 1e-3
    """Adam learning rate. The released code's 1e-4 (the paper's text: 1e-5) assumes many GPU
    epochs; 1e-3 is a choice for freshly initialised MLPs on a ~10-epoch CPU budget."""
    lr_gamma: float = 0.999
    """ExponentialLR decay per epoch (the paper: 0.999)."""
    colour_jitter: float = 0.1
    """Brightness, contrast and saturation jitter of reference images in training (+-10%)."""
    label_batch: int = 32
    """Images per forward pass of the frozen VPR network for the labels (CricaVPR's descriptors
    depend on it; keep it equal to the VPR run's eval_batch)."""

    # -- scoring ----------------------------------------------------------------------------
    uncertainty: str = "delta"
    """Candidate uncertainty scalar: mean over the D dims of std(sigmoid(X)), X ~ N(mu, s2),
    by the delta method (sigmoid'(mu) s; deterministic) or by `mc_samples` Monte-Carlo draws."""
    mc_samples: int = 100
    """Monte-Carlo draws per candidate when uncertainty = mc (the released code: 100)."""
    score_batch: int = 256
    """Candidates per forward pass when scoring."""

    # -- reproducibility --------------------------------------------------------------------
    seed: int = 0
    """Seed of the initialisation, shuffling, reference choice, jitter, dropout and MC draws."""
    threads: int = 2
    """torch CPU threads while training and scoring (results depend on it)."""
    RANGES: ClassVar[dict[str, Range]] = {
        "references": Range(2),  # a variance over references needs two
        "rotation_weight": Range(0), "plane_depth": Range(0), "scene_scale": Range(0),
        "depth_fallback": Range(0, low_open=True), "far_references": Range(0, 1),
        "pe_frequencies": Range(0), "feat_width": Range(1), "image_feature_width": Range(1),
        "out_width": Range(1), "dropout": Range(0, 1, high_open=True),
        "logvar_clamp": Range(0, low_open=True), "eps": Range(0, 0.5, True, True),
        "epochs": Range(1), "batch_size": Range(1), "label_batch": Range(1),
        "lr": Range(0, low_open=True), "lr_gamma": Range(0, 1, low_open=True),
        "colour_jitter": Range(0, 1, high_open=True), "mc_samples": Range(2),
        "score_batch": Range(1), "threads": Range(1, 256)}

    def validate(self) -> None:
        """The registered uncertainty method (each field's own bounds are its `RANGES`)."""
        from ugna.ue.loss import UNCERTAINTY_METHODS  # the registry: the names live there

        UNCERTAINTY_METHODS.check(self.uncertainty, "ue.uncertainty")


def resolve_ue_config(size: str = "default", overrides: dict | None = None) -> UEConfig:
    """UEConfig with preset `size` (``configs/ue/<size>.yaml``, or a YAML path), then `overrides`."""
    return load_preset(UEConfig, "ue", size, overrides=overrides)
