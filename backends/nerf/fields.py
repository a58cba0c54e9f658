"""The NeRF MLP (Mildenhall et al., Fig. 7), with NeRF-W's optional inputs and transient head.

Trunk: `depth` ReLU layers of `width` on the encoded position, the encoded position
concatenated again after ``depth // 2`` layers (the paper's skip at layer 4 of 8). Density:
one linear unit on the trunk, softplus (DFNet / NeRF-W) or ReLU (Mildenhall et al.). Colour: a
linear feature of the trunk, concatenated with the encoded direction (and the appearance code
for NeRF-H), one ReLU layer of ``width // 2``, sigmoid. Transient head (NeRF-H only): the
feature and the transient code -> `transient_depth` ReLU layers of `transient_width` ->
transient density (softplus), colour (sigmoid) and uncertainty beta (softplus).

Outputs are packed in one tensor so that masked evaluation scatters once:
``[sigma, r, g, b]`` or, with the transient head, ``[sigma, r, g, b, sigma_t, r_t, g_t, b_t, beta]``.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

STATIC_CHANNELS = 4
TRANSIENT_CHANNELS = 9


@dataclass(frozen=True)
class FieldShape:
    """Sizes of one `NerfMLP`."""

    depth: int
    width: int
    pos_dim: int
    dir_dim: int
    app_dim: int = 0
    transient_dim: int = 0
    transient_depth: int = 4
    transient_width: int = 64
    density_activation: str = "softplus"


class NerfMLP(nn.Module):
    """One NeRF network (coarse or fine); see the module docstring."""

    def __init__(self, shape: FieldShape):
        super().__init__()
        self.shape = shape
        w = shape.width
        self.skip = shape.depth // 2
        self.trunk = nn.ModuleList(
            [nn.Linear(shape.pos_dim, w)]
            + [nn.Linear(w + (shape.pos_dim if i == self.skip else 0), w) for i in range(1, shape.depth)])
        self.sigma = nn.Linear(w, 1)
        self.feature = nn.Linear(w, w)
        self.colour = nn.Sequential(nn.Linear(w + shape.dir_dim + shape.app_dim, w // 2), nn.ReLU(),
                                    nn.Linear(w // 2, 3))
        self.transient = _transient_head(shape) if shape.transient_dim else None

    @property
    def channels(self) -> int:
        return TRANSIENT_CHANNELS if self.transient is not None else STATIC_CHANNELS

    def forward(self, x_enc: torch.Tensor, d_enc: torch.Tensor, app: torch.Tensor | None = None,
                transient: torch.Tensor | None = None, noise_std: float = 0.0,
                generator: torch.Generator | None = None,
                with_transient: bool = True) -> torch.Tensor:
        """x_enc [P, pos_dim], d_enc [P, dir_dim], app [P, app_dim], transient [P, transient_dim]
        -> packed outputs [P, channels] (float32); [P, 4] when `with_transient` is False.
        `noise_std` perturbs the raw density (training regulariser)."""
        h = self._trunk(x_enc)
        sigma = self._density(self.sigma(h).float(), noise_std, generator)  # [P, 1]
        feat = self.feature(h)
        colour_in = [feat, d_enc.to(feat.dtype)] + ([app.to(feat.dtype)] if self.shape.app_dim else [])
        rgb = torch.sigmoid(self.colour(torch.cat(colour_in, dim=-1)).float())
        if self.transient is None or not with_transient:
            return torch.cat([sigma, rgb], dim=-1)
        return torch.cat([sigma, rgb, self._transient(feat, transient)], dim=-1)

    def density(self, x_enc: torch.Tensor) -> torch.Tensor:
        """Static density only: x_enc [P, pos_dim] -> [P] (float32)."""
        return self._density(self.sigma(self._trunk(x_enc)).float(), 0.0, None)[:, 0]

    def _trunk(self, x_enc: torch.Tensor) -> torch.Tensor:
        h = x_enc
        for i, layer in enumerate(self.trunk):
            if i == self.skip:
                h = torch.cat([h, x_enc], dim=-1)
            h = F.relu(layer(h))
        return h

    def _density(self, raw: torch.Tensor, noise_std: float, generator) -> torch.Tensor:
        if noise_std > 0:
            raw = raw + noise_std * torch.randn(raw.shape, generator=generator)
        return F.softplus(raw) if self.shape.density_activation == "softplus" else F.relu(raw)

    def _transient(self, feat: torch.Tensor, code: torch.Tensor) -> torch.Tensor:
        body, heads = self.transient
        out = heads(body(torch.cat([feat, code.to(feat.dtype)], dim=-1))).float()  # [P, 5]
        return torch.cat([F.softplus(out[:, :1]), torch.sigmoid(out[:, 1:4]),
                          F.softplus(out[:, 4:5])], dim=-1)


def _transient_head(shape: FieldShape) -> nn.ModuleList:
    layers, width_in = [], shape.width + shape.transient_dim
    for _ in range(shape.transient_depth):
        layers += [nn.Linear(width_in, shape.transient_width), nn.ReLU()]
        width_in = shape.transient_width
    return nn.ModuleList([nn.Sequential(*layers), nn.Linear(width_in, 5)])
