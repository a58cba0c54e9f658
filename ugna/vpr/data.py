"""Frames of a store as network inputs.

The one normalisation of every VPR network in this package: the uint8 RGB frame is resized
to the network size (H, W) with PIL's bilinear filter (aspect ratio not kept, as VPR training
at a fixed square size does), scaled to float32 in [0, 1], then standardised per channel with
the ImageNet mean (0.485, 0.456, 0.406) and std (0.229, 0.224, 0.225) - the statistics that
torchvision-pretrained trunks expect, kept when training from scratch so weights stay
interchangeable.
"""
from __future__ import annotations

import hashlib

import numpy as np
import torch
from PIL import Image
from torch import Tensor
from torch.utils.data import Dataset

from ugna.data.frame import Frame
from ugna.data.store import FrameStore

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def resize_image(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """uint8 [H, W, 3] -> uint8 [h, w, 3] with (h, w) = `size` (bilinear)."""
    h, w = size
    if image.shape[:2] == (h, w):
        return image
    return np.array(Image.fromarray(image).resize((w, h), Image.BILINEAR))


def to_tensor(image: np.ndarray) -> Tensor:
    """uint8 [h, w, 3] RGB -> float32 [3, h, w], normalised with ImageNet mean/std."""
    x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    return (x - mean) / std


class ImageCache:
    """Resized uint8 frames kept in memory by frame id (a frame is decoded once per run)."""

    def __init__(self, store: FrameStore, size: tuple[int, int]):
        self.store = store
        self.size = tuple(size)
        self._images: dict[tuple, np.ndarray] = {}
        self._digests: dict[tuple, bytes] = {}

    @staticmethod
    def key(frame: Frame) -> tuple:
        """Real and synthetic frames live in different stores: their ids may coincide."""
        return (frame.synthetic, frame.id if frame.id is not None else frame.name)

    def get(self, frame: Frame) -> np.ndarray:  # -> uint8 [h, w, 3]
        key = self.key(frame)
        image = self._images.get(key)
        if image is None:
            image = resize_image(self.store.image(frame), self.size)
            self._images[key] = image
        return image

    def digest(self, frame: Frame) -> bytes:
        """A fingerprint of the frame's network input (BLAKE2b of the resized pixels): equal
        digests, equal inputs, whatever the frame's id (ids of removed views are reused)."""
        key = self.key(frame)
        d = self._digests.get(key)
        if d is None:
            d = hashlib.blake2b(self.get(frame).tobytes(), digest_size=16).digest()
            self._digests[key] = d
        return d

    def forget(self, frames) -> None:
        """Drop frames from the cache (synthetic views removed from the run)."""
        for f in frames:
            self._images.pop(self.key(f), None)
            self._digests.pop(self.key(f), None)


class FrameImages(Dataset):
    """A list of frames as normalised tensors [3, H, W] (index i -> frames[i])."""

    def __init__(self, frames: list[Frame], cache: ImageCache):
        self.frames = list(frames)
        self.cache = cache

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> Tensor:  # -> [3, H, W]
        return to_tensor(self.cache.get(self.frames[i]))

    def batch(self, indices) -> Tensor:  # -> [len(indices), 3, H, W]
        return torch.stack([self[int(i)] for i in indices])
