"""`GaussiansRenderer`: fit = 3DGS per scene from the training frames, render = rasterise.

One set of Gaussians per scene (`Frame.scene`; the embedded world's streets lie 1 km apart),
a camera is rendered by the scene whose training camera centres are nearest. Initial points:
the store's sparse points if it has them, else pycolmap's known-pose triangulation of the
scene's training frames (`backends.common.sparse`), else random points on the training rays.

Saved state: ``gaussians.json`` (schema version, config, per-scene camera centres, background,
sessions and statistics; plain JSON), one standard 3DGS ``gaussians-NN.ply`` per scene, and
``appearance.npz`` (per-training-image colour transforms and thumbnails).

Fits and renders run on the renderer's torch device (`to`; the CPU unless moved) with the
rasteriser `gsplat_path.rasterizer` picks for it; renders come back as CPU numpy images.
"""
from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from backends.common.runtime import scene_seed
from backends.gaussians.config import GaussiansConfig
from ugna.cameras import Camera
from ugna.errors import UgnaError
from ugna.render import Appearance, FitReport, Renderer, RendererSpec, RenderOutput

STATE_FILE = "gaussians.json"
APPEARANCE_FILE = "appearance.npz"
SCHEMA_VERSION = 1
SPARSE_DIR = "sparse-init"


@dataclass
class FittedScene:
    """One scene's Gaussians and what rendering it needs."""

    name: str
    gaussians: Any  # model.Gaussians
    centres: np.ndarray  # [C, 3] training camera centres
    background: list[float]  # RGB in [0, 1]
    transforms: np.ndarray  # [F, 12] per-training-image appearance transforms
    thumbs: np.ndarray  # [F, 768] training-image thumbnails
    sessions: list[str]  # [F] training-image sessions
    stats: dict


def group_by_scene(frames: Sequence) -> dict[str, list]:
    groups: dict[str, list] = {}
    for f in frames:
        groups.setdefault(f.scene, []).append(f)
    return groups


