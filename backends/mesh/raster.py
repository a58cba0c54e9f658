"""Drawing the fused geometry with pyrender off-screen (through `ugna.gl`), unlit.

Vertex colours are drawn as they were reconstructed (``RenderFlags.FLAT``: no lighting, no
sRGB conversion). One ``OffscreenRenderer`` per image size is kept for the life of the object
in the process that created it (GL contexts never cross a fork; pickling drops them).
"""
from __future__ import annotations

import os
from functools import lru_cache

import numpy as np

from ugna.cameras import Camera
from ugna.render import RenderOutput

NEAR_FRACTION = 1e-3
"""znear as a fraction of the scene scale (median training depth)."""


def fill_empty(rgb: np.ndarray, depth: np.ndarray, max_fraction: float = 1.0,
               radius: int = 3) -> np.ndarray:
    """Inpaint (OpenCV Telea) the small holes of rgb [H, W, 3] uint8 where depth [H, W] is 0.

    A hole is a 4-connected region where nothing was drawn; one of at most `max_fraction` of
    the image is inpainted from its surroundings, a larger one keeps what the renderer drew
    there (the background colour). `max_fraction` >= 1 inpaints every hole; an image with
    nothing drawn is returned as is.
    """
    import cv2

    empty = (depth <= 0).astype(np.uint8)
    if not empty.any() or empty.all() or max_fraction <= 0:
        return rgb
    if max_fraction < 1:
        from backends.mesh.depth import small_holes

        empty = small_holes(empty, max_fraction)
        if not empty.any():
            return rgb
    return cv2.inpaint(rgb, empty, radius, cv2.INPAINT_TELEA)


PROBE_STEPS = 64
"""Sub-pixel positions k / PROBE_STEPS probed by `point_offset` along each axis."""


def _switch_fraction(offsets: np.ndarray, frac: np.ndarray) -> float:
    """Sub-pixel fraction at which the lit pixel moves on by one (between two probes)."""
    moved = np.flatnonzero(offsets >= 1)
    if not len(moved):
        return 1.0
    k = int(moved[0])
    return float(frac[k]) if k == 0 else float(frac[k - 1] + frac[k]) / 2


@lru_cache(maxsize=None)
def point_offset(platform: str) -> tuple[float, float]:
    """(dx, dy) pixels by which this process's GL draws points off their projection.

    GL implementations differ in which pixel a point lands on (Mesa llvmpipe here: about
    (0.09, -0.34) px under EGL, ~0 under OSMesa). Probed once per process: one-pixel points at
    sub-pixel offsets k/64 along x (one row) and y (one column), 3 px apart; the offset at
    which the lit pixel moves on gives the bias (lit pixel = round(u + dx), round(v + dy)).
    """
    from ugna.cameras import Camera, intrinsics_matrix
    from ugna.gl import import_pyrender, offscreen, pyrender_camera

    pr = import_pyrender(platform)
    side = 3 * PROBE_STEPS + 8
    c = (side - 1) / 2
    cam = Camera(np.eye(4), intrinsics_matrix(float(side), float(side), c, c), side, side)
    frac = np.arange(PROBE_STEPS) / PROBE_STEPS
    cells = 4 + 3 * np.arange(PROBE_STEPS)
    uv = np.concatenate([np.stack([cells + frac, np.full(PROBE_STEPS, 4.0)], 1),   # along x
                         np.stack([np.full(PROBE_STEPS, 4.0), cells + frac], 1)])  # along y
    uv = uv[(uv[:, 0] > 4) | (uv[:, 1] > 4) | (np.arange(len(uv)) == 0)]  # one point at (4, 4)
    z = 4.0
    pts = np.column_stack([(uv - c) / side * z, np.full(len(uv), z)]).astype(np.float32)
    scene = pr.Scene(bg_color=[0, 0, 0, 1])
    scene.add(pr.Mesh.from_points(pts, colors=np.full((len(pts), 3), 255, np.uint8)))
    pcam, pose = pyrender_camera(cam, znear=0.1, zfar=10.0)
    scene.add(pcam, pose=pose)
    with offscreen(side, side, platform) as r:
        r.point_size = 1.0
        _, depth = r.render(scene, flags=pr.RenderFlags.FLAT)
    lit = depth > 0
    near_row = lambda x: np.argwhere(lit[3:6, x - 1:x + 2])  # noqa: E731  (3x3 around (4, x))
    near_col = lambda y: np.argwhere(lit[y - 1:y + 2, 3:6])  # noqa: E731
    dx = np.array([near_row(x)[0][1] - 1 if len(near_row(x)) else 0 for x in cells])
    dy = np.array([near_col(y)[0][0] - 1 if len(near_col(y)) else 0 for y in cells])
    return 0.5 - _switch_fraction(dx, frac), 0.5 - _switch_fraction(dy, frac)


def _box_corners(positions: np.ndarray) -> np.ndarray:
    """The 8 corners [8, 3] of the axis-aligned box around positions [N, 3]."""
    lo, hi = positions.min(0).astype(np.float64), positions.max(0).astype(np.float64)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                     for z in (lo[2], hi[2])])


