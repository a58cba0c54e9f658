"""The `mesh` and `points` renderers: fit = sparse + dense reconstruction, render = pyrender."""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import ClassVar, Sequence

import numpy as np

from backends import gl_system_check
from backends.mesh.config import MeshConfig, PointsConfig, ReconstructionConfig
from backends.mesh.fusion import DenseModel
from backends.common.sparse import MODEL_DIR, SparseModel
from ugna.cameras import Camera
from ugna.errors import UgnaError
from ugna.render import Appearance, FitReport, Renderer, RendererSpec, RenderOutput

STATE_FILE = "reconstruction.json"
MESH_FILE = "mesh.ply"
POINTS_FILE = "points.ply"
TEXTURE_DIR = "textures"
SCHEMA_VERSION = 1
REQUIRES = ("pycolmap", "open3d", "pyrender", "cv2")


def group_by_scene(frames: list) -> dict[str, list]:
    """Frames grouped by `Frame.scene`, in first-seen order."""
    groups: dict[str, list] = {}
    for f in frames:
        groups.setdefault(f.scene, []).append(f)
    return groups


def mean_colour(images: list[np.ndarray]) -> list[float]:
    """Mean RGB of the images (each [H, W, 3] uint8)."""
    return [float(c) for c in np.mean([im.reshape(-1, 3).mean(0) for im in images], axis=0)]


BORDER_BAND = 0.03
"""Width of the image border band sampled by `border_colour`, fraction of the shorter side."""


BACKDROP_TOL = 24
"""Largest per-channel difference (grey levels) from the border colour of a backdrop pixel."""


def _border_pixels(images: list[np.ndarray], band: float) -> np.ndarray:
    """The pixels [M, 3] of the images' border bands (each image [H, W, 3] uint8)."""
    rings = []
    for im in images:
        b = max(1, int(round(band * min(im.shape[:2]))))
        rings += [im[:b].reshape(-1, 3), im[-b:].reshape(-1, 3),
                  im[b:-b, :b].reshape(-1, 3), im[b:-b, -b:].reshape(-1, 3)]
    return np.concatenate(rings)


def border_colour(images: list[np.ndarray], band: float = BORDER_BAND) -> list[float]:
    """Per-channel median RGB of the images' border bands (each [H, W, 3] uint8).

    What surrounds the subject (a backdrop, sky, a wall) is what a view shows where nothing
    was reconstructed; the median ignores the subject where it crosses the border.
    """
    return [float(c) for c in np.median(_border_pixels(images, band), axis=0)]


def backdrop_share(images: list[np.ndarray], band: float = BORDER_BAND,
                   tol: int = BACKDROP_TOL) -> float:
    """Share of the border-band pixels within `tol` grey levels (every channel) of their median
    colour: near 1 for an object on a uniform backdrop, well below for a scene filling the
    frame (dino 0.98; fox, fern and the embedded worlds 0.17-0.50)."""
    px = _border_pixels(images, band).astype(np.int16)
    med = np.median(px, axis=0)
    return float(np.mean(np.abs(px - med).max(axis=1) <= tol))


BLEND_DEPTH_FILL = 0.002
"""`colour: blend`: depth holes up to this fraction of the image (gaps between splats, mesh
pinholes) are filled before the images are reprojected through the depth."""


VISIBILITY_MAX_SIZE = 320
"""`colour: blend`: the geometry's depth at a source image, which tells where that image sees
a surface point, is drawn at most this many pixels on a side."""


def texture_views(frames: list, store, cfg: ReconstructionConfig):
    """The frames' images at `cfg.texture_max_size` as `blend.TextureViews`."""
    from backends.mesh.blend import TextureViews
    from backends.common.views import resize_view

    views = [resize_view(f.camera, store.image(f), cfg.texture_max_size) for f in frames]
    return TextureViews([v.camera for v in views], [v.rgb for v in views],
                        [f.session for f in frames])


def save_textures(textures, folder: Path) -> list[dict]:
    """Each texture view as ``folder/NNNNN.png``; returns the cameras, in order, for the
    saved state."""
    from ugna.data.imageio import atomic_write_bytes, encode_png

    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    for i, image in enumerate(textures.images):
        atomic_write_bytes(folder / f"{i:05d}.png", encode_png(image))
    return [{**c.to_dict(), "session": s} for c, s in zip(textures.cameras, textures.sessions)]


