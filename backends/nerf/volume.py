"""Volume rendering (Mildenhall et al., eq. 3) and its NeRF-W extension.

Samples carry depths ``t`` (z-depth along directions with camera z = 1, see `rays`); the
distance between samples i and i+1 is ``(t[i+1] - t[i]) * |d|``, and the last interval is
infinite (1e10), so a ray's remaining transmittance lands on its last sample — the
background — as in the reference code. Weights ``w_i = T_i (1 - exp(-sigma_i delta_i))`` with
``T_i = prod_{j<i} exp(-sigma_j delta_j)`` sum to at most 1.

Depth: the median termination, the depth of the first sample at which the accumulated
weight reaches half the ray's opacity (a surface's depth even while the weights are still
spread over several depths, where the expected termination ``sum_i w_i t_i / opacity`` would
average a surface with the floaters in front of it); since ``t`` is z-depth already, this
*is* the z-depth (world units after dividing by the scene scale). Rays with opacity below
`MIN_OPACITY` report depth 0 (nothing hit). Depth is an output only: no loss uses it.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

FAR_DELTA = 1e10
MIN_OPACITY = 0.5
"""Pixels whose accumulated opacity is below this report depth 0 (nothing hit)."""


@dataclass
class Composite:
    """What compositing one batch of rays gives."""

    rgb: torch.Tensor  # [R, 3]
    weights: torch.Tensor  # [R, N] (static weights for NeRF-W)
    opacity: torch.Tensor  # [R]
    depth: torch.Tensor  # [R] z-depth, unit coordinates, 0 where opacity < MIN_OPACITY
    beta: torch.Tensor | None = None  # [R] NeRF-W uncertainty (incl. beta_min)
    transient_sigma: torch.Tensor | None = None  # [R, N]


def deltas(t: torch.Tensor, dir_norm: torch.Tensor) -> torch.Tensor:
    """Interval lengths [R, N] along rays; t [R, N], dir_norm [R]; the last is FAR_DELTA."""
    d = t[:, 1:] - t[:, :-1]
    d = torch.cat([d, torch.full_like(d[:, :1], FAR_DELTA)], dim=-1)
    return d * dir_norm[:, None]


def transmittance(optical: torch.Tensor) -> torch.Tensor:
    """T [R, N] before each sample from the optical depths sigma * delta [R, N]."""
    acc = torch.cumsum(optical, dim=-1)
    return torch.exp(-torch.cat([torch.zeros_like(acc[:, :1]), acc[:, :-1]], dim=-1))


def _depth(weights: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(opacity [R], median termination depth [R]): the first sample at which the accumulated
    weight reaches half the ray's opacity (0 where opacity < MIN_OPACITY)."""
    opacity = weights.sum(dim=-1)
    cum = torch.cumsum(weights, dim=-1)
    idx = torch.searchsorted(cum.detach().contiguous(), (0.5 * opacity)[:, None].detach())
    depth = t.gather(1, idx.clamp_max(t.shape[1] - 1))[:, 0]
    return opacity, torch.where(opacity >= MIN_OPACITY, depth, torch.zeros_like(depth))


def composite(sigma: torch.Tensor, rgb: torch.Tensor, t: torch.Tensor,
              dir_norm: torch.Tensor) -> Composite:
    """Static NeRF compositing: sigma [R, N], rgb [R, N, 3], t [R, N], dir_norm [R]."""
    optical = sigma * deltas(t, dir_norm)
    weights = transmittance(optical) * (1.0 - torch.exp(-optical))
    opacity, depth = _depth(weights, t)
    return Composite((weights[..., None] * rgb).sum(dim=1), weights, opacity, depth)


def composite_transient(sigma: torch.Tensor, rgb: torch.Tensor, sigma_t: torch.Tensor,
                        rgb_t: torch.Tensor, beta_t: torch.Tensor, t: torch.Tensor,
                        dir_norm: torch.Tensor, beta_min: float) -> Composite:
    """NeRF-W compositing of a static and a transient field along the same samples.

    sigma, sigma_t, beta_t [R, N]; rgb, rgb_t [R, N, 3]. Transmittance sees both densities;
    the colour adds both fields' weighted colours; beta is the transient-weighted beta plus
    `beta_min`. `weights` / `depth` of the result are the static field's.
    """
    dl = deltas(t, dir_norm)
    opt_s, opt_t = sigma * dl, sigma_t * dl
    trans = transmittance(opt_s + opt_t)
    w_s = trans * (1.0 - torch.exp(-opt_s))
    w_t = trans * (1.0 - torch.exp(-opt_t))
    colour = (w_s[..., None] * rgb).sum(dim=1) + (w_t[..., None] * rgb_t).sum(dim=1)
    beta = (w_t * beta_t).sum(dim=-1) + beta_min
    opacity, depth = _depth(w_s, t)
    return Composite(colour, w_s, opacity, depth, beta, sigma_t)
