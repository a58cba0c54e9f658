"""`SceneModel`: everything one scene's NeRF learns — coarse and fine networks, the NeRF-H
histogram codes, the occupancy grid — plus the scene's normalisation (plain data)."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from backends.nerf.appearance import HistogramCodes
from backends.nerf.encoding import TriPlaneEncoding, encoding_dim, positional_encoding
from backends.nerf.fields import FieldShape, NerfMLP, mlp_dtype
from backends.nerf.occupancy import OccupancyGrid
from backends.nerf.scene import SceneFrame


@dataclass(frozen=True)
class HistogramSpec:
    """NeRF-H's histogram codes: bins, vocabulary, code widths per bin, transient head size."""

    bins: int
    vocab: int
    app_per_bin: int
    transient_per_bin: int
    transient_depth: int
    transient_width: int


class FrequencyEncoding(nn.Module):
    """NeRF's positional encoding of positions (no parameters)."""

    def __init__(self, freqs: int):
        super().__init__()
        self.freqs = freqs
        self.dim = encoding_dim(3, freqs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return positional_encoding(x, self.freqs)


def point_encoding(cfg, frame: SceneFrame) -> nn.Module:
    """The position encoding of one network (`NerfConfig.encoding`): NeRF's positional
    encoding, or learned tri-plane features over the scene's content box; one module per
    network."""
    if cfg.encoding == "triplane":
        return TriPlaneEncoding(frame.box_min, frame.box_max, cfg.plane_resolution,
                                cfg.plane_levels, cfg.plane_features)
    return FrequencyEncoding(cfg.pos_freqs)


class SceneModel(nn.Module):
    """Coarse + fine NeRF of one scene (NeRF-H: + histogram codes, transient head on the fine)."""

    def __init__(self, cfg, frame: SceneFrame, histogram: HistogramSpec | None = None):
        super().__init__()
        self.frame = frame
        self.dir_freqs = cfg.dir_freqs
        self.encoders = nn.ModuleDict({"coarse": point_encoding(cfg, frame),
                                       "fine": point_encoding(cfg, frame)})
        base = dict(depth=cfg.depth, width=cfg.width, pos_dim=self.encoders["coarse"].dim,
                    dir_dim=encoding_dim(3, cfg.dir_freqs),
                    density_activation=cfg.density_activation,
                    density_bias_init=cfg.density_bias_init)
        self.coarse = NerfMLP(FieldShape(**base))
        self.codes = None
        fine = FieldShape(**base)
        if histogram is not None:
            h = histogram
            self.codes = HistogramCodes(h.bins, h.vocab, h.app_per_bin, h.transient_per_bin)
            fine = FieldShape(**base, app_dim=self.codes.app_dim,
                              transient_dim=self.codes.transient_dim,
                              transient_depth=h.transient_depth, transient_width=h.transient_width)
        self.fine = NerfMLP(fine)
        self.grid = (OccupancyGrid(frame.box_min, frame.box_max, cfg.grid_resolution,
                                   cfg.grid_threshold, seeded=cfg.grid_seed != "off")
                     if cfg.occupancy_grid else None)
        self.register_buffer("mean_app", torch.zeros(self.codes.app_dim if self.codes else 0))

    def encode_points(self, x: torch.Tensor, which: str = "coarse") -> torch.Tensor:
        """Unit-coordinate points [P, 3] -> encoded [P, pos_dim] for the `which` network."""
        return self.encoders[which](x)

    def encode_dirs(self, d: torch.Tensor) -> torch.Tensor:
        """Ray directions [R, 3] (any length) -> encoded unit directions [R, dir_dim]."""
        return positional_encoding(d / d.norm(dim=-1, keepdim=True), self.dir_freqs)

    @torch.no_grad()
    def coarse_density(self, x: torch.Tensor, precision: str = "fp32") -> torch.Tensor:
        """Coarse density at points [P, 3] -> [P] (for the occupancy grid), the MLP in
        `precision` ("fp32" | "bf16" | "fp16")."""
        x_enc = self.encode_points(x)
        dtype = mlp_dtype(precision)
        with torch.autocast(x.device.type, dtype=dtype or torch.bfloat16,
                            enabled=dtype is not None):
            return self.coarse.density(x_enc.to(dtype) if dtype else x_enc)
