"""Rays from a `Camera`: the one place where the camera's axes meet the NeRF's rays.

`Camera` poses are camera-to-world in **OpenCV axes** (x right, y down, z forward) and pixel
centres sit at integer coordinates. NeRF code usually converts to OpenGL axes here; we keep
OpenCV axes, so nothing is flipped: pixel (u, v) looks along the camera-frame direction
``((u - cx) / fx, (v - cy) / fy, 1)``, rotated into the world by the camera's rotation.

Directions are **not** unit vectors: their camera-frame z is 1, so the ray parameter ``t`` of a
point ``o + t d`` is its z-depth (in the scene's unit coordinates). Distances along a ray,
which density integrates over, are ``dt * |d|`` (see `volume.deltas`).
"""
from __future__ import annotations

import numpy as np
import torch

from backends.nerf.scene import SceneFrame
from ugna.cameras import Camera


def pixel_grid(width: int, height: int) -> np.ndarray:
    """Pixel-centre coordinates (u, v) of every pixel, row-major, [H * W, 2] float64."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    return np.stack([u.ravel(), v.ravel()], axis=1)


def camera_directions(camera: Camera, uv: np.ndarray) -> np.ndarray:
    """World-frame ray directions with camera z = 1 for pixel coordinates uv [N, 2] -> [N, 3]."""
    d_cam = np.stack([(uv[:, 0] - camera.cx) / camera.fx, (uv[:, 1] - camera.cy) / camera.fy,
                      np.ones(len(uv))], axis=1)  # OpenCV camera axes, used as they are
    return d_cam @ camera.c2w[:3, :3].T


def camera_rays(camera: Camera, frame: SceneFrame) -> tuple[torch.Tensor, torch.Tensor]:
    """All rays of `camera` in `frame`'s unit coordinates, row-major pixel order.

    Returns origins [H * W, 3] and directions [H * W, 3] (camera z = 1), float32.
    """
    dirs = camera_directions(camera, pixel_grid(camera.width, camera.height))
    origin = frame.to_unit(camera.center)
    origins = np.broadcast_to(origin, dirs.shape)
    return (torch.from_numpy(np.ascontiguousarray(origins, np.float32)),
            torch.from_numpy(np.ascontiguousarray(dirs, np.float32)))


def points_at_depth(origins: torch.Tensor, dirs: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Points ``o + t d``: origins [R, 3], dirs [R, 3], t [R, N] -> [R, N, 3]."""
    return origins[:, None, :] + t[..., None] * dirs[:, None, :]
