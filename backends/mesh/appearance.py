"""Appearance for the `mesh` and `points` backends (``appearance: match``, with ``colour:
blend``).

A session the fit has images of is drawn from those images (`blend.blend_colour` prefers that
session's sources). A session it has none of (new lighting, another time of day) is estimated
from the appearance image alone: the training image whose *structure* is most like it (16 x 16
thumbnails, each channel standardised, so that lighting does not count) is taken as the same
content under the training lighting, and the per-channel mean and standard deviation that take
that image to the appearance image are applied to the render. Comparing the appearance image
with the render itself would not do: in the loop the appearance comes from a neighbouring
frame, whose content differs from the rendered view's.
"""
from __future__ import annotations

import numpy as np

THUMB = 16
"""Side of the structure thumbnails that match an appearance image to a training image."""


def structure_thumbnail(image: np.ndarray) -> np.ndarray:
    """[H, W, 3] uint8 -> [THUMB * THUMB * 3] float32: area-averaged, each channel standardised."""
    import cv2

    t = cv2.resize(image, (THUMB, THUMB), interpolation=cv2.INTER_AREA).astype(np.float32)
    t = t.reshape(-1, 3)
    return ((t - t.mean(0)) / (t.std(0) + 1.0)).ravel()


def colour_stats(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean [3], standard deviation [3]) of an [H, W, 3] image's channels."""
    px = image.reshape(-1, 3).astype(np.float32)
    return px.mean(0), px.std(0)


def match_lighting(rgb: np.ndarray, image: np.ndarray, thumbnails: np.ndarray,
                   images: list[np.ndarray]) -> np.ndarray:
    """`rgb` [H, W, 3] uint8 moved from the lighting of the training image (`images`, with
    their `thumbnails` [N, D]) most like `image` in structure to the lighting of `image`: per
    channel, (x - mean_t) / std_t * std_a + mean_a."""
    best = int(np.argmin(np.mean((thumbnails - structure_thumbnail(image)[None]) ** 2, axis=1)))
    mean_t, std_t = colour_stats(images[best])
    mean_a, std_a = colour_stats(image)
    out = (rgb.astype(np.float32) - mean_t) * (std_a / np.maximum(std_t, 1.0)) + mean_a
    return np.clip(np.round(out), 0, 255).astype(np.uint8)