class Raster:
    """A pyrender scene of one vertex-coloured mesh or point cloud, rendered per camera."""

    def __init__(self, positions: np.ndarray, colors: np.ndarray, faces: np.ndarray | None,
                 background: tuple[int, int, int], scale: float, point_size: float = 1.0,
                 point_size_ref: int = 0, inpaint_empty: bool = False,
                 inpaint_max: float = 1.0, environment=None, up=None):
        self.positions = positions  # [N, 3] float32
        self.colors = colors  # [N, 3] uint8
        self.faces = faces  # [F, 3] int32, None = points
        self.background = background
        self.scale = scale
        self.point_size = point_size
        self.point_size_ref = point_size_ref  # image side at which point_size applies
        self.inpaint_empty = inpaint_empty
        self.inpaint_max = inpaint_max  # largest hole inpainted, fraction of the image
        # [bins, 3] uint8 colour by elevation, shown by a view that drew nothing (None: the
        # background colour); `up` [3] defines the elevation (`backends.mesh.environment`)
        self.environment = None if environment is None else np.asarray(environment, np.uint8)
        self.up = None if up is None else np.asarray(up, np.float64)
        self._corners = _box_corners(positions) if len(positions) else None  # [8, 3]
        self._scene = self._renderer = self._pid = None
        self._size = (0, 0)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_scene": None, "_renderer": None, "_pid": None, "_size": (0, 0)}

    def _build_scene(self):
        from ugna.gl import import_pyrender

        pr = import_pyrender()
        bg = [c / 255.0 for c in self.background] + [1.0]
        scene = pr.Scene(bg_color=bg, ambient_light=[1.0, 1.0, 1.0])
        if len(self.positions) and (self.faces is None or len(self.faces)):
            if self.faces is None:
                scene.add(pr.Mesh.from_points(self.positions, colors=self.colors))
            else:
                mat = pr.MetallicRoughnessMaterial(baseColorFactor=[1.0, 1.0, 1.0, 1.0],
                                                   doubleSided=True)
                scene.add(pr.Mesh([pr.Primitive(positions=self.positions, indices=self.faces,
                                                color_0=self.colors, material=mat)]))
        return scene

    def _offscreen(self, width: int, height: int):
        from ugna.gl import offscreen_renderer

        if self._pid != os.getpid():  # a fork: the parent's context is not ours
            self._scene = self._renderer = None
            self._pid = os.getpid()
        if self._scene is None:
            self._scene = self._build_scene()
        if self._renderer is None or self._size != (width, height):
            if self._renderer is not None:
                self._renderer.delete()
            self._renderer = offscreen_renderer(width, height)
            self._size = (width, height)
        return self._renderer

    def close(self) -> None:
        """Release the GL context (rendering again creates a new one)."""
        if self._renderer is not None and self._pid == os.getpid():
            self._renderer.delete()
        self._renderer, self._size = None, (0, 0)

    def _clip_range(self, cam: Camera) -> tuple[float, float]:
        """(znear, zfar) covering the geometry from this camera."""
        if self._corners is None:
            return NEAR_FRACTION * self.scale, self.scale
        far = float(np.linalg.norm(self._corners - cam.center, axis=1).max()) * 1.05
        near = NEAR_FRACTION * self.scale
        return near, max(far, 2 * near)

    def _gl_camera(self, cam: Camera) -> Camera:
        """`cam`, with the principal point moved to cancel this GL's point bias (points only)."""
        if self.faces is not None:
            return cam
        from ugna.gl import resolve_gl_platform

        dx, dy = point_offset(resolve_gl_platform())
        k = cam.K.copy()
        k[0, 2] -= dx
        k[1, 2] -= dy
        return Camera(cam.c2w, k, cam.width, cam.height)

    def draw(self, cam: Camera, depth_only: bool = False) -> tuple[np.ndarray | None, np.ndarray]:
        """What the GL draws for one camera: (rgb [H, W, 3] uint8, the background where
        nothing was drawn, or None with `depth_only`; depth [H, W] float32, 0 there)."""
        from ugna.gl import import_pyrender, pyrender_camera

        pr = import_pyrender()
        renderer = self._offscreen(cam.width, cam.height)
        if self.faces is None and self.point_size_ref:
            renderer.point_size = max(1.0, self.point_size * max(cam.width, cam.height)
                                      / self.point_size_ref)
        near, far = self._clip_range(cam)
        pcam, pose = pyrender_camera(self._gl_camera(cam), znear=near, zfar=far)
        node = self._scene.add(pcam, pose=pose)
        try:
            if depth_only:
                rgb, depth = None, renderer.render(self._scene, flags=pr.RenderFlags.DEPTH_ONLY)
            else:
                rgb, depth = renderer.render(self._scene, flags=pr.RenderFlags.FLAT)
                rgb = np.ascontiguousarray(rgb[..., :3])
        finally:
            self._scene.remove_node(node)
        return rgb, depth.astype(np.float32)

    def finish(self, rgb: np.ndarray, covered: np.ndarray, cam: Camera) -> np.ndarray:
        """The pixels nothing covered (`covered` [H, W] bool False): inpainted, or the
        environment when nothing at all was covered."""
        if self.environment is not None and not covered.any():
            from backends.mesh.environment import environment_image

            return environment_image(self.environment, cam, self.up)  # nothing to inpaint from
        if self.inpaint_empty:
            return fill_empty(rgb, covered.astype(np.float32), self.inpaint_max)
        return rgb

    def render_one(self, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
        """(rgb [H, W, 3] uint8, depth [H, W] float32) of one camera."""
        rgb, depth = self.draw(cam)
        return self.finish(rgb, depth > 0, cam), depth

    def render(self, cameras: list[Camera]) -> RenderOutput:
        if not cameras:
            raise ValueError("render needs at least one camera")
        sizes = {(c.width, c.height) for c in cameras}
        if len(sizes) > 1:
            raise ValueError("all cameras of one render call must share a size, "
                             f"got {sorted(sizes)}")
        out = [self.render_one(c) for c in cameras]
        return RenderOutput(np.stack([o[0] for o in out]), np.stack([o[1] for o in out]))
