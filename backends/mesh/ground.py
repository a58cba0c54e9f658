"""A planar ground prior for depth maps (street scenes: road and pavement have too little texture
for photo-consistency).

The ground is the horizontal plane (normal = the cameras' mean up) at the height where the
sparse points below the cameras pile up most. Depth-map pixels whose ray meets that plane in
front of the camera and that have no depth, or a depth below the ground, take the plane's depth.
"""
from __future__ import annotations

import numpy as np

from ugna.cameras import Camera

MIN_GROUND_POINTS = 10
"""Sparse points a height bin needs to count as the ground."""


def ground_height(points: np.ndarray, up: np.ndarray, cameras: list[Camera],
                  bin_size: float) -> float | None:
    """Height (along `up`) of the ground under the cameras, or None if the points show none.

    points [N, 3]; the mode of the heights of the points below the lowest camera, in bins of
    `bin_size`, refined to the median of that bin's neighbourhood.
    """
    h = points @ up  # [N]
    below = h[h < min(float(c.center @ up) for c in cameras) - bin_size]
    if len(below) < MIN_GROUND_POINTS:
        return None
    edges = np.arange(below.min(), below.max() + 2 * bin_size, bin_size)
    counts, edges = np.histogram(below, edges)
    k = int(np.argmax(counts))
    if counts[k] < max(MIN_GROUND_POINTS, 0.05 * len(below)):
        return None
    near = below[np.abs(below - 0.5 * (edges[k] + edges[k + 1])) <= bin_size]
    return float(np.median(near))


def ground_depth(cam: Camera, up: np.ndarray, height: float) -> np.ndarray:
    """Camera z [H, W] at which each pixel's ray meets the plane x . up = height (0 = never)."""
    ys, xs = np.mgrid[0:cam.height, 0:cam.width]
    rays = np.stack([(xs - cam.cx) / cam.fx, (ys - cam.cy) / cam.fy, np.ones(xs.shape)], -1)
    climb = rays @ (cam.c2w[:3, :3].T @ up)  # [H, W] d(height)/d(z) along each ray
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (height - float(cam.center @ up)) / climb
    return np.where(np.isfinite(t) & (t > 0), t, 0.0).astype(np.float32)


def apply_ground(depth: np.ndarray, cam: Camera, up: np.ndarray, height: float, far: float,
                 tol: float = 0.02) -> np.ndarray:
    """depth [H, W] with empty or below-ground pixels set to the ground plane (up to `far`)."""
    g = ground_depth(cam, up, height)
    hit = (g > 0) & (g <= far)
    replace = hit & ((depth <= 0) | (depth > g * (1 + tol)))
    return np.where(replace, g, depth).astype(np.float32)
