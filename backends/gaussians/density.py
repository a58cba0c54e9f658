"""Adaptive density control (Kerbl et al. 2023, sec. 5.2): clone small Gaussians and split
large ones where the view-space positional gradient is high, prune transparent and oversized
ones, reset opacities periodically. The Adam moments of kept Gaussians are carried over; new
Gaussians start with zero moments."""
from __future__ import annotations

import math

import torch
from torch import Tensor

from backends.gaussians.model import Gaussians, quat_to_rotmat

SPLIT_SHRINK = 1.6
"""A split Gaussian's two children have its scale / 1.6 (paper)."""
RESET_OPACITY = 0.01


class DensityStats:
    """Running mean of each Gaussian's view-space (NDC) positional gradient norm."""

    def __init__(self, n: int, device: torch.device | str = "cpu"):
        self.grad = torch.zeros(n, device=device)
        self.count = torch.zeros(n, device=device)

    def add(self, means2d_grad: Tensor, ids: Tensor, radii: Tensor, width: int, height: int):
        """means2d_grad [M, 2] (pixels) of the visible Gaussians `ids` [M] with radii [M]."""
        seen = radii > 0
        ndc = means2d_grad[seen] * means2d_grad.new_tensor([0.5 * width, 0.5 * height])
        self.grad.index_add_(0, ids[seen], ndc.norm(dim=-1))
        self.count.index_add_(0, ids[seen], self.count.new_ones(int(seen.sum())))

    def mean(self) -> Tensor:
        return self.grad / self.count.clamp_min(1)


class DensityStrategy:
    """Adaptive density control as one object, its state inside (as gsplat's
    ``DefaultStrategy``): the gradient statistics, the schedule and the split generator.

    Per iteration: `step_pre_backward` before ``loss.backward()`` (keep the view-space means'
    gradient), `step_post_backward` once the optimiser has stepped (accumulate the statistics;
    densify and prune every ``densify_every`` iterations from ``densify_from`` to
    ``densify_until``, reset opacities every ``opacity_reset_every``); it returns the Gaussians
    to go on with (the same object, or a rebuilt one with `opt` updated to match)."""

    def __init__(self, cfg, extent: float, n: int, device: torch.device | str,
                 generator: torch.Generator):
        self.cfg, self.extent, self.generator = cfg, extent, generator
        self.stats = DensityStats(n, device)

    def step_pre_backward(self, out: dict) -> None:
        out["means2d"].retain_grad()

    def step_post_backward(self, g: Gaussians, opt: torch.optim.Optimizer, out: dict, it: int,
                           width: int, height: int) -> Gaussians:
        cfg, step = self.cfg, it + 1
        if step <= cfg.densify_until:
            grad = out["means2d"].grad
            if grad is not None:
                self.stats.add(grad, out["ids"], out["radii"], width, height)
            if step >= cfg.densify_from and step % cfg.densify_every == 0:
                g = densify_and_prune(g, opt, self.stats, cfg.densify_grad,
                                      cfg.percent_dense * self.extent, cfg.max_gaussians,
                                      cfg.prune_opacity, cfg.prune_extent * self.extent,
                                      self.generator)
                self.stats = DensityStats(g.n, g.means.device)
            if cfg.opacity_reset_every and step % cfg.opacity_reset_every == 0:
                reset_opacity(g, opt)
        if self.stats.grad.shape[0] != g.n:
            self.stats = DensityStats(g.n, g.means.device)
        return g


def rebuild(g: Gaussians, opt: torch.optim.Optimizer, keep: Tensor,
            extra: dict[str, Tensor]) -> Gaussians:
    """Gaussians `keep` [K] of `g` followed by the rows `extra` (same keys as g's tensors);
    `opt`'s parameters and Adam moments are replaced to match."""
    new = {}
    for group in opt.param_groups:
        name, old = group["name"], group["params"][0]
        data = torch.cat([old.detach()[keep], extra[name]]).requires_grad_(True)
        state = opt.state.pop(old, None)
        if state:
            n_new = len(extra[name])
            for k in ("exp_avg", "exp_avg_sq"):
                zeros = state[k].new_zeros(n_new, *state[k].shape[1:])
                state[k] = torch.cat([state[k][keep], zeros])
            opt.state[data] = state
        group["params"] = [data]
        new[name] = data
    return Gaussians(**new)


def densify_and_prune(g: Gaussians, opt, stats: DensityStats, grad_threshold: float,
                      dense_size: float, max_gaussians: int, min_opacity: float,
                      max_size: float | None, generator: torch.Generator) -> Gaussians:
    """One densification step; `dense_size` (world units) separates clone from split,
    `max_size` (or None) prunes oversized Gaussians."""
    with torch.no_grad():
        grow = stats.mean() >= grad_threshold
        room = max(0, max_gaussians - g.n)
        if int(grow.sum()) > room:  # keep the highest gradients within the budget
            top = torch.topk(stats.mean(), room).indices
            grow = torch.zeros_like(grow)
            grow[top] = True
        big = g.scales().max(1).values > dense_size
        clone, split = grow & ~big, grow & big
        extra = _clone_rows(g, clone)
        children = _split_rows(g, split, generator)
        extra = {k: torch.cat([extra[k], children[k]]) for k in extra}
        drop = split | (g.opacities() < min_opacity)
        if max_size is not None:
            drop |= g.scales().max(1).values > max_size
        kept = torch.nonzero(~drop).squeeze(1)
        ex_op = torch.sigmoid(extra["opacity_logits"])
        ex_keep = ex_op >= min_opacity
        extra = {k: v[ex_keep] for k, v in extra.items()}
    return rebuild(g, opt, kept, extra)


def _clone_rows(g: Gaussians, mask: Tensor) -> dict[str, Tensor]:
    return {k: v.detach()[mask] for k, v in g.tensors().items()}


def _split_rows(g: Gaussians, mask: Tensor, generator: torch.Generator) -> dict[str, Tensor]:
    """Two children per masked Gaussian, sampled from it, with the scale shrunk by 1.6."""
    rows = {k: v.detach()[mask].repeat_interleave(2, 0) for k, v in g.tensors().items()}
    scales = torch.exp(rows["log_scales"])
    offset = torch.randn(scales.shape, generator=generator).to(scales.device) * scales
    rows["means"] = rows["means"] + (quat_to_rotmat(rows["quats"]) @ offset[..., None])[..., 0]
    rows["log_scales"] = rows["log_scales"] - math.log(SPLIT_SHRINK)
    return rows


def reset_opacity(g: Gaussians, opt) -> None:
    """Opacities capped at 0.01 (paper), their Adam moments zeroed."""
    cap = math.log(RESET_OPACITY / (1 - RESET_OPACITY))
    with torch.no_grad():
        g.opacity_logits.clamp_(max=cap)
    for group in opt.param_groups:
        if group["name"] == "opacity_logits":
            state = opt.state.get(group["params"][0])
            if state:
                state["exp_avg"].zero_()
                state["exp_avg_sq"].zero_()
