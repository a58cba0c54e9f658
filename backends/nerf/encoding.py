"""Positional encoding (Mildenhall et al., eq. 4), with the raw input kept as NeRF's code does.

``gamma(p) = (p, sin(2^0 pi p), cos(2^0 pi p), ..., sin(2^(L-1) pi p), cos(2^(L-1) pi p))``
applied to each coordinate: a D-vector becomes ``D * (1 + 2 L)`` values (L = 10 on positions:
63; L = 4 on directions: 27). Always computed in float32 (bf16 would alias high frequencies).
"""
from __future__ import annotations

import math

import torch


def encoding_dim(dims: int, freqs: int) -> int:
    """Output width of `positional_encoding` for `dims` inputs and `freqs` frequencies."""
    return dims * (1 + 2 * freqs)


def positional_encoding(x: torch.Tensor, freqs: int) -> torch.Tensor:
    """x [..., D] -> [..., D * (1 + 2 * freqs)]: the input, then sin and cos per frequency."""
    x = x.float()
    if freqs == 0:
        return x
    bands = (2.0 ** torch.arange(freqs, dtype=torch.float32, device=x.device)) * math.pi  # [F]
    angles = (x[..., None, :] * bands[:, None]).flatten(-2)  # [..., F * D]
    return torch.cat([x, torch.sin(angles), torch.cos(angles)], dim=-1)


class TriPlaneEncoding(torch.nn.Module):
    """Learned features of a point from three axis-aligned feature planes (xy, xz, yz) at
    several resolutions, bilinearly interpolated and concatenated (a tri-plane factorisation
    of a feature volume, as in EG3D / TensoRF / K-Planes; here concatenated, decoded by the
    NeRF MLP). Unlike the positional encoding it has parameters, so a small MLP suffices and
    a step costs less: one ``F.grid_sample`` per level, a C++ kernel with its own backward.

    The planes span the scene's content box ``[box_min, box_max]`` (unit coordinates); points
    outside take the features of the box's border. Resolutions: `resolution`, halved per coarser
    level, `levels` in all; `features` channels per plane and level. Output width:
    ``3 * levels * features``.
    """

    def __init__(self, box_min, box_max, resolution: int, levels: int, features: int,
                 init_scale: float = 0.05):
        super().__init__()
        lo = torch.as_tensor(box_min, dtype=torch.float32)
        hi = torch.as_tensor(box_max, dtype=torch.float32)
        self.register_buffer("box_min", lo)
        self.register_buffer("box_size", (hi - lo).clamp_min(1e-6))
        self.planes = torch.nn.ParameterList(
            [torch.nn.Parameter(torch.empty(3, features, r, r).uniform_(-init_scale, init_scale))
             for r in (max(2, resolution >> k) for k in reversed(range(levels)))])
        self.dim = 3 * levels * features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [P, 3] unit coordinates -> [P, dim]."""
        from torch.nn import functional as F

        u = (x.float() - self.box_min) / self.box_size * 2.0 - 1.0  # [P, 3] in [-1, 1]
        pairs = torch.stack([u[:, [0, 1]], u[:, [0, 2]], u[:, [1, 2]]])  # [3, P, 2]
        grid = pairs[:, :, None, :]  # [3, P, 1, 2]
        feats = [F.grid_sample(p, grid, mode="bilinear", padding_mode="border",
                               align_corners=True)[..., 0] for p in self.planes]  # [3, C, P]
        return torch.cat(feats, dim=1).permute(2, 0, 1).reshape(x.shape[0], -1)
