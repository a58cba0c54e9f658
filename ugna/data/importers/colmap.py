"""COLMAP: a sparse model (text or binary, read by pycolmap) + its images folder.

SRC is a COLMAP project folder: the model is ``--model`` or the first of ``sparse/0``,
``sparse``, SRC holding one; images are ``--images`` (default ``images``), both relative to SRC.
Camera models SIMPLE_PINHOLE and PINHOLE are imported as they are; SIMPLE_RADIAL, RADIAL, OPENCV
and FULL_OPENCV are undistorted once to pinhole (OpenCV); others are refused. COLMAP's principal
point (first pixel centre at 0.5) is shifted to ours. Poses are ``image.cam_from_world()``.
The sparse points are kept as ``sparse_points.npz`` (``xyz`` float64 [N, 3], ``rgb`` uint8
[N, 3], ``error`` float64 [N] reprojection error in pixels). Images the model has no pose for
are skipped (listed in the report). Defaults: split ``train``, session ``session0``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ugna.cameras import Camera, intrinsics_matrix
from ugna.data.importers.common import (PIXEL_CENTER, ImportOptions, ParsedDataset, SourceFrame,
                                        list_images, pose_context, resolve_image)
from ugna.data.store import POINTS_FILE
from ugna.errors import DataError

DESCRIPTION = "COLMAP project: sparse model (text or binary) + images folder"
MODEL_DIRS = ("sparse/0", "sparse", ".")

# model -> (param indices of fx, fy, cx, cy; param indices of OpenCV k1, k2, p1, p2, k3...)
LAYOUTS = {
    "SIMPLE_PINHOLE": ((0, 0, 1, 2), ()),
    "PINHOLE": ((0, 1, 2, 3), ()),
    "SIMPLE_RADIAL": ((0, 0, 1, 2), (3,)),
    "RADIAL": ((0, 0, 1, 2), (3, 4)),
    "OPENCV": ((0, 1, 2, 3), (4, 5, 6, 7)),
    "FULL_OPENCV": ((0, 1, 2, 3), tuple(range(4, 12))),
}


def parse(src: Path, options: ImportOptions) -> ParsedDataset:
    model_dir = find_model(src, options.model)
    images_dir = src / (options.images or "images")
    if not images_dir.is_dir():
        raise DataError(images_dir, "image folder does not exist; pass --images DIR")
    parsed = from_reconstruction(read_model(model_dir), images_dir, model_dir)
    in_model = {f.name for f in parsed.frames} | {name for name, _ in parsed.skipped}
    parsed.skipped += [(name, "image not in the COLMAP model") for name in
                       list_images(images_dir, recursive=True) if name not in in_model]
    return parsed


def find_model(src: Path, given: str | None) -> Path:
    if given is not None:
        if not _has_model(src / given):
            raise DataError(src / given, "no COLMAP model here (images.txt or images.bin)")
        return src / given
    for rel in MODEL_DIRS:
        if _has_model(src / rel):
            return src / rel
    raise DataError(src, "no COLMAP model in sparse/0, sparse or SRC; pass --model DIR")


def _has_model(folder: Path) -> bool:
    return any((folder / f"images{ext}").is_file() for ext in (".bin", ".txt"))


def model_file(model_dir: Path, what: str) -> Path:
    """The model's cameras/images file, binary or text, for messages."""
    binary = model_dir / f"{what}.bin"
    return binary if binary.is_file() else model_dir / f"{what}.txt"


def read_model(model_dir: Path):
    import pycolmap

    try:
        return pycolmap.Reconstruction(model_dir)
    except (ValueError, RuntimeError, OSError) as e:
        raise DataError(model_dir, f"cannot read the COLMAP model ({e})") from None


def from_reconstruction(rec, images_dir: Path, model_dir: Path | None,
                        label: Path | None = None) -> ParsedDataset:
    """Frames of every posed image of a `pycolmap.Reconstruction`, sparse points as arrays.

    Messages name the model's files, or `label` for a model that has none on disk.
    """
    images_file = label or model_file(model_dir, "images")
    cameras_file = label or model_file(model_dir, "cameras")
    frames, skipped = [], []
    for image in sorted(rec.images.values(), key=lambda im: im.name):
        if not image.has_pose:
            skipped.append((image.name, "the model has no pose for it"))
            continue
        camera = rec.cameras[image.camera_id]
        frames.append(_frame(image, camera, images_dir, images_file, cameras_file))
    return ParsedDataset(frames, images_file, arrays={POINTS_FILE: sparse_points(rec)},
                         skipped=skipped)


def intrinsics(camera, cameras_file: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """A COLMAP camera -> (pinhole K in our pixel convention, OpenCV distortion or None)."""
    where = f"camera {camera.camera_id}"
    model = camera.model.name
    if model not in LAYOUTS:
        raise DataError(cameras_file, f"camera model {model} is not supported (only "
                                      f"{', '.join(LAYOUTS)}); undistort the model first", where)
    params = np.asarray(camera.params, dtype=np.float64)
    k_idx, d_idx = LAYOUTS[model]
    fx, fy, cx, cy = params[list(k_idx)]
    if not (np.all(np.isfinite(params)) and fx > 0 and fy > 0):
        raise DataError(cameras_file, f"bad intrinsics {params.tolist()} (need finite values, "
                                      "positive focal)", where)
    dist = None
    if d_idx:
        dist = np.zeros(max(4, len(d_idx)))
        dist[:len(d_idx)] = params[list(d_idx)]
    return intrinsics_matrix(fx, fy, cx - PIXEL_CENTER, cy - PIXEL_CENTER), dist


def _frame(image, camera, images_dir: Path, images_file: Path, cameras_file: Path) -> SourceFrame:
    K, dist = intrinsics(camera, cameras_file)
    name, path = resolve_image(images_dir, image.name, images_file, image.name)
    pose = image.cam_from_world()  # world -> camera, OpenCV axes
    with pose_context(images_file, image.name):
        cam = Camera.from_colmap(pose.rotation.matrix(), pose.translation, K, camera.width,
                                 camera.height)
    return SourceFrame(name, path, cam, images_file, image.name, dist=dist)


def sparse_points(rec) -> dict[str, np.ndarray]:
    points = [rec.points3D[i] for i in sorted(rec.points3D.keys())]
    return {
        "xyz": np.array([p.xyz for p in points], dtype=np.float64).reshape(-1, 3),
        "rgb": np.array([p.color for p in points], dtype=np.uint8).reshape(-1, 3),
        "error": np.array([p.error for p in points], dtype=np.float64).reshape(-1),
    }
