"""Carrying a lighting the fit never saw to a render: the appearance image against the
training image it resembles most.

A backend that can draw a training session's lighting (the mesh and points backends from that
session's own images, NeRF-H from a training frame's histogram code) has no lighting of its own
for a session without training images (another time of day). `Lighting` estimates it from the
appearance image alone: the training image whose *structure* is most like the appearance image
(16 x 16 thumbnails, each channel standardised, so that the lighting does not count) is taken
as the same content under a training lighting (`match`), the render is drawn in that frame's
lighting, and the per-channel mean and standard deviation that take that frame to the
appearance image are applied to the render (`transfer`). Comparing the appearance image with
the render itself would not do: in the UGNA loop the appearance comes from a neighbouring
frame, whose content differs from the rendered view's. Numpy and OpenCV only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

THUMB = 16
"""Side of the structure thumbnails that match an appearance image to a training image."""


def structure_thumbnail(image: np.ndarray) -> np.ndarray:
    """[H, W, 3] uint8 -> [THUMB * THUMB * 3] float32: area-averaged, each channel standardised."""
    import cv2

    t = cv2.resize(image, (THUMB, THUMB), interpolation=cv2.INTER_AREA).astype(np.float32)
    t = t.reshape(-1, 3)
    return ((t - t.mean(0)) / (t.std(0) + 1.0)).ravel()


def colour_stats(image: np.ndarray) -> np.ndarray:
    """[6] float32: the per-channel mean, then standard deviation, of an [H, W, 3] image."""
    px = image.reshape(-1, 3).astype(np.float32)
    return np.concatenate([px.mean(0), px.std(0)])


@dataclass
class Lighting:
    """The training images' structure thumbnails [N, D] and colour statistics [N, 6]."""

    thumbnails: np.ndarray
    stats: np.ndarray

    @classmethod
    def of(cls, images: list[np.ndarray]) -> "Lighting":
        return cls(np.stack([structure_thumbnail(im) for im in images]).astype(np.float32),
                   np.stack([colour_stats(im) for im in images]).astype(np.float32))

    def match(self, image: np.ndarray) -> int:
        """The index of the training image most like `image` [H, W, 3] in structure."""
        err = np.mean((self.thumbnails - structure_thumbnail(image)[None]) ** 2, axis=1)
        return int(np.argmin(err))

    def transfer(self, rgb: np.ndarray, image: np.ndarray, index: int | None = None) -> np.ndarray:
        """`rgb` [H, W, 3] uint8 moved from the lighting of training image `index` (default:
        `match(image)`) to that of `image`: per channel (x - mean_t) / std_t * std_a + mean_a."""
        t = self.stats[self.match(image) if index is None else index]
        a = colour_stats(image)
        out = (rgb.astype(np.float32) - t[:3]) * (a[3:] / np.maximum(t[3:], 1.0)) + a[:3]
        return np.clip(np.round(out), 0, 255).astype(np.uint8)
