"""Image-based colour for the `mesh` and `points` backends: the training images themselves,
reprojected through the reconstructed geometry and blended (unstructured lumigraph rendering,
Buehler et al., SIGGRAPH 2001; the colour stage of Free View Synthesis, Riegler & Koltun 2020,
without the learned network).

The fused geometry gives a depth per target pixel; each of a few source views (training
frames chosen for the target camera) is sampled where that surface point lands in it, kept
where the source sees that point (its own depth of the same geometry agrees) and weighted by
the angle between the target's and the source's rays to the point and by how much farther the
source was. Vertex colours and splats are at the fusion resolution and averaged over views;
the reprojected images keep the training frames' own detail, and where the geometry is
slightly off a nearby source still lands close to the right pixel.

Pixels the geometry does not cover take the sources reprojected through a plane at the view's
median depth (what a nearby training image shows there: an object's backdrop, sky, a wall the
stereo missed); only pixels no source sees are left to the caller (inpainting, background), and
so is a view that drew no surface at all (there is no depth to put the plane at).
Numpy and OpenCV only.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ugna.cameras import Camera

SOURCE_SAMPLES = (6, 8)
"""Rows and columns of the grid of target pixels that rank the candidate source views."""
MIN_WEIGHT = 1e-3
"""A blended pixel needs at least this total weight; below, the drawn colour is kept."""


@dataclass
class TextureViews:
    """The training frames used as textures: cameras at the texture resolution, images and
    capture sessions."""

    cameras: list[Camera]
    images: list[np.ndarray]  # [H, W, 3] uint8 each, at its camera's size
    sessions: list[str]

    def __post_init__(self) -> None:
        self.centres = (np.stack([c.center for c in self.cameras]) if self.cameras
                        else np.zeros((0, 3)))
        self.forwards = (np.stack([c.forward for c in self.cameras]) if self.cameras
                         else np.zeros((0, 3)))

    def __len__(self) -> int:
        return len(self.cameras)

    @functools.cached_property
    def lighting(self):
        """The images' `backends.common.lighting.Lighting` (for unseen sessions)."""
        from backends.common.lighting import Lighting

        return Lighting.of(self.images)


def pixel_points(cam: Camera, depth: np.ndarray) -> np.ndarray:
    """World points [H, W, 3] float32 of every pixel of `cam` at z-depth [H, W]."""
    ys, xs = np.mgrid[0:cam.height, 0:cam.width].astype(np.float32)
    z = depth.astype(np.float32)
    local = np.stack([(xs - cam.cx) / cam.fx * z, (ys - cam.cy) / cam.fy * z, z], -1)
    return local @ cam.c2w[:3, :3].T.astype(np.float32) + cam.c2w[:3, 3].astype(np.float32)


