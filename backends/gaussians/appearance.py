"""Per-training-image appearance: an affine colour transform c' = A c + b (A 3x3, b 3) learned
with the Gaussians, chosen at render time for a query image or session.

A query image is matched to a training image by a 16x16 thumbnail (the UGNA loop renders in
the appearance of a training query, which is a training image); an unmatched image or a bare
session takes the mean transform of that session's training images; otherwise identity.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

THUMB = 16


def identity(n: int) -> Tensor:
    """n identity transforms as [n, 12] (A row-major, then b)."""
    out = torch.zeros(n, 12)
    out[:, [0, 4, 8]] = 1.0
    return out


def apply(colour: Tensor, transform: Tensor) -> Tensor:
    """colour [..., 3], transform [12] -> A colour + b, [..., 3]."""
    return colour @ transform[:9].reshape(3, 3).T + transform[9:]


def thumbnail(image: np.ndarray) -> np.ndarray:
    """[H, W, 3] uint8 -> [THUMB * THUMB * 3] float32 in [0, 1] (area-averaged)."""
    import cv2

    return cv2.resize(image, (THUMB, THUMB), interpolation=cv2.INTER_AREA).astype(
        np.float32).ravel() / 255.0


def choose(transforms: np.ndarray, thumbs: np.ndarray, sessions: list[str], image, session,
           match_rmse: float) -> np.ndarray:
    """The transform [12] for a query `image` ([H, W, 3] uint8 or None) / `session` (or None),
    given the training images' transforms [F, 12], thumbnails [F, D] and sessions."""
    if image is not None and len(thumbs):
        rmse = np.sqrt(np.mean((thumbs - thumbnail(image)[None]) ** 2, axis=1))
        best = int(np.argmin(rmse))
        if rmse[best] <= match_rmse:
            return transforms[best]
    if session is not None:
        same = [i for i, s in enumerate(sessions) if s == session]
        if same:
            return transforms[same].mean(0)
    return identity(1)[0].numpy()
