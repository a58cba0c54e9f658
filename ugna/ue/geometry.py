"""Candidate <- reference geometry: relative pose, pose features, and the feature-map warp.

Poses are camera-to-world 4x4 in OpenCV axes (`ugna.cameras`). The relative pose of a candidate
in a reference's frame is ``T_rel = inv(T_ref) @ T_cand``: it maps candidate-camera coordinates
to reference-camera coordinates (so ``T_ref @ T_rel == T_cand``).

The warp (paper eq. 1, made a proper perspective warp): every feature cell of the candidate
view is unprojected to a fronto-parallel plane at the stated depth in front of the candidate
(``X_c = depth * inv(K_c) (u, v, 1)``), moved into the reference camera (``X_r = T_rel X_c``),
projected with division by z (``(u', v') = K_r X_r / z_r``) and bilinearly sampled from the
reference feature map. K of both cameras is scaled to the feature-map size with
`ugna.cameras.Camera.scaled`, so cells obey the pixel-centre convention (the centre of the
top-left cell is (0, 0)); `F.grid_sample` runs with ``align_corners=False``, whose normalised
coordinate of cell centre ``u`` is ``(2u + 1) / w - 1``. A sample is valid when the point lies
in front of the reference camera (z > `MIN_DEPTH`) and inside the reference map
(``-0.5 <= u' <= w - 0.5``, same for v'); invalid samples are zero and the validity is returned
as an extra channel.
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from ugna.cameras import Camera

MIN_DEPTH = 1e-3
"""Points closer to (or behind) the reference camera's plane than this are masked."""


def relative_pose(ref_c2w: Tensor, cand_c2w: Tensor) -> Tensor:
    """``inv(T_ref) @ T_cand`` (rigid inverse): [..., 4, 4], [..., 4, 4] -> [..., 4, 4]."""
    r_t = ref_c2w[..., :3, :3].transpose(-1, -2)
    inv = torch.zeros_like(ref_c2w)
    inv[..., :3, :3] = r_t
    inv[..., :3, 3] = -(r_t @ ref_c2w[..., :3, 3:4]).squeeze(-1)
    inv[..., 3, 3] = 1.0
    return inv @ cand_c2w


def rotation_6d(rot: Tensor) -> Tensor:
    """Continuous 6-D rotation representation (Zhou et al. 2019): the first two columns of R.
    rot: [..., 3, 3] -> [..., 6]."""
    return rot[..., :, :2].transpose(-1, -2).reshape(*rot.shape[:-2], 6)


def positional_encoding(x: Tensor, n_freq: int) -> Tensor:
    """NeRF's encoding: [x, sin(2^k pi x), cos(2^k pi x)] for k < n_freq.
    x: [..., c] -> [..., c (1 + 2 n_freq)]."""
    if n_freq == 0:
        return x
    freqs = math.pi * 2.0 ** torch.arange(n_freq, dtype=x.dtype, device=x.device)  # [L]
    angles = (x[..., None, :] * freqs[:, None]).flatten(-2)  # [..., L c]
    return torch.cat([x, torch.sin(angles), torch.cos(angles)], dim=-1)


def pose_feature_dim(n_freq: int) -> int:
    """Width of `pose_features`: encoded translation (3 + 6 L) + 6-D rotation."""
    return 3 * (1 + 2 * n_freq) + 6


def pose_features(t_rel: Tensor, scene_scale: float, n_freq: int) -> Tensor:
    """Pose feature P_n of each (candidate, reference) pair: PE of the relative translation
    divided by `scene_scale`, then the 6-D relative rotation. t_rel: [..., 4, 4] -> [..., P]."""
    trans = positional_encoding(t_rel[..., :3, 3] / scene_scale, n_freq)
    return torch.cat([trans, rotation_6d(t_rel[..., :3, :3])], dim=-1)


def feature_intrinsics(cameras: list[Camera], hw: tuple[int, int]) -> np.ndarray:
    """Each camera's K at the feature-map size (w, h) = hw[::-1]: float64 [M, 3, 3]."""
    h, w = hw
    return np.stack([c.scaled(w, h).K for c in cameras]).reshape(-1, 3, 3)


