"""`NerfRendererBase`: the `Renderer` that `nerf-o` and `nerf-h` both are.

One NeRF per scene of the dataset (`Frame.scene`; the embedded world's streets lie 1 km
apart, Cambridge's scenes are separate captures), each in its own normalised coordinates
(`scene.SceneFrame`). Fits and renders run on the renderer's torch device (`to`; the CPU
unless moved), renders come back as CPU numpy images. A camera is rendered by the scene whose training camera centres are
nearest to it. Fitting writes resumable checkpoints to ``WORKDIR/checkpoints/`` and removes
them once every scene is done; a killed fit started again with the same data and config
resumes where it stopped. A fit's report says which arithmetic its MLPs ran in
(``details.precision``, `backends.nerf.precision`).

Saved state: ``nerf.json`` (schema version, config, per-scene normalisation and training
camera centres, fit statistics; plain JSON) and ``nerf.pt`` (per-scene tensors, loaded with
``weights_only=True``). This module imports torch only inside methods, so that listing the
renderers stays fast; subclasses provide the spec and the recipe hooks.
"""
from __future__ import annotations

import hashlib
import io
import json
import re
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ugna.cameras import Camera
from ugna.errors import UgnaError
from ugna.render import Appearance, FitReport, Renderer, RenderOutput

STATE_JSON = "nerf.json"
STATE_PT = "nerf.pt"
SCHEMA_VERSION = 1
CHECKPOINTS = "checkpoints"


@dataclass
class FittedScene:
    """One scene's fitted NeRF and what is needed to pick it for a camera."""

    name: str
    model: Any  # SceneModel
    centres: np.ndarray  # [C, 3] world positions of its training cameras
    stats: dict
    frames: "TrainingFrames | None" = None  # what renders need of the training images


@dataclass
class TrainingFrames:
    """What a scene keeps of its training images for renders in a lighting it has no images
    of: their sessions, luminance histograms [F, bins] and `backends.common.lighting.Lighting`."""

    sessions: list[str]
    histograms: np.ndarray
    lighting: Any  # backends.common.lighting.Lighting

    def to_tensors(self, prefix: str) -> dict:
        import torch

        return {f"{prefix}::histograms": torch.from_numpy(np.asarray(self.histograms)),
                f"{prefix}::thumbnails": torch.from_numpy(self.lighting.thumbnails),
                f"{prefix}::colour_stats": torch.from_numpy(self.lighting.stats)}

    @classmethod
    def from_tensors(cls, tensors: dict, prefix: str, sessions: list[str] | None):
        """The saved frames of scene `prefix`, or None where the fit predates them."""
        from backends.common.lighting import Lighting

        keys = [f"{prefix}::{k}" for k in ("histograms", "thumbnails", "colour_stats")]
        if sessions is None or not all(k in tensors for k in keys):
            return None
        hist, thumbs, stats = (tensors[k].numpy() for k in keys)
        return cls(list(sessions), hist, Lighting(thumbs, stats))


