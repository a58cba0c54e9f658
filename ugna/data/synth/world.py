"""The kept world (``DATA/world/``) and its renderer, shared by the generator and the oracle.

Layout::

    DATA/world/
      world.json       format version, render settings, scenes (transform, valid region,
                       facades), appearances, session -> appearance, transient objects
      <scene>.glb      static meshes of one scene in world coordinates, textures embedded

`load_world` reads them back; `World.render` draws cameras exactly as the generator did (the
generator renders through this same class), so ground truth at a dataset pose reproduces the
stored image, bit for bit on the same machine and GL platform (EGL and OSMesa differ in
anti-aliasing, so across platforms it is close, not equal). One pyrender scene holds every street; only the camera's street
is drawn. A session sets the sun, ambient light, sky and its transient-object meshes; the
camera response (exposure, white balance) is a post-process. Depth comes from a second,
depth-only pass aligned to pixel centres (`ugna.gl.depth_sample_offset`). The GL context is
created lazily in the rendering process (see `ugna.gl`): do not fork after rendering.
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
        self._gl: dict | None = None  # GL state of the process that rendered (see _build_gl)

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

    def street_pose(self, camera: Camera, scene: str | None = None) -> tuple[float, float, float]:
        """(x along the street m, y left of its axis m, yaw in degrees from the training direction)."""
        scene = scene or self.scene_of(camera)
        x, y, _ = self.to_street(scene, camera.center[None])[0]
        d = camera.forward @ self._transforms[scene][:3, :3]  # world -> street rotation
        return float(x), float(y), float(np.degrees(np.arctan2(d[1], d[0])))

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
               scene: str | None = None, depth: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Render cameras (one image size) under a session's appearance.

        Returns rgb uint8 [B, H, W, 3] and metric z-depth float32 [B, H, W] at pixel centres
        (0 = sky), or None with ``depth=False`` (one GL pass instead of two: what the generator
        uses, as it stores only images). `session=None`: the neutral static world (no
        transients). `scene`, if given, is checked against each camera's position.
        """
        cams = self._check_cameras(cameras, scene)
        w, h = cams[0].width, cams[0].height
        state = self._gl_state(w, h)
        app = self._apply_appearance(state, session)
        lut = camera_lut(app)
        rgb = np.empty((len(cams), h, w, 3), np.uint8)
        out_depth = np.empty((len(cams), h, w), np.float32) if depth else None
        for i, cam in enumerate(cams):
            color, raw = self._draw(state, cam)
            rgb[i] = postprocess(color, raw, _camera_rays(cam), cam.c2w[:3, :3], app, lut)
            if depth:
                out_depth[i] = self._draw(state, cam, depth_only=True)
        return rgb, out_depth

    def _check_cameras(self, cameras: Sequence[Camera], scene: str | None) -> list[Camera]:
        cams = list(cameras)
        if not cams:
            raise ValueError("render needs at least one camera")
        if any((c.width, c.height) != (cams[0].width, cams[0].height) for c in cams):
            raise ValueError("all cameras of one render call must share one image size")
        if scene is not None and scene not in self.scenes:
            raise UgnaError(f"unknown scene {scene!r}; known: {', '.join(self.scenes)}")
        for c in cams:
            if scene is not None and self.scene_of(c) != scene:
                raise UgnaError(f"camera at {np.round(c.center, 2).tolist()} is not in scene {scene!r}")
        return cams

    def _draw(self, state: dict, cam: Camera, depth_only: bool = False):
        """One GL pass: (colour uint8 [H, W, 3], raw depth [H, W]) or, depth-only, a depth map
        sampled exactly at the pixel centres (see `ugna.gl.depth_sample_offset`)."""
        from ugna.gl import depth_sample_offset, pyrender_intrinsics

        pr = state["pyrender"]
        self._show_only(state, self.scene_of(cam))
        if depth_only and state["depth_offset"] is None:
            state["depth_offset"] = depth_sample_offset(state["renderer"])
        offset = state["depth_offset"] if depth_only else (0.0, 0.0)
        pc = state["camera"]
        pc.fx, pc.fy, pc.cx, pc.cy = pyrender_intrinsics(cam, offset)
        state["scene"].set_pose(state["camera_node"], cam.to_opengl())
        if depth_only:
            return state["renderer"].render(state["scene"], flags=pr.RenderFlags.DEPTH_ONLY)
        color, raw = state["renderer"].render(state["scene"])
        return color[..., :3], raw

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
        for order, mesh in enumerate(m for name in self.scenes for m in meshes[name]):
            scene.add_node(_ordered_node(pr, mesh, order))
        probe = Camera(np.eye(4), np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]]), 101, 101)
        camera, _ = pyrender_camera(probe, znear=ZNEAR, zfar=self.zfar)
        sun = pr.DirectionalLight(color=np.ones(3), intensity=1.0)
        return {"pid": os.getpid(), "pyrender": pr, "renderer": renderer, "scene": scene,
                "camera": camera, "depth_offset": None,
                "camera_node": scene.add(camera, pose=np.eye(4)), "sun": sun,
                "sun_node": scene.add(sun, pose=np.eye(4)), "meshes": meshes, "static": meshes,
                "visible": None, "transient_nodes": [], "appearance": (), "transient_meshes": {}}

    def _apply_appearance(self, state: dict, session: str | None) -> Appearance:
        key = None if session is None else self._appearance_key(session)
        app = self.appearance(key)
        if state["appearance"] == (key,):
            return app
        scene, sun, pr = state["scene"], state["sun"], state["pyrender"]
        scene.ambient_light = np.asarray(app.ambient)
        scene.bg_color = [*app.sky_horizon, 1.0]
        sun.color, sun.intensity = np.asarray(app.sun_color), app.sun_intensity
        scene.set_pose(state["sun_node"], _light_pose(np.asarray(app.sun_direction)))
        for node in state["transient_nodes"]:
            scene.remove_node(node)
        transients = self._transient_meshes(state, key)
        first = sum(len(m) for m in state["static"].values())  # after the static nodes, by scene
        state["transient_nodes"] = [_ordered_node(pr, transients[n], first + i)
                                    for i, n in enumerate(self.scenes) if n in transients]
        for node in state["transient_nodes"]:
            scene.add_node(node)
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
            from ugna.gl import release_renderer

            release_renderer(self._gl["renderer"])
        self._gl = None

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_NODE_CLASS: list = []


def _ordered_node(pr, mesh, order: int):
    """A mesh node hashed by `order` (small, unique per World) instead of its memory address.

    pyrender keeps mesh nodes in a `set` and sorts them by the distance of their (here all
    identity) poses, so the draw order - which decides pixels where two surfaces tie in depth -
    would follow memory addresses and change from run to run. Small distinct integer hashes make
    the set iterate in `order`, so every run draws in the same order.
    """
    if not _NODE_CLASS:
        class OrderedNode(pr.Node):
            def __hash__(self):
                return self._order

            def __eq__(self, other):
                return self is other

        _NODE_CLASS.append(OrderedNode)
    node = _NODE_CLASS[0](mesh=mesh)
    node._order = int(order)
    return node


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