def project(cam: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points [N, 3] -> (u [N], v [N], z [N]) in `cam`, in the points' float type."""
    P = (cam.K @ cam.w2c[:3]).astype(points.dtype)  # [3, 4]
    q = points @ P[:, :3].T + P[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        return q[:, 0] / q[:, 2], q[:, 1] / q[:, 2], q[:, 2]


def ray_weight(points: np.ndarray, target: np.ndarray, source: np.ndarray,
               angle_deg: float) -> np.ndarray:
    """The unstructured-lumigraph weight of a source centre for surface points [..., 3] seen
    from the target centre: the angular falloff exp(-a^2 / (2 angle_deg^2)) of the angle a
    between the two rays to the point, times min(1, d_target / d_source)."""
    dt = points.dtype
    to_t = target.astype(dt) - points
    to_s = source.astype(dt) - points
    d_t = np.sqrt(np.einsum("...i,...i->...", to_t, to_t))
    d_s = np.sqrt(np.einsum("...i,...i->...", to_s, to_s))
    cos = np.einsum("...i,...i->...", to_t, to_s) / np.maximum(d_t * d_s, 1e-12)
    a = np.arccos(np.clip(cos, -1.0, 1.0)) / np.radians(angle_deg)
    return np.exp(-0.5 * a * a) * np.minimum(1.0, d_t / np.maximum(d_s, 1e-12))


def choose_sources(views: TextureViews, target: Camera, points: np.ndarray,
                   cfg, allowed: np.ndarray | None = None) -> list[int]:
    """The indices of the `cfg.blend_sources` views (among the `allowed` ones, bool [V]; all
    when None) that best see `points` [M, 3] (a sample of the target's surface points) from
    near the target's rays, best first."""
    if not len(views) or not len(points):
        return []
    facing = views.forwards @ target.forward >= np.cos(np.radians(cfg.blend_max_view_deg))
    if allowed is not None:
        facing &= allowed
    score = np.zeros(len(views))
    for i in np.flatnonzero(facing):
        cam = views.cameras[i]
        u, v, z = project(cam, points)
        inside = (z > 0) & (u >= 0) & (u <= cam.width - 1) & (v >= 0) & (v <= cam.height - 1)
        score[i] = float(np.mean(inside * ray_weight(points, target.center, views.centres[i],
                                                     cfg.blend_angle_deg)))
    order = np.argsort(-score, kind="stable")
    return [int(i) for i in order[:cfg.blend_sources] if score[i] > 0]


def _sample_points(cam: Camera, depth: np.ndarray, fallback: float) -> np.ndarray:
    """World points [M, 3] at a coarse grid of the target's pixels (`fallback` depth where
    nothing was drawn)."""
    rows, cols = SOURCE_SAMPLES
    ys, xs = np.meshgrid(np.linspace(0, cam.height - 1, rows).round().astype(int),
                         np.linspace(0, cam.width - 1, cols).round().astype(int), indexing="ij")
    d = depth[ys, xs].astype(np.float64)
    d = np.where(d > 0, d, fallback)
    local = np.stack([(xs - cam.cx) / cam.fx * d, (ys - cam.cy) / cam.fy * d, d], -1)
    return (local @ cam.c2w[:3, :3].T + cam.c2w[:3, 3]).reshape(-1, 3)


def reproject(points: np.ndarray, has_surface: np.ndarray, source: Camera, image: np.ndarray,
              source_depth: np.ndarray | None, depth_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample `image` (the source's [h, w, 3] uint8) where target surface points [H, W, 3]
    land in it -> (colours [H, W, 3] float32, seen [H, W] bool). A point on the surface
    (`has_surface`) is seen where the source's own depth of the geometry (`source_depth`, at
    any resolution of the source's image frame; 0 = nothing drawn there) agrees within
    `depth_tol`; a plane-fallback point wherever it lands."""
    import cv2

    h, w = points.shape[:2]
    u, v, z = (a.reshape(h, w) for a in project(source, points.reshape(-1, 3)))
    inside = (z > 0) & (u >= -0.5) & (u <= source.width - 0.5) & (v >= -0.5) & (v <= source.height - 0.5)
    u = np.where(inside, u, -1.0).astype(np.float32)
    v = np.where(inside, v, -1.0).astype(np.float32)  # outside: no sample (seen is False)
    colour = cv2.remap(image, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    seen = inside.copy()
    if source_depth is not None:  # may be drawn at a lower resolution than the image
        dh, dw = source_depth.shape
        ui = np.clip(((u + 0.5) * dw / source.width).astype(int), 0, dw - 1)
        vi = np.clip(((v + 0.5) * dh / source.height).astype(int), 0, dh - 1)
        d = source_depth[vi, ui]
        agrees = (d <= 0) | (np.abs(d - z) <= depth_tol * np.maximum(z, 1e-12))
        seen &= np.where(has_surface, agrees, True)
    return colour.astype(np.float32), seen


def blend_colour(target: Camera, depth: np.ndarray, drawn: np.ndarray, views: TextureViews,
                 source_depth: Callable[[int], np.ndarray], cfg,
                 session: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The blended colour of the target view -> (rgb [H, W, 3] uint8, covered [H, W] bool).

    depth [H, W] is the geometry's z-depth (0 = nothing drawn), drawn [H, W, 3] uint8 what the
    geometry's own colours gave (kept where no source sees a surface point), `source_depth(i)`
    the geometry's depth at texture view i, `cfg` the `blend_*` fields of the backend's
    `ReconstructionConfig`. With a `session` that some views have, the sources are that
    session's views (its lighting) wherever one of them sees the view, else any. Covered
    pixels are those with a surface or with a source through the median-depth plane
    (`blend_fill_holes`); a view that drew no surface at all is returned as drawn, uncovered."""
    surface = depth > 0
    if not surface.any():  # no depth to put the plane at: the caller's environment
        return drawn, surface
    plane = float(np.median(depth[surface]))
    z = np.where(surface, depth, plane if cfg.blend_fill_holes else 0.0)
    points = pixel_points(target, z)
    sample = _sample_points(target, depth, plane)
    chosen = []
    if session is not None and session in views.sessions:
        chosen = choose_sources(views, target, sample, cfg, np.asarray(views.sessions) == session)
    chosen = chosen or choose_sources(views, target, sample, cfg)
    acc = np.zeros(depth.shape + (3,), np.float32)
    total = np.zeros(depth.shape, np.float32)
    for i in chosen:
        colour, seen = reproject(points, surface, views.cameras[i], views.images[i],
                                 source_depth(i), cfg.blend_depth_tol)
        wgt = ray_weight(points, target.center, views.centres[i], cfg.blend_angle_deg) * seen
        acc += wgt[..., None] * colour
        total += wgt
    ok = total >= MIN_WEIGHT
    rgb = drawn.astype(np.float32)
    rgb[ok] = acc[ok] / total[ok, None]
    covered = surface | (ok if cfg.blend_fill_holes else False)
    return np.clip(np.round(rgb), 0, 255).astype(np.uint8), covered
