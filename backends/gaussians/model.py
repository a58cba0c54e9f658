"""The Gaussians of one scene: parameters, activations, covariances and SH colour.

A `Gaussians` holds the optimised tensors in the paper's parameterisation (log-scales,
unnormalised (w, x, y, z) quaternions, opacity logits, SH coefficients); `covariances`,
`sh_colours` and the activations turn them into what the rasteriser takes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import torch
from torch import Tensor

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792,
         0.5462742152960396)
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
         -0.4570457994644658, 1.445305721320277, -0.5900435899266435)


def sh_bases(degree: int) -> int:
    return (degree + 1) ** 2


@dataclass
class Gaussians:
    """N anisotropic Gaussians (tensors, optimised in place)."""

    means: Tensor  # [N, 3] world
    log_scales: Tensor  # [N, 3]
    quats: Tensor  # [N, 4] (w, x, y, z), unnormalised
    opacity_logits: Tensor  # [N]
    sh_dc: Tensor  # [N, 1, 3] degree-0 SH coefficients
    sh_rest: Tensor  # [N, K - 1, 3] higher bands, K = (degree + 1)^2

    @property
    def n(self) -> int:
        return int(self.means.shape[0])

    @property
    def degree(self) -> int:
        return int(round(math.sqrt(self.sh_rest.shape[1] + 1))) - 1

    @property
    def sh(self) -> Tensor:  # [N, K, 3]
        return torch.cat([self.sh_dc, self.sh_rest], 1)

    def tensors(self) -> dict[str, Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def detached(self) -> "Gaussians":
        return Gaussians(**{k: v.detach().clone() for k, v in self.tensors().items()})

    def opacities(self) -> Tensor:  # [N]
        return torch.sigmoid(self.opacity_logits)

    def scales(self) -> Tensor:  # [N, 3]
        return torch.exp(self.log_scales)


def rgb_to_sh_dc(rgb: Tensor) -> Tensor:
    """Colours in [0, 1] [..., 3] -> the DC coefficient giving them."""
    return (rgb - 0.5) / SH_C0


def from_points(xyz: np.ndarray, rgb: np.ndarray, degree: int, opacity: float) -> Gaussians:
    """Isotropic Gaussians at `xyz` [N, 3] with colours `rgb` [N, 3] uint8; each scale is the
    RMS distance to its 3 nearest neighbours (paper)."""
    means = torch.as_tensor(xyz, dtype=torch.float32)
    d2 = nearest_sq_distances(means, k=3)
    log_scales = (0.5 * torch.log(d2.clamp_min(1e-10))).unsqueeze(1).repeat(1, 3)
    quats = torch.zeros(len(means), 4)
    quats[:, 0] = 1.0
    dc = rgb_to_sh_dc(torch.as_tensor(rgb, dtype=torch.float32) / 255.0)[:, None]
    rest = torch.zeros(len(means), sh_bases(degree) - 1, 3)
    logit = math.log(opacity / (1 - opacity))
    return Gaussians(means, log_scales, quats, torch.full((len(means),), logit), dc, rest)


def nearest_sq_distances(x: Tensor, k: int = 3, block: int = 2048) -> Tensor:
    """Mean squared distance of each point [N, 3] to its `k` nearest other points, [N]."""
    out = []
    for i in range(0, len(x), block):
        d2 = torch.cdist(x[i:i + block], x).square()
        d2[torch.arange(d2.shape[0], device=x.device),
           torch.arange(i, i + d2.shape[0], device=x.device)] = float("inf")
        kk = min(k, max(1, len(x) - 1))
        out.append(d2.topk(kk, dim=1, largest=False).values.mean(1))
    return torch.cat(out)


def quat_to_rotmat(q: Tensor) -> Tensor:
    """(w, x, y, z) quaternions [N, 4] (normalised here) -> rotation matrices [N, 3, 3]."""
    w, x, y, z = torch.nn.functional.normalize(q, dim=-1).unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).reshape(-1, 3, 3)


def covariances(log_scales: Tensor, quats: Tensor) -> Tensor:
    """World covariances R S S^T R^T [N, 3, 3] from log-scales [N, 3] and quaternions [N, 4]."""
    m = quat_to_rotmat(quats) * torch.exp(log_scales).unsqueeze(1)  # R S
    return m @ m.transpose(1, 2)


def sh_colours(sh: Tensor, dirs: Tensor, degree: int) -> Tensor:
    """RGB [N, 3] (>= 0) of SH coefficients [N, K, 3] seen along unit directions [N, 3], using
    the bands up to `degree` (the 3DGS convention: + 0.5, clamped at 0)."""
    out = SH_C0 * sh[:, 0]
    if degree >= 1:
        x, y, z = (d.unsqueeze(1) for d in dirs.unbind(-1))
        out = out - SH_C1 * y * sh[:, 1] + SH_C1 * z * sh[:, 2] - SH_C1 * x * sh[:, 3]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out = (out + SH_C2[0] * xy * sh[:, 4] + SH_C2[1] * yz * sh[:, 5]
               + SH_C2[2] * (2 * zz - xx - yy) * sh[:, 6] + SH_C2[3] * xz * sh[:, 7]
               + SH_C2[4] * (xx - yy) * sh[:, 8])
    if degree >= 3:
        out = (out + SH_C3[0] * y * (3 * xx - yy) * sh[:, 9] + SH_C3[1] * xy * z * sh[:, 10]
               + SH_C3[2] * y * (4 * zz - xx - yy) * sh[:, 11]
               + SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy) * sh[:, 12]
               + SH_C3[4] * x * (4 * zz - xx - yy) * sh[:, 13]
               + SH_C3[5] * z * (xx - yy) * sh[:, 14] + SH_C3[6] * x * (xx - 3 * yy) * sh[:, 15])
    return (out + 0.5).clamp_min(0.0)
