"""An occupancy grid over the scene's content box: skip samples in empty space.

This accelerates NeRF without changing it: a sample is skipped only where the coarse
network's density is so low that the cell is (nearly) transparent — opacity over one cell
length below `threshold` — so it would have contributed (almost) nothing to the composite.
Cells hold a running maximum of the coarse density (decayed by `DECAY` per update, so cells
that emptied during training are released); each update re-measures a random quarter of the
cells at jittered positions (Instant-NGP's scheme, simplified). A cell also counts as occupied
when a neighbour is (one-cell dilation), because one jittered measurement per cell can miss a
thin or partly covered surface. As in Instant-NGP, the density threshold is lowered to the
mean cell density when that is smaller, so that a field still nearly empty everywhere (early
in training) never loses all its samples and with them every gradient. Samples outside the
box are always kept. Until `activate` is called the grid keeps everything; training measures
every cell once before activating it.
"""
from __future__ import annotations

import math
from typing import Callable

import torch
from torch import nn
from torch.nn import functional as F

DECAY = 0.95
UPDATE_FRACTION = 0.25


class OccupancyGrid(nn.Module):
    """A dense grid of occupancy bits over [box_min, box_max] (unit coordinates)."""

    def __init__(self, box_min, box_max, resolution: int, threshold: float,
                 seeded: bool = False):
        super().__init__()
        lo = torch.as_tensor(box_min, dtype=torch.float32)
        hi = torch.as_tensor(box_max, dtype=torch.float32)
        extent = (hi - lo).clamp_min(1e-6)
        cells = torch.clamp((extent / extent.max() * resolution).ceil(), min=1).long()  # [3]
        self.register_buffer("box_min", lo)
        self.register_buffer("box_max", lo + extent)
        self.register_buffer("cells", cells)
        self.register_buffer("density", torch.full(tuple(cells.tolist()), float("inf")))
        self.register_buffer("bits", torch.ones(tuple(cells.tolist()), dtype=torch.bool))
        self.register_buffer("active", torch.tensor(False))
        cell_len = float((extent / cells).min())
        self.sigma_threshold = -math.log(1.0 - threshold) / cell_len
        self.seeded = seeded
        if seeded:  # cells near the reconstructed surface (`seed`); only these are ever sampled
            self.register_buffer("seed_bits", torch.ones(tuple(cells.tolist()), dtype=torch.bool))

    @torch.no_grad()
    def seed(self, points: torch.Tensor, dilate: int) -> None:
        """Restrict sampling, from the first step, to the cells within `dilate` cells of the
        reconstructed surface `points` [N, 3] (unit coordinates; outside the box ignored)."""
        rel = (points.float() - self.box_min) / (self.box_max - self.box_min)
        idx = (rel * self.cells).floor().long()
        idx = idx[((idx >= 0) & (idx < self.cells)).all(dim=-1)]
        bits = torch.zeros(tuple(self.cells.tolist()), dtype=torch.float32)
        bits[idx[:, 0], idx[:, 1], idx[:, 2]] = 1.0
        if dilate > 0:
            k = 2 * dilate + 1
            bits = F.max_pool3d(bits[None, None], k, stride=1, padding=dilate)[0, 0]
        self.seed_bits.copy_(bits > 0)

    def seed_share(self) -> float:
        """Share of cells the seed lets be sampled (1 without a seed)."""
        return float(self.seed_bits.float().mean()) if self.seeded else 1.0

    def activate(self) -> None:
        self.active.fill_(True)

    def sample_mask(self, rays: torch.Tensor) -> torch.Tensor:
        """Samples of rays [R, N, 3] to evaluate, bool [R, N]: False only inside the box, in an
        empty cell (one the learned density left empty once active, or one outside the seed);
        with a seed, every sample of a ray that meets no seeded cell inside the box is kept
        (sky, a surface the reconstruction missed: that ray samples its whole range)."""
        active = bool(self.active)
        if not active and not self.seeded:
            return torch.ones(rays.shape[:-1], dtype=torch.bool, device=rays.device)
        flat, inside = self._cells_of(rays)
        if not self.seeded:
            return self.bits.flatten()[flat] | ~inside
        hits = self.seed_bits.flatten()[flat] & inside
        bits = hits & self.bits.flatten()[flat] if active else hits
        return bits | ~inside | ~hits.any(dim=1, keepdim=True)

    def _cells_of(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(flat cell index [...] clamped into the grid, whether inside the box [...])."""
        rel = (points - self.box_min) / (self.box_max - self.box_min)  # [..., 3]
        idx = (rel * self.cells).floor().long()
        inside = ((idx >= 0) & (idx < self.cells)).all(dim=-1)
        idx = torch.minimum(idx.clamp_min(0), self.cells - 1)
        return (idx[..., 0] * self.cells[1] + idx[..., 1]) * self.cells[2] + idx[..., 2], inside

    def occupancy(self) -> float:
        """Share of cells currently occupied (after dilation; within the seed, if any)."""
        bits = self.bits & self.seed_bits if self.seeded else self.bits
        return float(bits.float().mean())

    @torch.no_grad()
    def update(self, density_fn: Callable[[torch.Tensor], torch.Tensor],
               generator: torch.Generator, fraction: float = UPDATE_FRACTION,
               chunk: int = 65536) -> None:
        """Re-measure a random `fraction` of the cells with `density_fn` (points [P, 3] -> [P]).
        Cells never measured stay occupied."""
        n = int(self.density.numel())
        pick = torch.randperm(n, generator=generator, device=generator.device)
        pick = pick[: max(1, int(n * fraction))]
        c1, c2 = int(self.cells[1]), int(self.cells[2])
        ijk = torch.stack([pick // (c1 * c2), (pick // c2) % c1, pick % c2], dim=-1).float()
        jitter = torch.rand(ijk.shape, generator=generator, device=ijk.device)
        pts = self.box_min + (ijk + jitter) / self.cells * (self.box_max - self.box_min)
        sigma = torch.cat([density_fn(p) for p in pts.split(chunk)])
        flat = self.density.view(-1)
        old = flat[pick]
        old = torch.where(torch.isinf(old), torch.zeros_like(old), old)
        flat[pick] = torch.maximum(old * DECAY, sigma.float())
        measured = self.density[torch.isfinite(self.density)]
        mean = float(measured.mean()) if measured.numel() else float("inf")
        threshold = min(self.sigma_threshold, mean)  # never empties the whole grid
        dense = (self.density > threshold).float()[None, None]
        self.bits.copy_(F.max_pool3d(dense, 3, stride=1, padding=1)[0, 0] > 0)
