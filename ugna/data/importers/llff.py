"""LLFF: ``poses_bounds.npy`` (N x 17) + an image folder.

Each row is a 3x5 ``[down, right, back | t | hwf]`` camera-to-world block (`Camera.from_llff`;
hwf is for the full-resolution images, so the focal is scaled by the actual image size) and the
near/far depth bounds, stored in the store meta as ``bounds`` (a list of {name, near, far}).
Images are matched to rows in file-name order, as LLFF does. SRC is the folder (or the .npy).
Defaults: split ``train``, session ``session0``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ugna.cameras import Camera
from ugna.data.importers.common import (ImportOptions, ParsedDataset, SourceFrame, image_size,
                                        list_images, pose_context, resolve_image)
from ugna.errors import DataError

DESCRIPTION = "LLFF poses_bounds.npy + images folder (images, images_4, images_8, ...)"
POSES = "poses_bounds.npy"


def parse(src: Path, options: ImportOptions) -> ParsedDataset:
    src = src.parent if src.is_file() and src.name == POSES else src
    poses_path = src / POSES
    rows = _load(poses_path)  # [N, 17]
    folder = _images_dir(src, len(rows), options.images, poses_path)
    names = list_images(folder)
    if len(names) != len(rows):
        raise DataError(poses_path, f"{len(rows)} poses but {len(names)} images in {folder}")
    frames, bounds = [], []
    for i, (rel, row) in enumerate(zip(names, rows)):
        frames.append(_frame(folder, rel, row, poses_path, f"row {i}, {rel}"))
        bounds.append({"name": frames[-1].name, "near": float(row[15]), "far": float(row[16])})
    return ParsedDataset(frames, poses_path, meta={"bounds": bounds},
                         notes=[f"images from {folder}"])


def _load(path: Path) -> np.ndarray:
    try:
        rows = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise DataError(path, f"no {POSES} here") from None
    except (OSError, ValueError) as e:
        raise DataError(path, f"not a readable .npy array ({e})") from None
    if rows.ndim != 2 or rows.shape[1] != 17 or not np.issubdtype(rows.dtype, np.number):
        raise DataError(path, f"expected a numeric N x 17 array, got {rows.dtype} {rows.shape}")
    return rows.astype(np.float64)


def _images_dir(src: Path, n: int, given: str | None, poses_path: Path) -> Path:
    if given is not None:
        folder = src / given
        if not folder.is_dir():
            raise DataError(folder, "image folder (--images) does not exist")
        return folder
    found = []
    for folder in [src / "images"] + sorted(src.glob("images_*"), key=_factor):
        if folder.is_dir():
            count = len(list_images(folder))
            if count == n:
                return folder
            found.append(f"{folder.name} has {count}")
    raise DataError(poses_path, f"{n} poses but no image folder with {n} images "
                                f"({'; '.join(found) or 'no images* folder'}); pass --images DIR")


def _factor(folder: Path) -> int:
    suffix = folder.name.removeprefix("images_")
    return int(suffix) if suffix.isdigit() else 1 << 30


def _frame(folder: Path, rel: str, row: np.ndarray, poses_path: Path, where: str) -> SourceFrame:
    name, path = resolve_image(folder, rel, poses_path, where)
    width, height = image_size(path, f"listed at {poses_path.name} [{where}]")
    block = row[:15].reshape(3, 5)
    h, w, f = block[:, 4]
    if not (np.all(np.isfinite(block[:, 4])) and h > 0 and w > 0):
        raise DataError(poses_path, f"bad image size in hwf: h={h}, w={w}", where)
    near, far = row[15:]
    if not (np.isfinite(near) and np.isfinite(far) and 0 <= near < far):
        raise DataError(poses_path, f"bad depth bounds near={near}, far={far}", where)
    with pose_context(poses_path, where):
        cam = Camera.from_llff(block, width, height)
    return SourceFrame(name, path, cam, poses_path, where)