class NerfRendererBase(Renderer):
    """Shared fit / render / save / load; subclasses set `spec` and the recipe hooks."""

    def __init__(self, config=None):
        super().__init__(config)
        self._scenes: dict[str, FittedScene] = {}
        self._device = "cpu"

    def to(self, device) -> "NerfRendererBase":
        """Fit and render on the torch `device` (the fitted scenes move there)."""
        self._device = device
        for scene in self._scenes.values():
            scene.model.to(device)
        return self

    # -- recipe hooks ---------------------------------------------------------------------
    def histogram_spec(self):
        """`model.HistogramSpec` for NeRF-H's codes, or None (NeRF-O)."""
        return None

    def recipe(self):
        """`train.Recipe`: the loss and its constants."""
        from backends.nerf.train import Recipe

        return Recipe()

    # -- fitting --------------------------------------------------------------------------
    def fit(self, frames: Sequence, store, workdir: Path, progress: bool = True) -> FitReport:
        from backends.nerf.precision import env_precision
        from backends.common.runtime import torch_runtime
        from backends.common.sparse import load_points

        env_precision()  # a bad UGNA_PRECISION is an error before any work
        t0 = time.perf_counter()
        groups = _group_by_scene(frames)
        if not groups:
            raise UgnaError(f"{self.spec.name}: no frames to fit")
        points = load_points(store.root)
        total = sum(len(g) for g in groups.values())
        ckpt_dir = Path(workdir) / CHECKPOINTS
        self._scenes = {}
        with torch_runtime(self.config.threads):
            for name, group in groups.items():
                budget = self.config.max_seconds * len(group) / total
                self._scenes[name] = self._fit_scene(name, group, store, points, ckpt_dir,
                                                     budget, progress)
            precision = self.precision(next(iter(self._scenes.values())).model)
        shutil.rmtree(ckpt_dir, ignore_errors=True)
        details = {name: s.stats for name, s in self._scenes.items()}
        return FitReport(time.perf_counter() - t0, frames=total,
                         details={"scenes": details, "precision": precision.to_dict()})

    def precision(self, model):
        """`precision.Choice` of `model`'s MLPs (one of this renderer's scene models) at the
        current torch thread count (fits run at `threads`, renders at `render_threads`)."""
        from backends.nerf.precision import resolve

        return resolve(self.config, model, self.recipe().nerfw)

    @classmethod
    def listing_notes(cls) -> list[str]:
        """Lines for ``ugna renderers``: the precision a default fit gets on this machine, from
        the environment, the preset or the probe cache (no torch, no probe)."""
        from backends.nerf.precision import describe
        from ugna.render import renderer_config

        return [describe(renderer_config(cls.spec.name))]

    def _fit_scene(self, name: str, group: list, store, points, ckpt_dir: Path, budget: float,
                   progress: bool) -> FittedScene:
        import torch

        from backends.common.runtime import scene_seed
        from backends.nerf.scene import frame_bounds, scene_frame
        from backends.nerf.train import seeded_model, train_scene, training_rays

        cfg = self.config
        cams = [f.camera for f in group]
        frame = scene_frame(cams, cfg, points, frame_bounds(store.meta, group))
        seed = scene_seed(cfg.seed, name)
        model = seeded_model(lambda: self._new_model(frame), seed).to(self._device)
        generator = torch.Generator(device=self._device).manual_seed(seed)
        images = [store.image(f) for f in group]
        rays = training_rays(cams, images, frame, cfg.train_scale, self._bins()).to(self._device)
        ckpt = ckpt_dir / f"{_slug(name)}.pt"
        signature = self._signature(name, group)
        seed_s, seed_note = 0.0, ""
        if cfg.grid_seed != "off" and model.grid is not None:
            pts, seed_s, seed_note = self._seed_points(name, group, store, ckpt_dir, signature,
                                                       progress)
            if pts is not None:
                model.grid.seed(torch.from_numpy(frame.to_unit(pts)).float().to(self._device),
                                cfg.grid_seed_dilate)
        if budget > 0 and seed_s > 0:  # the reconstruction counts against the cap
            budget = max(budget - seed_s, 0.1 * budget)
        stats = train_scene(model, rays, cfg, self.recipe(), generator, ckpt, signature,
                            budget, progress, desc=f"{self.spec.name} {name}")
        self.finish_scene(model, rays)
        info = {**asdict(stats), "frames": len(group), "rays": rays.count,
                "seed_seconds": round(seed_s, 2),
                "seed_share": model.grid.seed_share() if model.grid is not None else 1.0,
                **({"seed_skipped": seed_note} if seed_note else {}),
                "normalisation": frame.source, "near": frame.near / frame.scale,
                "far": frame.far / frame.scale, "sessions": [f.session for f in group]}
        return FittedScene(name, model, np.stack([c.center for c in cams]), info,
                           self.training_frames(group, images, rays))

    def training_frames(self, group: list, images: list, rays) -> TrainingFrames | None:
        """Hook: what renders keep of the training images (NeRF-H: `TrainingFrames`)."""
        return None

    def _seed_points(self, name: str, group: list, store, scratch: Path, signature: str,
                     progress: bool) -> tuple[np.ndarray | None, float, str]:
        """(world points [N, 3] of the `points` reconstruction of one scene's frames or None,
        the seconds it took, why it is None). Cached beside the checkpoints with its time, so
        that a resumed fit neither reconstructs again nor gets a larger training budget. A
        scene the reconstruction cannot handle (too little texture) is fitted unseeded."""
        import importlib.util

        from ugna.data.imageio import atomic_write_bytes
        from ugna.render import renderer_config

        cache = Path(scratch) / f"{_slug(name)}-{signature[:12]}.seed.npz"
        if cache.is_file():
            with np.load(cache, allow_pickle=False) as data:
                return np.asarray(data["points"]), float(data["seconds"]), ""
        missing = [m for m in ("pycolmap", "open3d", "cv2") if importlib.util.find_spec(m) is None]
        if missing:
            raise UgnaError(f"{self.spec.name}: grid_seed=points needs {', '.join(missing)} "
                            "(the points backend's reconstruction); install them or set "
                            "grid_seed: off")
        from ugna.render import get_renderer

        t0 = time.perf_counter()  # the points backend's reconstruction, found by the registry
        rec = get_renderer("points")(renderer_config("points", self.config.grid_seed_preset))
        model_dir = Path(scratch) / f"{_slug(name)}-seed-model"
        try:
            _, dense, _ = rec.reconstruct_scene(group, store, model_dir, progress)
        except UgnaError as e:
            return None, time.perf_counter() - t0, f"not reconstructed: {e}"
        finally:
            shutil.rmtree(model_dir, ignore_errors=True)
        pts = np.asarray(dense.points, np.float64)
        seconds = time.perf_counter() - t0
        if not len(pts):
            return None, seconds, "the reconstruction has no points"
        buf = io.BytesIO()
        np.savez(buf, points=pts, seconds=np.float64(seconds))
        atomic_write_bytes(cache, buf.getvalue())
        return pts, seconds, ""

    def finish_scene(self, model, rays) -> None:
        """Hook after a scene's training (NeRF-H: embedding infill and mean appearance)."""

    def _bins(self) -> int:
        spec = self.histogram_spec()
        return spec.bins if spec is not None else 10

    def _new_model(self, frame):
        from backends.nerf.model import SceneModel

        return SceneModel(self.config, frame, self.histogram_spec())

    def _signature(self, name: str, group: list) -> str:
        from ugna.presets import config_to_plain

        doc = {"renderer": self.spec.name, "config": config_to_plain(self.config), "scene": name,
               "frames": [[f.name, f.camera.to_dict()] for f in group]}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()

    # -- rendering ------------------------------------------------------------------------
    def render(self, cameras: Sequence[Camera], appearance: Appearance | None = None) -> RenderOutput:
        import torch

        from backends.common.runtime import torch_runtime

        if not self._scenes:
            raise UgnaError(f"{self.spec.name} renderer is not fitted: call fit() or load()")
        cams = list(cameras)
        if not cams:
            raise UgnaError("render: no cameras given")
        h, w = cams[0].height, cams[0].width
        if any((c.height, c.width) != (h, w) for c in cams):
            raise UgnaError("render: all cameras of one call must share one image size")
        rgb = np.zeros((len(cams), h, w, 3), np.uint8)
        depth = np.zeros((len(cams), h, w), np.float32)
        with torch_runtime(self.config.render_threads or torch.get_num_threads()):
            for i, cam in enumerate(cams):
                rgb[i], depth[i] = self._render_camera(self._scene_for(cam), cam, appearance)
        return RenderOutput(rgb=rgb, depth=depth)

    def _render_camera(self, scene: FittedScene, cam: Camera, appearance) -> tuple[np.ndarray, np.ndarray]:
        from backends.nerf.pipeline import render_image_rays
        from backends.nerf.rays import camera_rays
        from backends.nerf.train import pass_settings

        model = scene.model
        origins, dirs = (t.to(self._device) for t in camera_rays(cam, model.frame))
        settings = pass_settings(self.config, model, self.recipe(), training=False)
        rgb, depth = render_image_rays(model, origins, dirs, settings, self.config.chunk_rays,
                                       self.appearance_code(scene, appearance))
        image = (rgb.cpu().numpy() * 255.0 + 0.5).astype(np.uint8).reshape(cam.height, cam.width, 3)
        image = self.finish_image(scene, image, appearance)
        # float64 division whatever the type of `scale`, so a loaded model gives the same bits
        z = (depth.cpu().numpy().astype(np.float64) / float(model.frame.scale)).astype(np.float32)
        z = z.reshape(cam.height, cam.width)
        return image, z

    def appearance_code(self, scene: FittedScene, appearance: Appearance | None):
        """The appearance code [A] to render with, or None (NeRF-O has none)."""
        return None

    def finish_image(self, scene: FittedScene, image: np.ndarray,
                     appearance: Appearance | None) -> np.ndarray:
        """Hook on each rendered image [H, W, 3] uint8 (NeRF-H: an unseen lighting)."""
        return image

    def _scene_for(self, cam: Camera) -> FittedScene:
        best, best_d = None, np.inf
        for scene in self._scenes.values():
            d = float(np.min(np.linalg.norm(scene.centres - cam.center, axis=1)))
            if d < best_d:
                best, best_d = scene, d
        return best

    # -- persistence ----------------------------------------------------------------------
    def save(self, path: Path) -> None:
        import io

        import torch

        from ugna.data.imageio import atomic_write_bytes
        from ugna.presets import config_to_plain

        if not self._scenes:
            raise UgnaError(f"{self.spec.name} renderer is not fitted: nothing to save")
        path = Path(path)
        buf = io.BytesIO()
        tensors = {name: s.model.state_dict() for name, s in self._scenes.items()}
        for name, s in self._scenes.items():
            if s.frames is not None:
                tensors.update(s.frames.to_tensors(name))
        torch.save(tensors, buf)
        atomic_write_bytes(path / STATE_PT, buf.getvalue())
        doc = {"schema_version": SCHEMA_VERSION, "renderer": self.spec.name,
               "config": config_to_plain(self.config),
               "scenes": [{"name": s.name, "frame": s.model.frame.to_dict(),
                           "centres": s.centres.tolist(), "stats": s.stats}
                          for s in self._scenes.values()]}
        atomic_write_bytes(path / STATE_JSON, json.dumps(doc, indent=1).encode())

    @classmethod
    def load(cls, path: Path) -> "NerfRendererBase":
        from backends.nerf.config import current_keys
        from backends.nerf.scene import SceneFrame
        from backends.nerf.train import seeded_model
        from ugna.data.files import load_torch_dict
        from ugna.presets import build_config

        path = Path(path)
        doc = _read_state(path, cls.spec.name)
        self = cls(build_config(cls.spec.config, current_keys(doc["config"]),
                                source=str(path / STATE_JSON)))
        tensors = load_torch_dict(path / STATE_PT, f"{cls.spec.name} weights")
        for item in doc["scenes"]:
            frame = SceneFrame.from_dict(item["frame"])
            model = seeded_model(lambda: self._new_model(frame), 0)
            _load_scene_state(model, tensors.get(item["name"]), path / STATE_PT, item["name"])
            frames = TrainingFrames.from_tensors(tensors, item["name"],
                                                 item["stats"].get("sessions"))
            self._scenes[item["name"]] = FittedScene(item["name"], model,
                                                     np.asarray(item["centres"]), item["stats"],
                                                     frames)
        return self