class GaussiansRenderer(Renderer):
    spec = RendererSpec(
        name="gaussians",
        description="3-D Gaussian splatting (Kerbl et al. 2023) from pycolmap sparse points, "
                    "compiled CPU tile rasteriser (plain-PyTorch reference; gsplat on CUDA), "
                    "per-image appearance",
        config=GaussiansConfig, requires=("torch", "cv2", "pycolmap"), depth=True,
        appearance=True, confidence=True)

    def __init__(self, config: GaussiansConfig | None = None):
        super().__init__(config)
        self._scenes: dict[str, FittedScene] = {}
        self._device = "cpu"
        self._raster = None  # the rasterise function, chosen once per device (`_rasteriser`)

    def to(self, device) -> "GaussiansRenderer":
        """Fit and render on the torch `device` (the fitted Gaussians move there)."""
        from backends.gaussians.gsplat_path import rasterizer

        self._raster = rasterizer(self.config.backend, device)  # gsplat on a CPU: error now
        self._device = device
        for s in self._scenes.values():
            s.gaussians = _moved(s.gaussians, device)
        return self

    # -- fitting -------------------------------------------------------------------------------
    def fit(self, frames: Sequence, store, workdir: Path, progress: bool = True) -> FitReport:
        from backends.common.runtime import torch_runtime

        t0 = time.perf_counter()
        groups = group_by_scene(frames)
        if not groups:
            raise UgnaError("gaussians: no frames to fit")
        cfg, total = self.config, sum(len(g) for g in groups.values())
        self._scenes, done = {}, 0
        with torch_runtime(cfg.cpu_threads()):
            for k, (name, group) in enumerate(groups.items()):
                deadline = None
                if cfg.max_seconds:  # each scene gets its share of the remaining budget
                    left = cfg.max_seconds - (time.perf_counter() - t0)
                    deadline = time.perf_counter() + left * len(group) / (total - done)
                self._scenes[name] = self._fit_scene(name, group, store, Path(workdir) / SPARSE_DIR
                                                     / f"{k:02d}", deadline, progress)
                done += len(group)
        shutil.rmtree(Path(workdir) / SPARSE_DIR, ignore_errors=True)
        details = {name: s.stats for name, s in self._scenes.items()}
        return FitReport(time.perf_counter() - t0, frames=total, details={"scenes": details})

    def _fit_scene(self, name: str, group: list, store, sparse_dir: Path, deadline,
                   progress: bool) -> FittedScene:
        import torch

        from backends.gaussians import appearance
        from backends.gaussians.gsplat_path import rasteriser_name, rasterizer
        from backends.gaussians.train import (TrainView, fit_scene, initial_gaussians,
                                              scene_extent)
        from backends.common.views import resize_view

        cfg = self.config
        seed = scene_seed(cfg.seed, name, bits=31)
        images = [store.image(f) for f in group]
        views = []
        for f, im in zip(group, images):
            v = resize_view(f.camera, im, cfg.train_max_size or max(im.shape[:2]))
            views.append(TrainView(v.camera, torch.from_numpy(v.rgb.astype(np.float32) / 255.0)))
        centres = np.array([f.camera.center for f in group])
        extent = scene_extent(centres)
        points, init = self._initial_points(group, images, store, sparse_dir)
        g = initial_gaussians(points, views, cfg, extent, np.random.default_rng(seed))
        bg = (np.mean([im.reshape(-1, 3).mean(0) for im in images], 0) / 255.0
              if cfg.background == "mean" else np.zeros(3))
        device = self._device
        raster_fn = rasterizer(cfg.backend, device)
        g = _moved(g, device)
        for v in views:
            v.target = v.target.to(device)
        if progress:
            print(f"gaussians: scene {name}: {len(group)} frames, {g.n} initial Gaussians ({init})")
        g, transforms, info = fit_scene(
            views, g, cfg, extent, torch.tensor(bg, dtype=torch.float32, device=device),
            torch.Generator().manual_seed(seed), deadline, progress, raster_fn)
        info.update(init=init, extent=round(extent, 4), frames=len(group),
                    rasteriser=rasteriser_name(raster_fn),
                    device=str(device))
        return FittedScene(name, g, centres, [float(c) for c in bg], transforms,
                           np.stack([appearance.thumbnail(im) for im in images]),
                           [f.session for f in group], info)

    def _initial_points(self, group: list, images: list, store,
                        sparse_dir: Path) -> tuple[tuple[np.ndarray, np.ndarray] | None, str]:
        """((xyz, rgb) or None, where they came from)."""
        from backends.common.sparse import load_points

        if self.config.init_points == "random":
            return None, "random"
        xyz = load_points(store.root)
        if xyz is not None:
            xyz, rgb = colour_points(xyz, [f.camera for f in group], images)
            if len(xyz) >= 64:
                return (xyz, rgb), "store points"
        from backends.common.sparse import sparse_from_frames

        try:
            sparse = sparse_from_frames([f.camera for f in group], images, self.config,
                                        sparse_dir, self.config.seed)
        except UgnaError as e:
            return None, f"random (sparse failed: {e})"
        return (sparse.xyz, sparse.rgb), f"sparse ({len(sparse.xyz)} points)"

    # -- rendering -----------------------------------------------------------------------------
    def render(self, cameras: Sequence[Camera],
               appearance: Appearance | None = None) -> RenderOutput:
        """RGB and metric z-depth (alpha-normalised; 0 where the opacity is below
        depth_min_alpha); the appearance picks each scene's colour transform."""
        import torch

        from backends.common.runtime import torch_runtime

        if not self._scenes:
            raise UgnaError("gaussians: render called before fit or load")
        cams = list(cameras)
        rgb = np.zeros((len(cams), cams[0].height, cams[0].width, 3), np.uint8)
        depth = np.zeros(rgb.shape[:3], np.float32)
        with torch_runtime(self.config.cpu_threads()), torch.no_grad():
            for i, cam in enumerate(cams):
                rgb[i], depth[i] = self._render_camera(self._scene_for(cam), cam, appearance)
        return RenderOutput(rgb=rgb, depth=depth)

    def confidence(self, cameras: Sequence[Camera]) -> np.ndarray:
        """`footprint_coverage` of each camera's scene's Gaussian centres weighted by their
        opacity (an even subsample, its weights scaled up to the whole): a cell is covered by
        at least one opaque Gaussian's worth of opacity."""
        import torch

        from ugna.render import even_subsample, footprint_coverage

        if not self._scenes:
            raise UgnaError("gaussians: confidence called before fit or load")
        cams = list(cameras)
        out = np.zeros(len(cams))
        by_scene: dict[str, list[int]] = {}
        for i, cam in enumerate(cams):
            by_scene.setdefault(self._scene_for(cam).name, []).append(i)
        for name, idx in by_scene.items():
            g = self._scenes[name].gaussians
            keep = torch.from_numpy(even_subsample(g.n)).to(g.means.device)
            with torch.no_grad():  # only the subsample leaves the device
                means = g.means[keep].float().cpu().numpy()
                alpha = torch.sigmoid(g.opacity_logits[keep]).float().cpu().numpy()
            out[idx] = footprint_coverage([cams[i] for i in idx], means,
                                          alpha * (g.n / len(keep)))
        return out

    def _rasteriser(self):
        """The rasterise function of this config on this device (`gsplat_path.rasterizer`),
        chosen at the first render and kept (the choice looks up packages and devices)."""
        from backends.gaussians.gsplat_path import rasterizer

        if self._raster is None:
            self._raster = rasterizer(self.config.backend, self._device)
        return self._raster

    def _render_camera(self, scene: FittedScene, cam: Camera, app: Appearance | None):
        import torch

        from backends.gaussians import appearance
        from backends.gaussians.raster import RasterSettings
        from backends.gaussians.train import camera_tensors

        cfg = self.config
        device = self._device
        raster_fn = self._rasteriser()
        g = scene.gaussians  # on `device` (`to`)
        w2c, K = (t.to(device) for t in camera_tensors(cam))
        out = raster_fn(g, w2c, K, cam.width, cam.height, g.degree, RasterSettings.of(cfg))
        bg = torch.tensor(scene.background, device=device)
        img = out["colour"] + out["transmittance"][..., None] * bg
        if cfg.appearance:
            t = appearance.choose(scene.transforms, scene.thumbs, scene.sessions,
                                  None if app is None else app.image,
                                  None if app is None else app.session, cfg.appearance_match_rmse)
            img = appearance.apply(img, torch.as_tensor(t, dtype=torch.float32, device=device))
        alpha = 1.0 - out["transmittance"]
        z = torch.where(alpha >= cfg.depth_min_alpha, out["depth"] / alpha.clamp_min(1e-6),
                        torch.zeros_like(alpha))
        rgb = (img.clamp(0, 1) * 255.0 + 0.5).to(torch.uint8)
        return rgb.cpu().numpy(), z.clamp_min(0).float().cpu().numpy()

    def _scene_for(self, cam: Camera) -> FittedScene:
        scenes = list(self._scenes.values())
        dist = [np.min(np.linalg.norm(s.centres - cam.center, axis=1)) for s in scenes]
        return scenes[int(np.argmin(dist))]

    # -- persistence ---------------------------------------------------------------------------
    def save(self, path: Path) -> None:
        """gaussians.json, one 3DGS gaussians-NN.ply per scene, appearance.npz into `path`."""
        from backends.gaussians.plyio import write_gaussians_ply
        from ugna.data.imageio import atomic_write_bytes
        from ugna.presets import config_to_plain

        if not self._scenes:
            raise UgnaError("gaussians: nothing to save (fit or load first)")
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        scenes, arrays = [], {}
        for k, s in enumerate(self._scenes.values()):
            write_gaussians_ply(path / f"gaussians-{k:02d}.ply", s.gaussians)
            arrays[f"transforms_{k}"], arrays[f"thumbs_{k}"] = s.transforms, s.thumbs
            scenes.append({"name": s.name, "ply": f"gaussians-{k:02d}.ply",
                           "centres": s.centres.tolist(), "background": s.background,
                           "sessions": s.sessions, "stats": s.stats})
        tmp = path / f".{APPEARANCE_FILE}.tmp"
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        tmp.replace(path / APPEARANCE_FILE)
        doc = {"schema_version": SCHEMA_VERSION, "renderer": self.spec.name,
               "config": config_to_plain(self.config), "scenes": scenes}
        atomic_write_bytes(path / STATE_FILE, json.dumps(doc, indent=2).encode())

    @classmethod
    def load(cls, path: Path) -> "GaussiansRenderer":
        """Read what `save` wrote (never fits)."""
        from backends.gaussians.plyio import read_gaussians_ply
        from ugna.presets import apply_overrides
        from ugna.render import read_saved_state

        path = Path(path)
        state = path / STATE_FILE
        doc = read_saved_state(path, STATE_FILE, SCHEMA_VERSION, "gaussians")
        obj = cls(apply_overrides(GaussiansConfig(), doc["config"], str(state)))
        with np.load(path / APPEARANCE_FILE) as arrays:
            for k, s in enumerate(doc["scenes"]):
                obj._scenes[s["name"]] = FittedScene(
                    s["name"], read_gaussians_ply(path / s["ply"]), np.asarray(s["centres"]),
                    list(s["background"]), arrays[f"transforms_{k}"], arrays[f"thumbs_{k}"],
                    list(s["sessions"]), s["stats"])
        return obj


def _moved(g, device):
    """Gaussians `g` with every tensor on `device`."""
    return type(g)(**{k: v.to(device) for k, v in g.tensors().items()})


def colour_points(xyz: np.ndarray, cameras: list[Camera],
                  images: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The points [N, 3] seen by at least one camera, coloured by the first that sees them."""
    rgb = np.zeros((len(xyz), 3), np.uint8)
    seen = np.zeros(len(xyz), bool)
    for cam, im in zip(cameras, images):
        uv, z = cam.project(xyz)
        u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        hit = ~seen & (z > 0) & (u >= 0) & (u < im.shape[1]) & (v >= 0) & (v < im.shape[0])
        rgb[hit] = im[v[hit], u[hit]]
        seen |= hit
    return xyz[seen], rgb[seen]
