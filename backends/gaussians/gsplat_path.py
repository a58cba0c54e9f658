"""The GPU path: the same Gaussians rasterised by ``gsplat.rasterization`` on a CUDA device.

Returns what `raster.rasterize` returns (same keys, same meaning), so that fitting and
rendering do not know which rasteriser ran. `rasterizer` picks one for a config's backend and
the renderer's device: gsplat only on CUDA, the compiled one (`native`) on the CPU, the
plain-PyTorch reference on any device. gsplat puts pixel centres at (i + 0.5, j + 0.5);
ours (`ugna.cameras`) at (i, j), hence the half-pixel shift of the principal point.
Untested on this project's CPU machines: the parity test (tests/test_gaussians.py) checks it
where gsplat and a GPU are present.
"""
from __future__ import annotations

import importlib.util

import torch
from torch import Tensor

from backends.gaussians.model import Gaussians
from backends.gaussians.raster import RasterSettings


def gsplat_available() -> tuple[bool, str]:
    """(can gsplat rasterise here, why not)."""
    if importlib.util.find_spec("gsplat") is None:
        return False, "gsplat is not installed"
    if not torch.cuda.is_available():
        return False, "no CUDA device"
    return True, ""


def rasterize_gsplat(g: Gaussians, w2c: Tensor, K: Tensor, width: int, height: int,
                     degree: int, settings: RasterSettings = RasterSettings()) -> dict[str, Tensor]:
    """`raster.rasterize` through gsplat (all tensors on the CUDA device of `g.means`)."""
    from gsplat import rasterization

    k = K.clone()
    k[0, 2] += 0.5
    k[1, 2] += 0.5
    out, alpha, meta = rasterization(
        g.means, g.quats, torch.exp(g.log_scales), torch.sigmoid(g.opacity_logits), g.sh,
        viewmats=w2c[None], Ks=k[None], width=width, height=height,
        near_plane=settings.near_plane, eps2d=settings.eps2d, sh_degree=degree,
        tile_size=settings.tile_size, packed=False, render_mode="RGB+D",
        rasterize_mode="classic")
    radii = meta["radii"][0]
    if radii.ndim == 2:  # gsplat >= 1.5 gives per-axis radii
        radii = radii.max(-1).values
    return {"colour": out[0, ..., :3], "depth": out[0, ..., 3],
            "transmittance": 1 - alpha[0, ..., 0],
            "means2d": meta["means2d"][0], "radii": radii.float(),
            "ids": torch.arange(g.n, device=g.means.device)}


def rasterizer(backend: str, device: torch.device | str = "cpu"):
    """The rasterise function for a config's `backend` on `device`: ``gsplat`` needs a CUDA
    device and gsplat; ``native`` (the compiled CPU rasteriser, `native`) needs the CPU and
    falls back to the plain-PyTorch one with one warning line where it cannot be built;
    ``torch`` is the plain-PyTorch reference on any device; ``auto`` is gsplat on a CUDA
    device where gsplat is installed, native on the CPU, else torch."""
    from backends.gaussians.raster import rasterize
    from ugna.errors import UgnaError

    on_cuda = torch.device(device).type == "cuda"
    ok, why = gsplat_available()
    if backend == "gsplat" and not on_cuda:
        raise UgnaError(f"gaussians: backend 'gsplat' needs a CUDA device, the renderer runs on "
                        f"{device} (pass --device cuda, or use backend=native, torch or auto)")
    if backend == "gsplat" and not ok:
        raise UgnaError(f"gaussians: backend 'gsplat' cannot run here: {why} "
                        "(use backend=torch or auto)")
    if backend == "native" and torch.device(device).type != "cpu":
        raise UgnaError(f"gaussians: backend 'native' is the CPU rasteriser, the renderer runs "
                        f"on {device} (use backend=gsplat, torch or auto)")
    if backend == "gsplat" or (backend == "auto" and ok and on_cuda):
        return rasterize_gsplat
    if backend in ("native", "auto") and torch.device(device).type == "cpu":
        from backends.gaussians import native

        if native.available():
            return native.rasterize_native
    return rasterize


def rasteriser_name(fn) -> str:
    """"gsplat", "native" or "torch": which rasteriser `fn` (from `rasterizer`) is."""
    return {"rasterize_gsplat": "gsplat", "rasterize_native": "native"}.get(fn.__name__, "torch")
