"""Fitting one scene: initial Gaussians from points, then Adam on the L1 + D-SSIM loss with
the paper's density control and SH schedule, and the per-image appearance transforms.

Owns: `TrainView`, `scene_extent`, `initial_gaussians`, `fit_scene`. Does not own: the point
sources (the renderer gathers them), rasterisation.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from backends.gaussians import appearance
from backends.gaussians.config import GaussiansConfig
from backends.gaussians.density import DensityStrategy
from backends.gaussians.losses import photometric_loss
from backends.gaussians.model import Gaussians, from_points
from backends.gaussians.raster import RasterSettings, rasterize
from ugna.cameras import Camera


@dataclass
class TrainView:
    """One training image at the training resolution."""

    camera: Camera
    target: Tensor  # [H, W, 3] float32 in [0, 1]

    def tensors(self) -> tuple[Tensor, Tensor]:
        return camera_tensors(self.camera)


def camera_tensors(cam: Camera) -> tuple[Tensor, Tensor]:
    """(w2c [4, 4], K [3, 3]) float32 tensors of a camera."""
    return (torch.as_tensor(cam.w2c, dtype=torch.float32),
            torch.as_tensor(cam.K, dtype=torch.float32))


def scene_extent(centres: np.ndarray) -> float:
    """1.1 x the largest distance of a camera centre [C, 3] from their mean (paper), >= 1e-3."""
    r = np.linalg.norm(centres - centres.mean(0), axis=1).max() if len(centres) else 0.0
    return float(max(1.1 * r, 1e-3))


def random_points(views: list[TrainView], n: int, extent: float,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(xyz [n, 3], rgb [n, 3] uint8): points on random training rays, uniform in inverse
    depth between 0.05 and 2 scene extents, coloured by the pixel they came from."""
    cams = rng.integers(0, len(views), n)
    xyz, rgb = np.zeros((n, 3)), np.zeros((n, 3), np.uint8)
    inv = rng.uniform(1 / (2 * extent), 1 / (0.05 * extent), n)
    for k, i in enumerate(cams):
        cam, img = views[i].camera, views[i].target
        u, v = rng.uniform(0, cam.width - 1), rng.uniform(0, cam.height - 1)
        ray = np.linalg.solve(cam.K, [u, v, 1.0]) / inv[k]
        xyz[k] = cam.c2w[:3, :3] @ ray + cam.c2w[:3, 3]
        rgb[k] = (img[int(round(v)), int(round(u))].cpu().numpy() * 255).astype(np.uint8)
    return xyz, rgb


def initial_gaussians(points: tuple[np.ndarray, np.ndarray] | None, views: list[TrainView],
                      cfg: GaussiansConfig, extent: float, rng: np.random.Generator) -> Gaussians:
    """Gaussians at the points (a seeded subset of at most max_init_points) or, with fewer
    than 64 points, at random points on the training rays."""
    if points is None or len(points[0]) < 64:
        points = random_points(views, cfg.random_points, extent, rng)
    xyz, rgb = points
    if len(xyz) > cfg.max_init_points:
        pick = np.sort(rng.choice(len(xyz), cfg.max_init_points, replace=False))
        xyz, rgb = xyz[pick], rgb[pick]
    return from_points(xyz, rgb, cfg.sh_degree, cfg.init_opacity)


def _optimiser(g: Gaussians, cfg: GaussiansConfig, extent: float) -> torch.optim.Adam:
    lrs = {"means": cfg.lr_means * extent, "log_scales": cfg.lr_scales, "quats": cfg.lr_quats,
           "opacity_logits": cfg.lr_opacity, "sh_dc": cfg.lr_sh_dc, "sh_rest": cfg.lr_sh_rest}
    groups = [{"params": [t.requires_grad_(True)], "lr": lrs[k], "name": k}
              for k, t in g.tensors().items()]
    # the fused kernel: one pass over each tensor (RESULTS.md has the A/B)
    return torch.optim.Adam(groups, eps=1e-15, fused=True)


def fit_scene(views: list[TrainView], g: Gaussians, cfg: GaussiansConfig, extent: float,
              background: Tensor, generator: torch.Generator, deadline: float | None,
              progress: bool = False, raster_fn=rasterize) -> tuple[Gaussians, np.ndarray, dict]:
    """Optimise `g` on `views` with `raster_fn` (`raster.rasterize` or gsplat's twin, on the
    device of `g` and `background`): (Gaussians, appearance transforms [F, 12], statistics)."""
    device = g.means.device
    opt = _optimiser(g, cfg, extent)
    transforms = appearance.identity(len(views)).to(device).requires_grad_(cfg.appearance)
    app_opt = torch.optim.Adam([transforms], lr=cfg.lr_appearance) if cfg.appearance else None
    density = DensityStrategy(cfg, extent, g.n, device, generator)
    settings = RasterSettings.of(cfg)
    cams = [tuple(t.to(device) for t in v.tensors()) for v in views]
    targets = [v.target.to(device) for v in views]
    order, done, t0, losses = torch.zeros(0, dtype=torch.long), 0, time.perf_counter(), []
    for it in range(cfg.iterations):
        if deadline is not None and time.perf_counter() > deadline:
            break
        if len(order) == 0:
            order = torch.randperm(len(views), generator=generator)
        i, order = int(order[0]), order[1:]
        _set_means_lr(opt, cfg, extent, it)
        degree = min(cfg.sh_degree, it // cfg.sh_increase_every)
        (w2c, K), view = cams[i], views[i]
        h, w = view.target.shape[:2]
        out = raster_fn(g, w2c, K, w, h, degree, settings)
        density.step_pre_backward(out)
        img = out["colour"] + out["transmittance"][..., None] * background
        if cfg.appearance:
            img = appearance.apply(img, transforms[i])
        loss = photometric_loss(img, targets[i], cfg.ssim_weight)
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        if app_opt is not None:
            app_opt.step()
            app_opt.zero_grad(set_to_none=True)
        losses.append(loss.item())
        done = it + 1
        g = density.step_post_backward(g, opt, out, it, w, h)
        if progress and (it + 1) % 100 == 0:
            print(f"  it {it + 1}: loss {np.mean(losses[-100:]):.4f}, {g.n} Gaussians, "
                  f"{(it + 1) / (time.perf_counter() - t0):.1f} it/s", flush=True)
    seconds = time.perf_counter() - t0
    info = {"iterations": done, "gaussians": g.n, "seconds": round(seconds, 3),
            "final_loss": float(np.mean(losses[-50:])) if losses else float("nan"),
            "iterations_per_second": round(done / max(seconds, 1e-9), 3)}
    return g.detached(), transforms.detach().cpu().numpy().copy(), info


def _set_means_lr(opt, cfg: GaussiansConfig, extent: float, it: int) -> None:
    """Log-linear decay of the means' learning rate from lr_means to lr_means_final."""
    frac = min(1.0, it / max(1, cfg.iterations - 1))
    lr = math.exp((1 - frac) * math.log(cfg.lr_means) + frac * math.log(cfg.lr_means_final))
    for group in opt.param_groups:
        if group["name"] == "means":
            group["lr"] = lr * extent
