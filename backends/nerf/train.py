"""Training one scene's NeRF: ray batches, schedule, progress bar, checkpoints with resume.

Every random draw (initialisation happens before, in `seeded_model`, on the CPU) comes from
the scene's seeded `torch.Generator`, on the model's device: ray batches, stratification
jitter, importance samples, density noise, occupancy-grid updates. A checkpoint holds the
networks, the optimiser, the generator state and the step, so a killed fit resumes to the
same numbers as an uninterrupted one (on the same kind of device: a CPU generator's state
does not fit a CUDA one, so a checkpoint of the other kind starts the fit again).
The learning rate decays exponentially from `lr` to `lr_final`; the schedule's progress is
the larger of step / iterations and elapsed / the scene's time budget (when one is set).
"""
from __future__ import annotations

import io
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from tqdm import tqdm

from backends.nerf.appearance import luminance_histogram
from backends.nerf.losses import nerf_loss, nerfw_loss
from backends.nerf.model import SceneModel
from backends.nerf.pipeline import PassSettings, render_rays
from backends.nerf.precision import resolve
from backends.nerf.rays import camera_rays
from backends.nerf.scene import SceneFrame
from ugna.data.files import load_torch
from ugna.data.imageio import atomic_write_bytes
from ugna.errors import UgnaError

PSNR_EMA = 0.98
HISTORY_EVERY = 100
"""Steps between entries of `TrainStats.history` (step, seconds, running PSNR, samples/ray)."""


@dataclass
class TrainRays:
    """Every training pixel of one scene as a ray (frame-indexed to save memory)."""

    origins: torch.Tensor  # [F, 3] camera centres, unit coordinates
    frame_of: torch.Tensor  # [P] long, the frame of each ray
    dirs: torch.Tensor  # [P, 3] directions, camera z = 1
    rgb: torch.Tensor  # [P, 3] uint8 target colours
    histograms: np.ndarray  # [F, bins] int luminance histograms of the full-size images

    @property
    def count(self) -> int:
        return int(self.dirs.shape[0])

    def to(self, device) -> "TrainRays":
        """The same rays with their tensors on `device`."""
        return TrainRays(self.origins.to(device), self.frame_of.to(device), self.dirs.to(device),
                         self.rgb.to(device), self.histograms)


def training_rays(cameras: Sequence, images: Sequence[np.ndarray], frame: SceneFrame,
                  scale: float, bins: int = 10) -> TrainRays:
    """Rays of every pixel of the images [H, W, 3] uint8, downscaled by `scale` (area filter).
    Histograms are taken from the images as given (full size)."""
    import cv2

    origins, frame_of, dirs, rgb, hists = [], [], [], [], []
    for i, (cam, img) in enumerate(zip(cameras, images)):
        w, h = max(1, round(cam.width * scale)), max(1, round(cam.height * scale))
        small = img if (w, h) == (cam.width, cam.height) else cv2.resize(
            img, (w, h), interpolation=cv2.INTER_AREA)
        o, d = camera_rays(cam.scaled(w, h), frame)
        origins.append(o[0])
        dirs.append(d)
        rgb.append(torch.from_numpy(np.ascontiguousarray(small.reshape(-1, 3))))
        frame_of.append(torch.full((d.shape[0],), i, dtype=torch.long))
        hists.append(luminance_histogram(img, bins))
    return TrainRays(torch.stack(origins), torch.cat(frame_of), torch.cat(dirs), torch.cat(rgb),
                     np.stack(hists))


@dataclass(frozen=True)
class Recipe:
    """What differs between NeRF-O and NeRF-H in training."""

    nerfw: bool = False  # NeRF-W loss with the transient head and histogram codes
    beta_min: float = 0.1
    transient_weight: float = 0.01


@dataclass
class TrainStats:
    steps: int = 0
    seconds: float = 0.0
    rays_per_s: float = 0.0
    samples_per_ray: float = 0.0
    psnr: float = float("nan")  # running training PSNR (fine) at the end
    grid_occupancy: float = 1.0
    resumed_from: int = 0
    history: list = field(default_factory=list)


