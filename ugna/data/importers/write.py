"""Writing frames into the staging store: strict read, undistortion, downscaling.

An image whose pixels are not changed (no distortion, ``--downscale 1``) is stored as the source
file's bytes, unchanged, after they were decoded once to prove they are an image. Otherwise the
processed image is stored as PNG (``images/<name>`` with a ``.png`` suffix).
"""
from __future__ import annotations

from pathlib import Path, PurePosixPath

import cv2
import numpy as np

from ugna.cameras import Camera
from ugna.data.frame import Frame
from ugna.data.importers.common import SourceFrame, fit_camera, read_image_bytes
from ugna.data.store import FrameStore
from ugna.errors import DataError

BATCH = 16  # frames per store transaction (bounds the decoded images held in memory)


def stored_path(sf: SourceFrame, downscale: int) -> str:
    """Where the frame's image goes in the store, relative to its root."""
    rel = f"images/{sf.name}"
    if sf.needs_undistort or downscale > 1:
        rel = str(PurePosixPath(rel).with_suffix(".png"))
    return rel


def check_stored_paths(frames: list[SourceFrame], downscale: int) -> None:
    """Two sources that would land on one stored file (``a.jpg`` and ``a.png`` -> ``a.png``)."""
    seen: dict[str, SourceFrame] = {}
    for sf in frames:
        rel = stored_path(sf, downscale)
        if rel in seen:
            raise DataError(sf.src_file, f"{sf.name!r} and {seen[rel].name!r} would both be "
                                         f"stored as {rel} (they become PNG)", sf.where)
        seen[rel] = sf


def undistort(rgb: np.ndarray, cam: Camera, dist: np.ndarray) -> tuple[np.ndarray, Camera]:
    """Undistort to a pinhole camera of the same size with no black border (OpenCV alpha=0)."""
    size = (cam.width, cam.height)
    coeffs = np.asarray(dist, dtype=np.float64)
    new_k, _ = cv2.getOptimalNewCameraMatrix(cam.K, coeffs, size, 0, size)
    out = cv2.undistort(rgb, cam.K, coeffs, None, new_k)
    return out, Camera(cam.c2w, new_k, cam.width, cam.height)


def downscale(rgb: np.ndarray, cam: Camera, factor: int) -> tuple[np.ndarray, Camera]:
    """Shrink by an integer factor (area filter); sizes are floored, K follows `Camera.scaled`."""
    w, h = max(1, cam.width // factor), max(1, cam.height // factor)
    return cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA), cam.scaled(w, h)


def prepare(sf: SourceFrame, scene: str, factor: int) -> tuple[Frame, bytes | np.ndarray]:
    """Read the frame's image strictly and turn it into what the store keeps."""
    data, rgb = read_image_bytes(sf.image, sf.listed_at)
    cam = fit_camera(sf, rgb.shape[1], rgb.shape[0])
    image: bytes | np.ndarray = data
    if sf.needs_undistort:
        rgb, cam = undistort(rgb, cam, sf.dist)
        image = rgb
    if factor > 1:
        rgb, cam = downscale(rgb, cam, factor)
        image = rgb
    frame = Frame(sf.name, cam, scene=scene, session=sf.session, split=sf.split, role=sf.role,
                  path=stored_path(sf, factor))
    return frame, image


def write_store(root: Path, frames: list[SourceFrame], meta: dict,
                arrays: dict[str, dict[str, np.ndarray]], scene: str, factor: int) -> list[Frame]:
    """Create the store at `root` and add every frame (in batches); write the extra arrays."""
    written: list[Frame] = []
    with FrameStore.create(root, meta) as store:
        for i in range(0, len(frames), BATCH):
            written += store.add([prepare(sf, scene, factor) for sf in frames[i:i + BATCH]])
    for name, values in arrays.items():
        np.savez(root / name, **values)
    return written
