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
