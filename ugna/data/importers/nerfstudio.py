"""nerfstudio / instant-ngp ``transforms.json``.

SRC is the folder holding ``transforms.json`` or the json file itself. Intrinsics ``fl_x fl_y cx
cy w h`` and distortion ``k1 k2 [k3] p1 p2`` may be global or per frame (per frame wins);
instant-ngp files may give only ``camera_angle_x`` (and ``camera_angle_y``); a missing ``cx``/``cy``
is the image centre; missing ``w``/``h`` come from the image. ``transform_matrix`` is an OpenGL
camera-to-world. ``file_path`` is relative to the json's folder and may omit its extension (.png,
.jpg, .jpeg are tried). Only OPENCV and PINHOLE camera models are accepted; distorted images are
undistorted once to pinhole on import. Defaults: split ``train``, session ``session0``.
"""
from __future__ import annotations

import json
import math
from pathlib import Path, PurePosixPath

import numpy as np

from ugna.cameras import Camera, intrinsics_matrix
from ugna.data.importers.common import (PIXEL_CENTER, ImportOptions, ParsedDataset, SourceFrame,
                                        image_size, pose_context, resolve_image)
from ugna.data.imageio import IMAGE_SUFFIXES
from ugna.errors import DataError

DESCRIPTION = "nerfstudio / instant-ngp transforms.json (SRC: its folder or the file)"
MANIFEST = "transforms.json"
MODELS = ("OPENCV", "PINHOLE")
DIST_KEYS = ("k1", "k2", "p1", "p2", "k3")  # OpenCV coefficient order
INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_angle_x", "camera_angle_y",
                  "camera_model", "is_fisheye") + DIST_KEYS
EXTENSIONS = (".png", ".jpg", ".jpeg", ".PNG", ".JPG", ".JPEG")


def parse(src: Path, options: ImportOptions) -> ParsedDataset:
    manifest = src / MANIFEST if src.is_dir() else src
    doc = _load(manifest)
    frames_doc = doc.get("frames")
    if not isinstance(frames_doc, list):
        raise DataError(manifest, "expected a 'frames' list")
    shared = {k: doc[k] for k in INTRINSIC_KEYS if k in doc}
    frames = [_frame(manifest, i, fd, shared) for i, fd in enumerate(frames_doc)]
    return ParsedDataset(frames, manifest)


def _load(manifest: Path) -> dict:
    try:
        text = manifest.read_text()
    except FileNotFoundError:
        raise DataError(manifest, f"no {MANIFEST} here") from None
    except OSError as e:
        raise DataError(manifest, f"cannot read ({e.strerror})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise DataError(manifest, f"not valid JSON ({e.msg})", e.lineno) from None
    if not isinstance(doc, dict):
        raise DataError(manifest, "expected a JSON object at the top level")
    return doc


def _frame(manifest: Path, i: int, fd, shared: dict) -> SourceFrame:
    where = f"frames[{i}]"
    if not isinstance(fd, dict) or not isinstance(fd.get("file_path"), str):
        raise DataError(manifest, "each frame needs a 'file_path' string", where)
    name, path = _find_image(manifest, fd["file_path"], where)
    intr = {**shared, **{k: fd[k] for k in INTRINSIC_KEYS if k in fd}}
    _check_model(intr, manifest, where)
    w, h = _size(intr, path, manifest, where)
    K = _intrinsics(intr, w, h, manifest, where)
    dist = np.array([_number(intr, k, manifest, where, 0.0) for k in DIST_KEYS])
    with pose_context(manifest, where):
        cam = Camera.from_nerfstudio(_matrix(fd, manifest, where), K, w, h)
    return SourceFrame(name, path, cam, manifest, where, dist=dist)


def _matrix(fd: dict, manifest: Path, where) -> np.ndarray:
    try:
        m = np.asarray(fd["transform_matrix"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        m = None
    if m is None or m.shape not in ((4, 4), (3, 4)):
        raise DataError(manifest, "needs a numeric 4x4 'transform_matrix'", where)
    if not np.all(np.isfinite(m)):
        raise DataError(manifest, "bad camera: pose contains NaN or inf", where)
    return m


def _find_image(manifest: Path, rel: str, where) -> tuple[str, Path]:
    name, path = resolve_image(manifest.parent, rel, manifest, where)
    if path.exists() or PurePosixPath(name).suffix.lower() in IMAGE_SUFFIXES:
        return name, path
    for ext in EXTENSIONS:
        if path.with_name(path.name + ext).exists():
            return resolve_image(manifest.parent, name + ext, manifest, where)
    raise DataError(manifest, f"no image for file_path {rel!r} (tried {', '.join(EXTENSIONS)})",
                    where)


def _check_model(intr: dict, manifest: Path, where) -> None:
    model = intr.get("camera_model", "OPENCV")
    if intr.get("is_fisheye") or model not in MODELS:
        shown = "fisheye" if intr.get("is_fisheye") else model
        raise DataError(manifest, f"camera model {shown!r} is not supported (only "
                                  f"{', '.join(MODELS)}); undistort the images first", where)


def _number(d: dict, key: str, manifest: Path, where, default=None) -> float | None:
    if key not in d:
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise DataError(manifest, f"{key!r} must be a finite number, got {v!r}", where)
    return float(v)


def _size(intr: dict, path: Path, manifest: Path, where) -> tuple[int, int]:
    w, h = _number(intr, "w", manifest, where), _number(intr, "h", manifest, where)
    if w is None or h is None:
        return image_size(path, f"listed at {manifest.name} [{where}]")
    return int(w), int(h)


def _intrinsics(intr: dict, w: int, h: int, manifest: Path, where) -> np.ndarray:
    fx = _number(intr, "fl_x", manifest, where)
    if fx is None and "camera_angle_x" in intr:
        fx = 0.5 * w / math.tan(0.5 * _number(intr, "camera_angle_x", manifest, where))
    if fx is None:
        raise DataError(manifest, "no focal length: give 'fl_x' or 'camera_angle_x'", where)
    fy = _number(intr, "fl_y", manifest, where)
    if fy is None and "camera_angle_y" in intr:
        fy = 0.5 * h / math.tan(0.5 * _number(intr, "camera_angle_y", manifest, where))
    cx = _number(intr, "cx", manifest, where, w / 2)
    cy = _number(intr, "cy", manifest, where, h / 2)
    return intrinsics_matrix(fx, fx if fy is None else fy, cx - PIXEL_CENTER, cy - PIXEL_CENTER)
