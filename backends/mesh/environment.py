"""What a view shows where nothing at all was reconstructed: the training frames' colour by
elevation (sky above, facades at the horizon, road below).

A scene without a backdrop (a street, a forward-facing capture) inpaints its holes from what
was drawn around them; a view that drew *nothing* (it looks where no training camera looked,
e.g. back past the end of a street) has nothing to inpaint from and would be one flat colour.
It shows this environment instead: the mean training colour of the pixels whose rays point at
the same elevation above the horizon (the plane normal to the cameras' mean up), which is the
best a renderer that knows no geometry there can say. Numpy only.
"""
from __future__ import annotations

import numpy as np

from ugna.cameras import Camera

ELEVATION_BINS = 90
"""Bins over elevation -90..90 deg (2 deg each)."""
PIXEL_STRIDE = 4
"""Every this many rows and columns of a training image are sampled."""


def ray_elevation(cam: Camera, up: np.ndarray, stride: int = 1) -> np.ndarray:
    """Elevation (degrees above the plane normal to `up`) of each pixel's ray, [H', W']."""
    ys, xs = np.mgrid[0:cam.height:stride, 0:cam.width:stride]
    rays = np.stack([(xs - cam.cx) / cam.fx, (ys - cam.cy) / cam.fy, np.ones(xs.shape)], -1)
    world = rays @ cam.c2w[:3, :3].T  # [H', W', 3]
    s = (world @ up) / np.linalg.norm(world, axis=-1)
    return np.degrees(np.arcsin(np.clip(s, -1.0, 1.0)))


def _bin(elevation: np.ndarray, bins: int) -> np.ndarray:
    return np.clip(((elevation + 90.0) / 180.0 * bins).astype(int), 0, bins - 1)


def elevation_sums(cameras: list[Camera], images: list[np.ndarray], up: np.ndarray,
                   bins: int = ELEVATION_BINS,
                   stride: int = PIXEL_STRIDE) -> tuple[np.ndarray, np.ndarray]:
    """(colour sums [bins, 3], pixel counts [bins]) of the images [H, W, 3] uint8 by the
    elevation of their pixels' rays; sums of several scenes add up before `environment`."""
    sums, counts = np.zeros((bins, 3)), np.zeros(bins)
    for cam, img in zip(cameras, images):
        b = _bin(ray_elevation(cam, up, stride), bins).ravel()
        px = img[::stride, ::stride].reshape(-1, 3).astype(np.float64)
        counts += np.bincount(b, minlength=bins)
        for c in range(3):
            sums[:, c] += np.bincount(b, weights=px[:, c], minlength=bins)
    return sums, counts


def environment(sums: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Mean colour per elevation bin, [bins, 3] uint8; bins no pixel fell in take the nearest
    bin's colour (linear between two seen bins)."""
    seen = counts > 0
    if not seen.any():
        raise ValueError("no training pixel to estimate the environment from")
    centres = np.arange(len(counts))
    mean = sums[seen] / counts[seen, None]
    out = np.stack([np.interp(centres, centres[seen], mean[:, c]) for c in range(3)], -1)
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def environment_image(env: np.ndarray, cam: Camera, up: np.ndarray) -> np.ndarray:
    """The environment `env` [bins, 3] uint8 seen by `cam`, [H, W, 3] uint8."""
    return env[_bin(ray_elevation(cam, up), len(env))]