def load_textures(cameras: list, folder: Path, state: Path):
    """The texture views `save_textures` wrote (one `UgnaError` naming what is wrong)."""
    from backends.mesh.blend import TextureViews
    from ugna.data.imageio import read_image

    cams, images, sessions = [], [], []
    for i, d in enumerate(cameras):
        try:
            cam = Camera.from_dict(d)
            sessions.append(str(d["session"]))
        except (KeyError, TypeError, ValueError) as e:
            raise UgnaError(f"{state}: texture camera {i}: {e}") from None
        image = read_image(folder / f"{i:05d}.png")
        if image.shape[:2] != (cam.height, cam.width):
            raise UgnaError(f"{folder / f'{i:05d}.png'}: {image.shape[1]}x{image.shape[0]}, "
                            f"its camera in {state.name} is {cam.width}x{cam.height}")
        cams.append(cam)
        images.append(image)
    return TextureViews(cams, images, sessions)


class _Reconstructed(Renderer):
    """Shared fit / save / load of the two backends; subclasses choose what is drawn."""

    spec: ClassVar[RendererSpec]

    def __init__(self, config: ReconstructionConfig | None = None):
        super().__init__(config)
        self.dense: DenseModel | None = None
        self.sparse: SparseModel | None = None
        self.info: dict = {}
        self._sparse_dir: Path | None = None
        self._raster = None
        self.textures = None  # blend.TextureViews (colour: blend)
        self._source_depths: dict[int, np.ndarray] = {}

    # -- fitting -------------------------------------------------------------------------------
    def fit(self, frames: Sequence | None, store, workdir: Path,
            progress: bool = True) -> FitReport:
        """Reconstruct from `frames` (default: the store's real train frames) into `workdir`.

        Each scene (``Frame.scene``) is reconstructed on its own and the results are merged; a
        scene with fewer than 2 frames, or too little texture to triangulate, is skipped (and
        named in ``info["skipped_scenes"]``) unless no scene is left.
        """
        t0 = time.perf_counter()
        if frames is None:
            frames = store.frames(split="train", synthetic=False)
        workdir = Path(workdir)
        shutil.rmtree(workdir / MODEL_DIR, ignore_errors=True)
        parts, skipped = {}, {}
        for k, (scene, group) in enumerate(group_by_scene(list(frames)).items()):
            try:
                parts[scene] = self.reconstruct_scene(group, store,
                                                      workdir / MODEL_DIR / f"{k:02d}", progress)
            except UgnaError as e:
                skipped[scene] = str(e)
        if not parts:
            raise UgnaError(f"{self.spec.name}: nothing could be reconstructed: "
                            + "; ".join(f"{s}: {why}" for s, why in skipped.items()))
        self._merge(parts, skipped)
        self._sparse_dir, self._raster, self._source_depths = workdir / MODEL_DIR, None, {}
        kept = [f for f in frames if f.scene in parts]
        self.textures = texture_views(kept, store, self.config) if self.config.colour == "blend" else None
        seconds = time.perf_counter() - t0
        self.info["fit_seconds"] = round(seconds, 3)
        return FitReport(seconds=seconds, frames=sum(p[2]["frames"] for p in parts.values()),
                         details=dict(self.info))

    def reconstruct_scene(self, frames: list, store, model_dir: Path,
                          progress: bool = True) -> tuple[SparseModel, DenseModel, dict]:
        """Sparse + dense reconstruction of one scene's `frames` (COLMAP model written to
        `model_dir`): (sparse model, fused model, statistics). `fit` merges the scenes'; other
        backends use it for geometry (NeRF's seeded occupancy grid)."""
        from backends.mesh.dense import reconstruct_dense, world_up
        from backends.mesh.environment import elevation_sums
        from backends.common.sparse import sparse_from_frames
        from backends.common.views import resize_view

        if len(frames) < 2:
            raise UgnaError(f"needs at least 2 posed frames, got {len(frames)}")
        cfg, t0 = self.config, time.perf_counter()
        images = [store.image(f) for f in frames]
        sparse = sparse_from_frames([f.camera for f in frames], images, cfg, model_dir, cfg.seed)
        t_sparse = time.perf_counter() - t0
        views = [resize_view(f.camera, im, cfg.dense_max_size) for f, im in zip(frames, images)]
        dense, stats = reconstruct_dense(views, sparse.xyz, cfg, progress)
        up = world_up(views)
        env_sums, env_counts = elevation_sums([f.camera for f in frames], images, up)
        stats.update(up=up.tolist(), elevation_sums=env_sums.tolist(),
                     elevation_counts=env_counts.tolist())
        stats.update(frames=len(frames), model_dir=model_dir.name, mean_rgb=mean_colour(images),
                     border_rgb=border_colour(images),
                     backdrop_share=round(backdrop_share(images), 4),
                     dense_size=max(views[0].camera.width, views[0].camera.height),
                     sparse_points=int(len(sparse.xyz)),
                     sparse_error_px=round(float(np.median(sparse.error)), 4),
                     sparse_seconds=round(t_sparse, 3),
                     dense_seconds=round(time.perf_counter() - t0 - t_sparse, 3))
        return sparse, dense, stats

    def _merge(self, parts: dict[str, tuple], skipped: dict[str, str]) -> None:
        """Concatenate the scenes' models; record the background colour and statistics."""
        from backends.mesh.environment import environment
        from backends.mesh.fusion import concat_models
        from backends.common.sparse import concat_sparse

        sparse, dense, stats = zip(*parts.values())
        self.sparse, self.dense = concat_sparse(list(sparse)), concat_models(list(dense))
        env_sums = sum(np.asarray(s.pop("elevation_sums")) for s in stats)
        env_counts = sum(np.asarray(s.pop("elevation_counts")) for s in stats)
        up = np.average([s.pop("up") for s in stats], axis=0, weights=[s["frames"] for s in stats])
        mode, weights = self.config.background, [s["frames"] for s in stats]
        share = float(np.average([s["backdrop_share"] for s in stats], weights=weights))
        backdrop = share >= self.config.backdrop_min_share
        if mode == "auto":
            mode = "border" if backdrop else "mean"
        bg = [0.0, 0.0, 0.0]
        if mode in ("mean", "border"):
            bg = np.average([s[f"{mode}_rgb"] for s in stats], axis=0, weights=weights)
        bg = [int(round(c)) for c in bg]
        # without a backdrop (auto), what a large hole shows is unknown: inpaint every hole
        inpaint_max = (self.config.inpaint_max if backdrop or self.config.background != "auto"
                       else 1.0)
        # a view that drew nothing shows the environment (a scene), or the backdrop
        env = (environment(env_sums, env_counts).tolist()
               if self.config.background == "auto" and not backdrop else None)
        self.info = {"background": bg, "backdrop_share": round(share, 4),
                     "inpaint_max": inpaint_max, "environment": env,
                     "up": (up / np.linalg.norm(up)).tolist(),
                     "scene_scale": float(np.median([s["scene_scale"] for s in stats])),
                     "dense_size": int(np.median([s["dense_size"] for s in stats])),
                     "scenes": dict(zip(parts, stats)), "skipped_scenes": skipped,
                     "model_dirs": [s["model_dir"] for s in stats],
                     "vertices": int(len(self.dense.vertices)),
                     "triangles": int(len(self.dense.faces)), "points": int(len(self.dense.points)),
                     "sparse_points": int(len(self.sparse.xyz))}

    # -- rendering -----------------------------------------------------------------------------
    def _geometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(positions, colours, faces or None) to draw."""
        raise NotImplementedError

    def _make_raster(self):
        from backends.mesh.raster import Raster

        pos, col, faces = self._geometry()
        return Raster(pos, col, faces, tuple(self.info["background"]), self.info["scene_scale"],
                      point_size=getattr(self.config, "point_size", 1.0),
                      point_size_ref=self.info["dense_size"],
                      inpaint_empty=self.config.inpaint_empty,
                      inpaint_max=self.info.get("inpaint_max", self.config.inpaint_max),
                      environment=self.info.get("environment"), up=self.info.get("up"))

    def render(self, cameras: Sequence[Camera],
               appearance: Appearance | None = None) -> RenderOutput:
        """RGB and metric z-depth of each camera. With ``colour: blend`` and ``appearance:
        match``, `appearance` picks the sources' session or, for a session without training
        images, the lighting (`backends.common.lighting`); otherwise it is ignored."""
        if self.dense is None:
            raise UgnaError(f"{self.spec.name}: render called before fit or load")
        if self._raster is None:
            self._raster = self._make_raster()
        cams = list(cameras)
        if self.textures is None:
            return self._raster.render(cams)
        if not cams:
            raise ValueError("render needs at least one camera")
        if len({(c.width, c.height) for c in cams}) > 1:
            raise ValueError("all cameras of one render call must share a size")
        if self.config.appearance == "none":
            appearance = None
        out = [self._render_blended(c, appearance) for c in cams]
        return RenderOutput(np.stack([o[0] for o in out]), np.stack([o[1] for o in out]))

    def confidence(self, cameras: Sequence[Camera]) -> np.ndarray:
        """`footprint_coverage` of the drawn geometry (mesh vertices or fused points, an even
        subsample): where a view looks at what the training frames did not reconstruct, the
        render shows holes or the background."""
        from ugna.render import even_subsample, footprint_coverage

        if self.dense is None:
            raise UgnaError(f"{self.spec.name}: confidence called before fit or load")
        pos = self._geometry()[0]
        return footprint_coverage(list(cameras), pos[even_subsample(len(pos))])

    def _render_blended(self, cam: Camera,
                        appearance: Appearance | None) -> tuple[np.ndarray, np.ndarray]:
        """One camera with `colour: blend`: the geometry's depth, the training images
        reprojected through it (those of the appearance's session where it has some), the
        raster's hole handling for what none covers, then the lighting of an unseen session."""
        from backends.mesh.blend import blend_colour
        from backends.mesh.depth import fill_holes

        session = appearance.session if appearance is not None else None
        drawn, depth = self._raster.draw(cam)
        surface = fill_holes(depth, BLEND_DEPTH_FILL)  # splat gaps, pinholes of the mesh
        rgb, covered = blend_colour(cam, surface, drawn, self.textures, self._source_depth,
                                    self.config, session)
        rgb = self._raster.finish(rgb, covered, cam)
        if (appearance is not None and appearance.image is not None
                and session not in self.textures.sessions):
            rgb = self.textures.lighting.transfer(rgb, appearance.image)
        return rgb, depth

    def _source_depth(self, i: int) -> np.ndarray:
        """The geometry's depth at texture view i, at most `VISIBILITY_MAX_SIZE` pixels on a
        side (drawn once per process, then kept)."""
        from backends.common.views import fit_size

        if i not in self._source_depths:
            cam = self.textures.cameras[i]
            small = cam.scaled(*fit_size(cam.width, cam.height, VISIBILITY_MAX_SIZE))
            self._source_depths[i] = self._raster.draw(small, depth_only=True)[1]
        return self._source_depths[i]

    # -- persistence ---------------------------------------------------------------------------
    def save(self, path: Path) -> None:
        """mesh.ply, points.ply, the COLMAP sparse model and reconstruction.json into `path`."""
        from backends.common.plyio import write_mesh_ply, write_points_ply
        from ugna.data.imageio import atomic_write_bytes
        from ugna.presets import config_to_plain

        if self.dense is None:
            raise UgnaError(f"{self.spec.name}: nothing to save (fit or load first)")
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        d = self.dense
        write_mesh_ply(path / MESH_FILE, d.vertices, d.faces, d.vertex_rgb)
        write_points_ply(path / POINTS_FILE, d.points, d.point_rgb)
        src, dst = Path(self._sparse_dir), path / MODEL_DIR
        if src.resolve() != dst.resolve():
            shutil.rmtree(dst, ignore_errors=True)
            shutil.copytree(src, dst)
        doc = {"schema_version": SCHEMA_VERSION, "renderer": self.spec.name,
               "config": config_to_plain(self.config), "info": self.info}
        if self.textures is not None:
            doc["textures"] = save_textures(self.textures, path / TEXTURE_DIR)
        atomic_write_bytes(path / STATE_FILE, json.dumps(doc, indent=2).encode())

    @classmethod
    def load(cls, path: Path) -> "_Reconstructed":
        """Read what `save` wrote (never reconstructs)."""
        from backends.common.plyio import read_mesh_ply, read_points_ply
        from backends.common.sparse import concat_sparse, read_sparse
        from ugna.presets import apply_overrides
        from ugna.render import read_saved_state

        path = Path(path)
        state = path / STATE_FILE
        doc = read_saved_state(path, STATE_FILE, SCHEMA_VERSION, cls.spec.name)
        obj = cls(apply_overrides(cls.spec.config(), doc["config"], str(state)))
        vertices, faces, vrgb = read_mesh_ply(path / MESH_FILE)
        points, prgb = read_points_ply(path / POINTS_FILE)
        obj.dense = DenseModel(vertices, faces, vrgb, points, prgb)
        obj.sparse = concat_sparse([read_sparse(path / MODEL_DIR / d)
                                    for d in doc["info"]["model_dirs"]])
        obj.info, obj._sparse_dir = doc["info"], path / MODEL_DIR
        if "textures" in doc:
            obj.textures = load_textures(doc["textures"], path / TEXTURE_DIR, state)
        return obj


def _reconstructed_spec(name: str, description: str, config: type) -> RendererSpec:
    """The spec both drawings of the reconstruction share: GL, depth, appearance, confidence."""
    return RendererSpec(name=name, description=description, config=config, requires=REQUIRES,
                        system_check=gl_system_check, depth=True, appearance=True,
                        confidence=True)


class MeshRenderer(_Reconstructed):
    """The fused vertex-coloured mesh, drawn unlit."""

    spec = _reconstructed_spec(
        "mesh", "pycolmap known-pose SfM + OpenCV multi-view depth fused by open3d into a "
                "vertex-coloured mesh, drawn with pyrender", MeshConfig)

    def _geometry(self):
        return self.dense.vertices, self.dense.vertex_rgb, self.dense.faces


class PointsRenderer(_Reconstructed):
    """The fused coloured point cloud, drawn as splats."""

    spec = _reconstructed_spec(
        "points", "the mesh backend's fused coloured point cloud, drawn as pyrender point splats",
        PointsConfig)

    def _geometry(self):
        return self.dense.points, self.dense.point_rgb, None
