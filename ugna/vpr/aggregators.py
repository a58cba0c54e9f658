"""Aggregators: a trunk feature map [B, C, H, W] -> an L2-normalised descriptor [B, D].

- `MixVPR` (Ali-bey et al., WACV 2023): the map is flattened to C rows of H*W values; a stack
  of Feature-Mixer blocks (LayerNorm -> Linear -> ReLU -> Linear, residual) mixes each row over
  the spatial axis; a channel projection (C -> D / out_rows) and a row projection
  (H*W -> out_rows) give the descriptor, then L2. Needs a fixed feature-map size.
- `EigenPlaces` (Berton et al., ICCV 2023; the CosPlace head): per-location L2 over channels,
  GeM with learnable p (init 3), Linear(C -> D), L2.
- `CricaVPR` (Lu et al., CVPR 2024): per image 14 tokens - one global token and GeM (after
  per-location L2) over the 2x2 and 3x3 regions of the map; a transformer encoder (2 layers,
  GELU, dropout 0.1, post-norm) attends **across the images of the batch**, separately for each
  of the 14 token positions; the 14 outputs are concatenated, projected to D and L2-normalised
  (the projection is the authors' 512-d variant). Without DINOv2 there is no CLS token: the
  global token is the same L2 + GeM pooling over the whole map, and channels are projected to
  `d_model` when they differ. The ViT's multi-scale conv adapters are not reproduced (the trunk
  is a CNN). Its descriptors depend on the other images of the batch: `batch_dependent = True`,
  so evaluation embeds with a fixed, reported batch size.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ugna.errors import UgnaError
from ugna.registry import Registry
from ugna.vpr.config import ModelConfig


class Aggregator(nn.Module):
    """Base: `batch_dependent` declares whether a descriptor depends on the rest of its batch."""

    batch_dependent: bool = False

    def forward(self, x: Tensor) -> Tensor:  # x: [B, C, H, W] -> [B, D]
        raise NotImplementedError


def gem(x: Tensor, p: Tensor, eps: float = 1e-6) -> Tensor:  # x: [B, C, H, W] -> [B, C]
    """Generalised-mean pooling over the spatial axes."""
    return x.clamp(min=eps).pow(p).mean(dim=(-2, -1)).pow(1.0 / p)


class GeM(nn.Module):
    """GeM pooling with a learnable exponent p."""

    def __init__(self, p: float = 3.0, eps: float = 1e-6):
        super().__init__()
        self.p = nn.Parameter(torch.ones(1) * p)
        self.eps = eps

    def forward(self, x: Tensor) -> Tensor:  # x: [B, C, H, W] -> [B, C]
        return gem(x, self.p, self.eps)


class FeatureMixer(nn.Module):
    """One Feature-Mixer block over the last axis (length `dim`), with a residual connection."""

    def __init__(self, dim: int, ratio: float = 1.0):
        super().__init__()
        hidden = max(1, int(dim * ratio))
        self.mix = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, hidden), nn.ReLU(),
                                 nn.Linear(hidden, dim))
        for m in self.mix.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)

    def forward(self, x: Tensor) -> Tensor:  # x: [B, C, H*W]
        return x + self.mix(x)


class MixVPR(Aggregator):
    """MixVPR: Feature-Mixer blocks, channel projection, row projection, L2."""

    def __init__(self, channels: int, feature_hw: tuple[int, int], dim: int, mix_depth: int = 4,
                 mlp_ratio: float = 1.0, out_rows: int = 2):
        super().__init__()
        self.feature_hw = tuple(feature_hw)
        hw = feature_hw[0] * feature_hw[1]
        self.mix = nn.Sequential(*[FeatureMixer(hw, mlp_ratio) for _ in range(mix_depth)])
        self.channel_proj = nn.Linear(channels, dim // out_rows)
        self.row_proj = nn.Linear(hw, out_rows)

    def forward(self, x: Tensor) -> Tensor:  # x: [B, C, H, W] -> [B, D]
        if tuple(x.shape[-2:]) != self.feature_hw:
            raise UgnaError(f"MixVPR was built for a {self.feature_hw} feature map, got "
                            f"{tuple(x.shape[-2:])}: use the model's image_size")
        x = self.mix(x.flatten(2))                        # [B, C, HW]
        x = self.channel_proj(x.transpose(1, 2))          # [B, HW, D/rows]
        x = self.row_proj(x.transpose(1, 2))              # [B, D/rows, rows]
        return F.normalize(x.flatten(1), p=2, dim=-1)


class EigenPlaces(Aggregator):
    """EigenPlaces head: per-location L2, GeM, Linear, L2."""

    def __init__(self, channels: int, dim: int, gem_p: float = 3.0):
        super().__init__()
        self.gem = GeM(gem_p)
        self.fc = nn.Linear(channels, dim)

    def forward(self, x: Tensor) -> Tensor:  # x: [B, C, H, W] -> [B, D]
        x = self.gem(F.normalize(x, p=2, dim=1))
        return F.normalize(self.fc(x), p=2, dim=-1)


def region_bounds(n: int, parts: int) -> list[tuple[int, int]]:
    """Split range(n) into `parts` near-equal consecutive pieces (16, 3 -> 0:5, 5:11, 11:16)."""
    cuts = [round(i * n / parts) for i in range(parts + 1)]
    return list(zip(cuts[:-1], cuts[1:]))


def region_tokens(x: Tensor, pool: nn.Module) -> Tensor:  # x: [B, C, H, W] -> [B, 14, C]
    """Global token + pooled 2x2 and 3x3 regions of the per-location-L2-normalised map."""
    x = F.normalize(x, p=2, dim=1)
    tokens = [pool(x)]
    for parts in (2, 3):
        for r0, r1 in region_bounds(x.shape[-2], parts):
            for c0, c1 in region_bounds(x.shape[-1], parts):
                tokens.append(pool(x[..., r0:r1, c0:c1]))
    return torch.stack(tokens, dim=1)


class CricaVPR(Aggregator):
    """CricaVPR: 14 pooled tokens per image, a cross-image transformer encoder, Linear, L2."""

    batch_dependent = True
    n_tokens = 14

    def __init__(self, channels: int, feature_hw: tuple[int, int], dim: int, d_model: int = 256,
                 heads: int = 8, layers: int = 2, ffn: int = 1024, dropout: float = 0.1,
                 gem_p: float = 3.0):
        super().__init__()
        if min(feature_hw) < 3:
            raise UgnaError(f"CricaVPR pools 3x3 regions but the feature map is {feature_hw}: "
                            "raise image_size or cut the trunk at an earlier stage")
        self.pool = GeM(gem_p)
        self.proj = nn.Identity() if channels == d_model else nn.Linear(channels, d_model)
        layer = nn.TransformerEncoderLayer(d_model, heads, dim_feedforward=ffn, dropout=dropout,
                                           activation="gelu", batch_first=False)
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.linear = nn.Linear(self.n_tokens * d_model, dim)

    def forward(self, x: Tensor) -> Tensor:  # x: [B, C, H, W] -> [B, D]
        tokens = self.proj(region_tokens(x, self.pool))   # [B, 14, d]
        # batch_first=False reads [B, 14, d] as (sequence = the B images, batch = 14 positions):
        # each token position attends across the images of the batch.
        tokens = self.encoder(tokens)                     # [B, 14, d]
        return F.normalize(self.linear(tokens.flatten(1)), p=2, dim=-1)


def build_aggregator(cfg: ModelConfig, channels: int, feature_hw: tuple[int, int]) -> Aggregator:
    """The aggregator of `cfg.network` for a [channels, *feature_hw] feature map."""
    return AGGREGATORS.lookup(cfg.network)(cfg, channels, feature_hw)


def _mixvpr(cfg: ModelConfig, channels: int, feature_hw: tuple[int, int]) -> Aggregator:
    m = cfg.mixvpr
    return MixVPR(channels, feature_hw, cfg.descriptor_dim, m.mix_depth, m.mlp_ratio, m.out_rows)


def _eigenplaces(cfg: ModelConfig, channels: int, feature_hw: tuple[int, int]) -> Aggregator:
    return EigenPlaces(channels, cfg.descriptor_dim, cfg.eigenplaces.gem_p)


def _cricavpr(cfg: ModelConfig, channels: int, feature_hw: tuple[int, int]) -> Aggregator:
    c = cfg.cricavpr
    return CricaVPR(channels, feature_hw, cfg.descriptor_dim, c.d_model, c.heads, c.layers,
                    c.ffn, c.dropout, c.gem_p)


AGGREGATORS = Registry("VPR network", [("mixvpr", _mixvpr), ("eigenplaces", _eigenplaces),
                                       ("cricavpr", _cricavpr)])
"""The VPR networks (the paper's "backbones") by name -> the builder of their aggregator."""
