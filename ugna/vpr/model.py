"""A VPR network: trunk -> feature map -> aggregator -> L2-normalised descriptor.

`VPRModel.features` returns the trunk's feature map (the UE network warps and reuses it);
`aggregate` turns a feature map into descriptors; `forward` does both. Input images are float
tensors normalised as `ugna.vpr.data` documents (ImageNet mean/std), shape [B, 3, H, W] with
(H, W) = ``cfg.image_size``.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from ugna.vpr.aggregators import Aggregator, build_aggregator
from ugna.vpr.backbones import Backbone, build_backbone
from ugna.vpr.config import ModelConfig


class VPRModel(nn.Module):
    """Trunk + aggregator. `batch_dependent`: descriptors depend on the other images of a batch."""

    def __init__(self, cfg: ModelConfig, backbone: Backbone, aggregator: Aggregator,
                 feature_hw: tuple[int, int]):
        super().__init__()
        self.cfg = cfg
        self.backbone = backbone
        self.aggregator = aggregator
        self.feature_hw = tuple(feature_hw)

    @property
    def feature_channels(self) -> int:
        return self.backbone.out_channels

    @property
    def feature_stride(self) -> int:
        return self.backbone.stride

    @property
    def batch_dependent(self) -> bool:
        return self.aggregator.batch_dependent

    @property
    def descriptor_dim(self) -> int:
        return self.cfg.descriptor_dim

    @property
    def device(self) -> torch.device:
        """Where the network's weights are (inputs go there; `ugna.devices` chose it)."""
        return next(self.parameters()).device

    def features(self, images: Tensor) -> Tensor:  # images: [B, 3, H, W] -> [B, C, h, w]
        return self.backbone(images)

    def aggregate(self, fmap: Tensor) -> Tensor:  # fmap: [B, C, h, w] -> [B, D]
        return self.aggregator(fmap)

    def forward(self, images: Tensor) -> Tensor:  # images: [B, 3, H, W] -> [B, D]
        return self.aggregate(self.features(images))


def feature_shape(backbone: Backbone, image_size: tuple[int, int]) -> tuple[int, int]:
    """(h, w) of the trunk's feature map for an input of `image_size`, by a probe forward pass."""
    was_training = backbone.training
    backbone.eval()
    with torch.no_grad():
        out = backbone(torch.zeros(1, 3, *image_size))
    backbone.train(was_training)
    return int(out.shape[-2]), int(out.shape[-1])


MEMORY_FORMAT = torch.channels_last
"""Layout of the convolution weights (and so of the feature maps): channels-last lets oneDNN
(and cuDNN under mixed precision) pick their faster kernels; the arithmetic is the same up to
float rounding. `tools/bench_vpr.py --memory-formats` compares the layouts (RESULTS.md)."""


def build_model(cfg: ModelConfig, load_weights: bool = True,
                device: torch.device | str = "cpu",
                memory_format: torch.memory_format = MEMORY_FORMAT) -> VPRModel:
    """The network `cfg` describes, on `device` (initialised on the CPU, so that a seed gives
    the same weights on every device), its convolution weights in `memory_format`;
    ``cfg.trunk.weights`` is loaded when set and `load_weights`."""
    backbone = build_backbone(cfg.trunk, load=load_weights)
    hw = feature_shape(backbone, tuple(cfg.image_size))
    model = VPRModel(cfg, backbone, build_aggregator(cfg, backbone.out_channels, hw), hw)
    return model.to(device=device, memory_format=memory_format)