def seeded_model(build: Callable[[], SceneModel], seed: int) -> SceneModel:
    """Build a model with its initialisation drawn from `seed` (the global RNG is left as it was)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build()


def pass_settings(cfg, model: SceneModel, recipe: Recipe, training: bool) -> PassSettings:
    """The fast path's settings for training or rendering `model`, in the arithmetic
    `precision.resolve` gives that use (probed on the first call where it is auto)."""
    disparity = cfg.spacing == "disparity" or (
        cfg.spacing == "auto" and model.frame.source == "bounds")
    arithmetic = resolve(cfg, model, recipe.nerfw).for_use(training)
    return PassSettings(cfg.coarse_samples, cfg.fine_samples, disparity, True, arithmetic,
                        prune=not training, density_noise=cfg.density_noise if training else 0.0,
                        transient=recipe.nerfw and training, beta_min=recipe.beta_min,
                        march=0 if training else cfg.render_samples)


def train_scene(model: SceneModel, rays: TrainRays, cfg, recipe: Recipe,
                generator: torch.Generator, checkpoint: Path | None, signature: str,
                budget_s: float = 0.0, progress: bool = True, desc: str = "nerf",
                stop_after: int | None = None) -> TrainStats:
    """Optimise `model` on `rays` for cfg.iterations steps (or the time budget), resuming
    from `checkpoint` if it holds this `signature`'s state; returns statistics.
    `stop_after`: leave off after this many steps (the checkpoint lets a later call finish)."""
    opt = torch.optim.Adam(param_groups(model, cfg), lr=cfg.lr)
    state = _resume(checkpoint, signature, model, opt, generator)
    stats = TrainStats(steps=state["step"], resumed_from=state["step"])
    settings = pass_settings(cfg, model, recipe, training=True)
    grid_precision = resolve(cfg, model, recipe.nerfw).render  # grid updates: no gradients
    hist_idx = model.codes.indices(rays.histograms) if model.codes is not None else None
    ema, evaluated, t_start = state["ema"], 0, time.perf_counter() - state["elapsed"]
    window = 0
    bar = tqdm(total=cfg.iterations, initial=stats.steps, desc=desc, disable=not progress,
               leave=False, dynamic_ncols=True)
    step, t_loop = stats.steps, time.perf_counter()
    last = cfg.iterations if stop_after is None else min(cfg.iterations, stop_after)
    while step < last:
        elapsed = time.perf_counter() - t_start
        frac = max(step / cfg.iterations, elapsed / budget_s if budget_s > 0 else 0.0)
        if frac >= 1.0:
            break
        _set_lr(opt, cfg.lr * (cfg.lr_final / cfg.lr) ** frac)
        mse, n = _step(model, rays, cfg, recipe, settings, opt, generator, hist_idx)
        evaluated, window = evaluated + n, window + n
        step += 1
        _maybe_update_grid(model, cfg, step, generator, grid_precision)
        ema = mse if math.isnan(ema) else PSNR_EMA * ema + (1 - PSNR_EMA) * mse
        if step % HISTORY_EVERY == 0:
            stats.history.append(_history_entry(model, step, time.perf_counter() - t_start, ema,
                                                window / (HISTORY_EVERY * cfg.batch_rays)))
            window = 0
        bar.update(1)
        if step % 25 == 0:
            bar.set_postfix(psnr=f"{_psnr(ema):.2f}", rays_s=f"{_rate(step - stats.resumed_from, cfg, t_loop):.0f}")
        if checkpoint is not None and cfg.checkpoint_every and step % cfg.checkpoint_every == 0:
            _save(checkpoint, signature, model, opt, generator, step, time.perf_counter() - t_start, ema)
    bar.close()
    done = step - stats.resumed_from
    stats.steps, stats.seconds = step, time.perf_counter() - t_start
    stats.rays_per_s = _rate(done, cfg, t_loop)
    stats.samples_per_ray = evaluated / max(1, done * cfg.batch_rays)
    stats.psnr = _psnr(ema)
    stats.grid_occupancy = model.grid.occupancy() if model.grid is not None else 1.0
    if checkpoint is not None:
        _save(checkpoint, signature, model, opt, generator, step, stats.seconds, ema)
    return stats


def param_groups(model: SceneModel, cfg) -> list[dict]:
    """Adam's parameter groups: learned position encodings (tri-planes) at `plane_lr_scale`
    times the learning rate, everything else at it (`_set_lr` keeps the ratio)."""
    enc = list(model.encoders.parameters())
    ids = {id(p) for p in enc}
    rest = [p for p in model.parameters() if id(p) not in ids]
    groups = [{"params": rest, "lr_scale": 1.0}]
    if enc:
        groups.append({"params": enc, "lr_scale": cfg.plane_lr_scale})
    return groups


def _step(model, rays: TrainRays, cfg, recipe: Recipe, settings: PassSettings, opt,
          generator, hist_idx) -> tuple[float, int]:
    """One optimiser step on a random batch, in sub-batches of cfg.train_chunk_rays whose
    gradients accumulate -> (fine MSE of the batch, samples evaluated)."""
    idx = torch.randint(rays.count, (cfg.batch_rays,), generator=generator,
                        device=generator.device)
    opt.zero_grad(set_to_none=True)
    sq_err, samples = 0.0, 0
    for part in idx.split(cfg.train_chunk_rays):
        fidx = rays.frame_of[part]
        target = rays.rgb[part].float() / 255.0  # [b, 3]
        app = transient = None
        if hist_idx is not None:
            app, transient = model.codes(hist_idx[fidx])
        out = render_rays(model, rays.origins[fidx], rays.dirs[part], settings, app, transient,
                          generator)
        if recipe.nerfw:
            loss = nerfw_loss(out.coarse, out.fine, target, recipe.transient_weight)
        else:
            loss = nerf_loss(out.coarse, out.fine, target)
        if loss.requires_grad:  # False only if the grid skipped every sample of the part
            (loss * (part.numel() / idx.numel())).backward()
        sq_err += float(((out.fine.rgb.detach() - target) ** 2).sum())
        samples += out.samples
    opt.step()
    return sq_err / (3 * idx.numel()), samples


def _maybe_update_grid(model: SceneModel, cfg, step: int, generator, precision: str) -> None:
    grid = model.grid
    if grid is None or step < cfg.grid_warmup:
        return
    density = lambda x: model.coarse_density(x, precision)  # noqa: E731
    if not bool(grid.active):
        grid.update(density, generator, fraction=1.0)
        grid.activate()
    elif step % cfg.grid_every == 0:
        grid.update(density, generator)


def _history_entry(model, step: int, seconds: float, ema: float, samples: float) -> dict:
    occ = model.grid.occupancy() if model.grid is not None and bool(model.grid.active) else 1.0
    return {"step": step, "seconds": round(seconds, 2), "psnr": round(_psnr(ema), 3),
            "samples_per_ray": round(samples, 1), "grid_occupancy": round(occ, 4)}


def _set_lr(opt, lr: float) -> None:
    for group in opt.param_groups:
        group["lr"] = lr * group.get("lr_scale", 1.0)


def _psnr(mse: float) -> float:
    return float("nan") if math.isnan(mse) else -10.0 * math.log10(max(mse, 1e-10))


def _rate(steps: int, cfg, t0: float) -> float:
    return steps * cfg.batch_rays / max(time.perf_counter() - t0, 1e-9)


# -- checkpoints ------------------------------------------------------------------------------
def _resume(path: Path | None, signature: str, model, opt, generator) -> dict:
    """Load a matching checkpoint into model/opt/generator; returns step, elapsed, ema."""
    fresh = {"step": 0, "elapsed": 0.0, "ema": float("nan")}
    if path is None or not Path(path).is_file():
        return fresh
    try:
        ckpt = load_torch(path, "NeRF fit checkpoint")
    except UgnaError:  # damaged: fit from the start and overwrite it
        return fresh
    if not isinstance(ckpt, dict) or ckpt.get("signature") != signature:
        return fresh
    if ckpt.get("device", "cpu") != generator.device.type:  # its generator state would not fit
        return fresh
    model.load_state_dict(ckpt["model"])
    opt.load_state_dict(ckpt["optimizer"])
    generator.set_state(ckpt["generator"])
    return {"step": int(ckpt["step"]), "elapsed": float(ckpt["elapsed"]), "ema": float(ckpt["ema"])}


def _save(path: Path, signature: str, model, opt, generator, step: int, elapsed: float,
          ema: float) -> None:
    buf = io.BytesIO()
    torch.save({"signature": signature, "model": model.state_dict(), "optimizer": opt.state_dict(),
                "generator": generator.get_state(), "device": generator.device.type,
                "step": step, "elapsed": elapsed, "ema": ema}, buf)
    atomic_write_bytes(Path(path), buf.getvalue())