def _load_scene_state(model, state, path: Path, scene: str) -> None:
    """Load one scene's state dict from the weights file, or say what is wrong with it."""
    import torch

    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise UgnaError(f"{path}: no state dict (parameter name -> tensor) for scene {scene!r}")
    try:
        model.load_state_dict(state)
    except RuntimeError:
        raise UgnaError(f"{path}: the weights of scene {scene!r} do not fit the network "
                        f"{STATE_JSON} describes (missing, extra or mis-shaped tensors)") from None


def _read_state(path: Path, name: str) -> dict:
    from ugna.data.files import read_json_object

    p = path / STATE_JSON
    if not p.is_file() or not (path / STATE_PT).is_file():
        raise UgnaError(f"{path}: no {STATE_JSON} / {STATE_PT}; not a saved {name} renderer")
    doc = read_json_object(p, STATE_JSON)
    if doc.get("schema_version") != SCHEMA_VERSION or doc.get("renderer") != name:
        raise UgnaError(f"{p}: saved by {doc.get('renderer')!r} schema "
                        f"{doc.get('schema_version')!r}; expected {name!r} schema {SCHEMA_VERSION}")
    return doc


def _group_by_scene(frames: Sequence) -> dict[str, list]:
    groups: dict[str, list] = {}
    for f in frames:
        groups.setdefault(f.scene, []).append(f)
    return groups


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "scene"
