"""The standard 3DGS ``.ply`` layout (Kerbl et al.'s point_cloud.ply, read by SIBR, gsplat's
and most web viewers): one float32 vertex per Gaussian with ``x y z nx ny nz f_dc_0..2
f_rest_0..(3(K-1)-1) opacity scale_0..2 rot_0..3``; f_rest is channel-major (all R
coefficients, then G, then B), opacity a logit, scales logarithmic, rot a (w, x, y, z)
quaternion. Written and read bit-exactly, so a loaded model renders what was fitted."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from backends.gaussians.model import Gaussians
from ugna.data.imageio import atomic_write_bytes
from ugna.errors import DataError


def ply_fields(rest: int) -> list[str]:
    """Property names for `rest` higher-band SH coefficients per channel."""
    return (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
            + [f"f_rest_{i}" for i in range(3 * rest)]
            + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"])


def write_gaussians_ply(path: Path, g: Gaussians) -> None:
    rest = g.sh_rest.shape[1]
    cols = [g.means, torch.zeros_like(g.means), g.sh_dc[:, 0],
            g.sh_rest.transpose(1, 2).reshape(g.n, 3 * rest), g.opacity_logits[:, None],
            g.log_scales, g.quats]
    data = torch.cat([c.detach().float() for c in cols], 1).cpu().numpy().astype("<f4")
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {g.n}\n"
              + "".join(f"property float {name}\n" for name in ply_fields(rest)) + "end_header\n")
    atomic_write_bytes(Path(path), header.encode() + np.ascontiguousarray(data).tobytes())


def read_gaussians_ply(path: Path) -> Gaussians:
    from backends.common.plyio import split_ply

    header, body = split_ply(path, "Gaussians PLY file")
    lines = header.splitlines()
    names = [ln.split()[2] for ln in lines if ln.startswith("property float ")]
    counts = [int(ln.split()[2]) for ln in lines if ln.startswith("element vertex ")]
    rest = sum(n.startswith("f_rest_") for n in names) // 3
    if "format binary_little_endian 1.0" not in lines or names != ply_fields(rest) or not counts:
        raise DataError(path, "not a binary 3DGS PLY (x y z nx ny nz f_dc_* f_rest_* opacity "
                              "scale_* rot_*)")
    n = counts[0]
    if len(body) != n * len(names) * 4:
        raise DataError(path, "PLY file is truncated or has extra data")
    a = torch.from_numpy(np.frombuffer(body, "<f4").reshape(n, len(names)).astype(np.float32))
    k = 9 + 3 * rest
    return Gaussians(means=a[:, 0:3].clone(), log_scales=a[:, k + 1:k + 4].clone(),
                     quats=a[:, k + 4:k + 8].clone(), opacity_logits=a[:, k].clone(),
                     sh_dc=a[:, 6:9].reshape(n, 1, 3).clone(),
                     sh_rest=a[:, 9:k].reshape(n, 3, rest).transpose(1, 2).contiguous())