def cell_centres(hw: tuple[int, int], dtype=torch.float64, device=None) -> Tensor:
    """Homogeneous pixel coordinates (u, v, 1) of every feature cell, row-major: [h w, 3]."""
    h, w = hw
    v, u = torch.meshgrid(torch.arange(h, dtype=dtype, device=device),
                          torch.arange(w, dtype=dtype, device=device), indexing="ij")
    return torch.stack([u, v, torch.ones_like(u)], dim=-1).reshape(-1, 3)


def warp_grid(t_rel: Tensor, k_cand: Tensor, k_ref: Tensor, depth: float,
              hw: tuple[int, int]) -> tuple[Tensor, Tensor]:
    """Where each candidate cell samples its reference map.

    t_rel: [B, 4, 4] candidate -> reference; k_cand, k_ref: [B, 3, 3] at the feature size.
    Returns grid [B, h, w, 2] (x, y normalised for ``align_corners=False``) and valid [B, h, w].
    """
    h, w = hw
    pix = cell_centres(hw, t_rel.dtype, t_rel.device)  # [P, 3]
    rays = pix @ torch.linalg.inv(k_cand).transpose(-1, -2)  # [B, P, 3], z = 1
    x_ref = (depth * rays) @ t_rel[:, :3, :3].transpose(-1, -2) + t_rel[:, None, :3, 3]
    z = x_ref[..., 2]  # [B, P]
    uvw = x_ref @ k_ref.transpose(-1, -2)
    uv = uvw[..., :2] / z.clamp_min(MIN_DEPTH)[..., None]  # [B, P, 2]
    u, v = uv[..., 0], uv[..., 1]
    valid = (z > MIN_DEPTH) & (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
    grid = torch.stack([(2 * u + 1) / w - 1, (2 * v + 1) / h - 1], dim=-1)
    grid = torch.where(valid[..., None], grid, torch.zeros_like(grid))
    return grid.reshape(-1, h, w, 2), valid.reshape(-1, h, w)


def warp_features(maps: Tensor, grid: Tensor, valid: Tensor) -> Tensor:
    """Bilinearly sample reference maps at `grid`, zero invalid cells, append validity.
    maps: [B, C, h, w], grid: [B, h, w, 2], valid: [B, h, w] -> [B, C + 1, h, w]."""
    sampled = F.grid_sample(maps, grid.to(maps.dtype), mode="bilinear", padding_mode="border",
                            align_corners=False)
    mask = valid[:, None].to(maps.dtype)
    return torch.cat([sampled * mask, mask], dim=1)


def pair_geometry(cand_c2w: Tensor, cand_k: Tensor, ref_c2w: Tensor, ref_k: Tensor, depth: float,
                  hw: tuple[int, int], scene_scale: float,
                  n_freq: int) -> tuple[Tensor, Tensor, Tensor]:
    """Everything the network needs about each (candidate, reference) pair, in float64 maths.

    cand_c2w: [B, 4, 4], cand_k: [B, 3, 3] (feature size); ref_c2w: [B, N, 4, 4],
    ref_k: [B, N, 3, 3]. Returns pose features [B, N, P] (float32), warp grid [B, N, h, w, 2]
    (float32) and valid [B, N, h, w].
    """
    b, n = ref_c2w.shape[:2]
    t_rel = relative_pose(ref_c2w, cand_c2w[:, None].expand(b, n, 4, 4))  # [B, N, 4, 4]
    pose = pose_features(t_rel, scene_scale, n_freq)
    k_c = cand_k[:, None].expand(b, n, 3, 3).reshape(-1, 3, 3)
    grid, valid = warp_grid(t_rel.reshape(-1, 4, 4), k_c, ref_k.reshape(-1, 3, 3), depth, hw)
    h, w = hw
    return pose.float(), grid.float().view(b, n, h, w, 2), valid.view(b, n, h, w)
