"""The kept world (``DATA/world/``) and its renderer, shared by the generator and the oracle.

Layout::

    DATA/world/
      world.json       format version, render settings, scenes (transform, valid region,
                       facades), appearances, session -> appearance, transient objects
      <scene>.glb      static meshes of one scene in world coordinates, textures embedded

`load_world` reads them back; `World.render` draws cameras exactly as the generator did (the
generator renders through this same class), so ground truth at a dataset pose reproduces the
stored image. One pyrender scene holds every street (they are `scene_spacing` apart, farther
than `zfar`); a session swaps the light, the sky and the transient-object mesh. The GL context
is created lazily in the rendering process (see `ugna.gl`): do not fork after rendering.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from ugna.cameras import Camera
from ugna.data.synth.appearance import NEUTRAL, Appearance, camera_lut, postprocess
from ugna.data.synth.layout import transient_builder
from ugna.errors import DataError, UgnaError

WORLD_DIR = "world"
WORLD_JSON = "world.json"
FORMAT_VERSION = 1
ZNEAR = 0.1


def write_world(world_dir: Path, doc: dict, scenes: dict) -> None:
    """Write ``world.json`` and one GLB per scene (`scenes`: name -> {mesh name: trimesh})."""
    import trimesh

    world_dir.mkdir(parents=True, exist_ok=True)
    for name, meshes in scenes.items():
        glb = trimesh.Scene({k: meshes[k] for k in sorted(meshes)}).export(file_type="glb")
        (world_dir / f"{name}.glb").write_bytes(glb)
    (world_dir / WORLD_JSON).write_text(json.dumps({"format_version": FORMAT_VERSION, **doc}, indent=1))


def load_world(root: str | Path) -> "World":
    """The world kept in a synth dataset (`root` = the store root or its ``world/`` folder)."""
    root = Path(root)
    wdir = root if (root / WORLD_JSON).is_file() else root / WORLD_DIR
    path = wdir / WORLD_JSON
    if not path.is_file():
        raise DataError(root, f"no {WORLD_DIR}/{WORLD_JSON}: not an embedded-world dataset "
                              "(create one with `ugna data synth`)")
    doc = json.loads(path.read_text())
    if doc.get("format_version") != FORMAT_VERSION:
        raise DataError(path, f"world format {doc.get('format_version')!r}, expected {FORMAT_VERSION}")
    return World(wdir, doc)


class World:
    """Ground-truth renderer of the embedded world. Use as a context manager, or `close()`."""

    def __init__(self, world_dir: Path, doc: dict):
        self.dir = world_dir
        self.doc = doc
        self.scenes: list[str] = list(doc["scenes"])
        self.sessions: dict[str, str] = dict(doc["sessions"])  # session -> appearance key
        self.zfar = float(doc["render"]["zfar"])
        self._transforms = {n: np.asarray(s["transform"]) for n, s in doc["scenes"].items()}
        self._gl = None  # lazily: (pid, renderer, pyrender scene, state)

    # -- queries ---------------------------------------------------------------------------
    def appearance(self, session: str | None) -> Appearance:
        """The appearance of a session (or appearance key); `None` = `NEUTRAL`."""
        if session is None:
            return NEUTRAL
        key = self._appearance_key(session)
        return Appearance.from_dict(self.doc["appearances"][key])

    def _appearance_key(self, session: str) -> str:
        if session in self.sessions:
            return self.sessions[session]
        if session in self.doc["appearances"]:
            return session
        raise UgnaError(f"unknown session {session!r}; known: {', '.join(self.sessions)}")

    def scene_of(self, camera: Camera) -> str:
        """The scene whose street origin is nearest to the camera centre."""
        c = camera.center
        return min(self.scenes, key=lambda n: np.linalg.norm(self._transforms[n][:3, 3] - c))

    def to_street(self, scene: str, points: np.ndarray) -> np.ndarray:
        """World points [N, 3] -> that scene's street frame [N, 3] (x along the street, m)."""
        t = self._transforms[scene]
        return (np.asarray(points, dtype=np.float64).reshape(-1, 3) - t[:3, 3]) @ t[:3, :3]

    def in_valid_region(self, scene: str, points: np.ndarray) -> np.ndarray:
        """Whether world points [N, 3] lie where cameras may stand in `scene` -> bool [N]."""
        p = self.to_street(scene, points)
        reg = self.doc["scenes"][scene]["valid_region"]
        return np.all([(p[:, i] >= reg[k][0]) & (p[:, i] <= reg[k][1]) for i, k in enumerate("xyz")], 0)

    def transients(self, session: str | None) -> dict[str, list[dict]]:
        """Transient objects of a session per scene (street frame, plain data); none for `None`."""
        if session is None:
            return {n: [] for n in self.scenes}
        return self.doc["transients"][self._appearance_key(session)]

    def geometry(self, scene: str, session: str | None = None):
        """All triangles of `scene` (static + the session's transients) as one world-space
        `trimesh.Trimesh`: ground truth for geometry checks and reconstruction metrics."""
        import trimesh

        parts = list(self._glb(scene).geometry.values())
        objs = self.transients(session)[scene]
        if objs:
            parts.append(transient_builder(objs).to_trimesh(self._transforms[scene]))
        return trimesh.util.concatenate([trimesh.Trimesh(p.vertices, p.faces, process=False) for p in parts])

    def _glb(self, scene: str):
        import trimesh

        return trimesh.load(self.dir / f"{scene}.glb", force="scene", process=False)

    # -- rendering -------------------------------------------------------------------------
    def render(self, cameras: Sequence[Camera], session: str | None = None,
               scene: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Render cameras (one image size) under a session's appearance.

        Returns rgb uint8 [B, H, W, 3] and metric z-depth float32 [B, H, W] (0 = sky).
        `session=None`: the neutral static world (no transients). `scene`, if given, is checked
        against each camera's position (every scene is drawn anyway).
        """
        cams = list(cameras)
        if not cams:
            raise ValueError("render needs at least one camera")
        w, h = cams[0].width, cams[0].height
        if any((c.width, c.height) != (w, h) for c in cams):
            raise ValueError("all cameras of one render call must share one image size")
        if scene is not None and scene not in self.scenes:
            raise UgnaError(f"unknown scene {scene!r}; known: {', '.join(self.scenes)}")
        for c in cams:
            if scene is not None and self.scene_of(c) != scene:
                raise UgnaError(f"camera at {np.round(c.center, 2).tolist()} is not in scene {scene!r}")
        state = self._gl_state(w, h)
        app = self._apply_appearance(state, session)
        lut = camera_lut(app)
        rgb = np.empty((len(cams), h, w, 3), np.uint8)
        depth = np.empty((len(cams), h, w), np.float32)
        for i, cam in enumerate(cams):
            color, d = self._draw(state, cam)
            rgb[i] = postprocess(color, d, _camera_rays(cam), cam.c2w[:3, :3], app, lut)
            depth[i] = d
        return rgb, depth

    def _draw(self, state: dict, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
        from ugna.gl import pyrender_intrinsics

        self._show_only(state, self.scene_of(cam))
        pc = state["camera"]
        pc.fx, pc.fy, pc.cx, pc.cy = pyrender_intrinsics(cam)
        state["scene"].set_pose(state["camera_node"], cam.to_opengl())
        color, depth = state["renderer"].render(state["scene"])
        return color[..., :3], depth

    def _show_only(self, state: dict, scene: str) -> None:
        """Draw only the camera's street: pyrender's cost is per primitive, even off-screen."""
        if state["visible"] == scene:
            return
        for name, meshes in state["meshes"].items():
            for mesh in meshes:
                mesh.is_visible = name == scene
        state["visible"] = scene

    def _gl_state(self, width: int, height: int) -> dict:
        """Renderer + pyrender scene of this process, created on first use (fork-safe)."""
        if self._gl is None or self._gl["pid"] != os.getpid():
            self._gl = self._build_gl(width, height)
        r = self._gl["renderer"]
        if (r.viewport_width, r.viewport_height) != (width, height):
            r.viewport_width, r.viewport_height = width, height
        return self._gl

    def _build_gl(self, width: int, height: int) -> dict:
        from ugna.gl import import_pyrender, offscreen_renderer, pyrender_camera

        pr = import_pyrender()
        renderer = offscreen_renderer(width, height)
        scene = pr.Scene(bg_color=[0.0, 0.0, 0.0, 1.0], ambient_light=[0.0, 0.0, 0.0])
        meshes = {}
        for name in self.scenes:
            meshes[name] = [pr.Mesh([_primitive(pr, g)]) for g in self._glb(name).geometry.values()]
            for mesh in meshes[name]:
                scene.add(mesh)
        probe = Camera(np.eye(4), np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]]), 101, 101)
        camera, _ = pyrender_camera(probe, znear=ZNEAR, zfar=self.zfar)
        sun = pr.DirectionalLight(color=np.ones(3), intensity=1.0)
        return {"pid": os.getpid(), "renderer": renderer, "scene": scene, "camera": camera,
                "camera_node": scene.add(camera, pose=np.eye(4)), "sun": sun,
                "sun_node": scene.add(sun, pose=np.eye(4)), "meshes": meshes, "static": meshes,
                "visible": None, "transient_nodes": [], "appearance": (), "transient_meshes": {}}

    def _apply_appearance(self, state: dict, session: str | None) -> Appearance:
        key = None if session is None else self._appearance_key(session)
        app = self.appearance(key)
        if state["appearance"] == (key,):
            return app
        scene, sun = state["scene"], state["sun"]
        scene.ambient_light = np.asarray(app.ambient)
        scene.bg_color = [*app.sky_horizon, 1.0]
        sun.color, sun.intensity = np.asarray(app.sun_color), app.sun_intensity
        scene.set_pose(state["sun_node"], _light_pose(np.asarray(app.sun_direction)))
        for node in state["transient_nodes"]:
            scene.remove_node(node)
        transients = self._transient_meshes(state, key)
        state["transient_nodes"] = [scene.add(m) for m in transients.values()]
        state["meshes"] = {n: state["static"][n] + ([transients[n]] if n in transients else [])
                           for n in self.scenes}
        state["visible"] = None
        state["appearance"] = (key,)
        return app

    def _transient_meshes(self, state: dict, key: str | None) -> dict:
        """pyrender meshes of an appearance's transient objects, per scene (cached)."""
        if key is None:
            return {}
        if key not in state["transient_meshes"]:
            from ugna.gl import import_pyrender

            pr = import_pyrender()
            meshes = {}
            for name, objs in self.doc["transients"][key].items():
                if objs:
                    a = transient_builder(objs).arrays(self._transforms[name])
                    meshes[name] = pr.Mesh([_colour_primitive(pr, a["positions"], a["normals"],
                                                              a["faces"], a["colors"])])
            state["transient_meshes"][key] = meshes
        return state["transient_meshes"][key]

    def close(self) -> None:
        """Release the GL context (only in the process that created it)."""
        if self._gl is not None and self._gl["pid"] == os.getpid():
            self._gl["renderer"].delete()
        self._gl = None

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _primitive(pr, geom):
    """A trimesh geometry loaded from a GLB -> one pyrender primitive with an explicit material."""
    pos = np.asarray(geom.vertices, np.float32)
    nrm = np.asarray(geom.vertex_normals, np.float32)
    idx = np.asarray(geom.faces, np.uint32)
    uv = getattr(geom.visual, "uv", None)
    if uv is None:
        colors = np.asarray(geom.visual.vertex_colors, np.float32)[:, :3] / 255.0
        return _colour_primitive(pr, pos, nrm, idx, colors)
    image = np.asarray(geom.visual.material.baseColorTexture.convert("RGB"))
    tex = pr.Texture(source=image, source_channels="RGB")
    mat = pr.MetallicRoughnessMaterial(baseColorTexture=tex, metallicFactor=0.0, roughnessFactor=0.9)
    return pr.Primitive(positions=pos, normals=nrm, texcoord_0=np.asarray(uv, np.float32),
                        indices=idx, material=mat)


def _colour_primitive(pr, pos, nrm, idx, colors):
    """Vertex-coloured primitive; `colors` are linear RGB [N, 3] in [0, 1]."""
    mat = pr.MetallicRoughnessMaterial(baseColorFactor=[1.0, 1.0, 1.0, 1.0], metallicFactor=0.0,
                                       roughnessFactor=0.9)
    rgba = np.concatenate([colors, np.ones((len(colors), 1))], 1).astype(np.float32)
    return pr.Primitive(positions=np.asarray(pos, np.float32), normals=np.asarray(nrm, np.float32),
                        color_0=rgba, indices=np.asarray(idx, np.uint32), material=mat)


def _light_pose(to_sun: np.ndarray) -> np.ndarray:
    """Pose of a pyrender directional light shining *from* `to_sun` (its -z is the light direction)."""
    z = to_sun / np.linalg.norm(to_sun)
    x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.999 else np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = x, np.cross(z, x), z
    return pose


_RAY_CACHE: dict = {}


def _camera_rays(cam: Camera) -> np.ndarray:
    """Unit viewing ray of every pixel in camera axes (OpenCV), [H, W, 3]; cached per K."""
    key = (cam.width, cam.height, *cam.K.reshape(-1).tolist())
    rays = _RAY_CACHE.get(key)
    if rays is None:
        u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
        pix = np.stack([u, v, np.ones_like(u)], -1).astype(np.float64)
        rays = pix @ np.linalg.inv(cam.K).T
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
        _RAY_CACHE.clear()
        _RAY_CACHE[key] = rays
    return rays
