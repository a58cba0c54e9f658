"""Cambridge Landmarks: a scene folder with ``dataset_train.txt`` / ``dataset_test.txt``.

Each file has 3 header lines, then ``seqN/frameXXXXX.png X Y Z W P Q R`` per image: camera
centre and world-to-camera quaternion (w, x, y, z), metres (`Camera.from_cambridge`). The files
carry no intrinsics: the focal comes from ``--focal`` or, per image, from ``reconstruction.nvm``
(NVM_V3; names matched without their suffix, the nvm says ``.jpg`` where the txt says ``.png``;
its radial distortion term is ignored); the principal point is the image centre.
Defaults: split from the file (train/test), session = the ``seqN`` folder, VPR thresholds
10 m / 25 m / no angle (the reference code's values).
"""
from __future__ import annotations

from pathlib import Path, PurePosixPath

import numpy as np

from ugna.cameras import Camera, intrinsics_matrix
from ugna.data.positives import METRES
from ugna.data.importers.common import (ImportOptions, ParsedDataset, SourceFrame, Thresholds,
                                        image_size, pose_context, resolve_image)
from ugna.errors import DataError

DESCRIPTION = "Cambridge Landmarks scene folder (dataset_train.txt / dataset_test.txt)"
SPLIT_FILES = {"train": "dataset_train.txt", "test": "dataset_test.txt"}
HEADER_LINES = 3
NVM = "reconstruction.nvm"
THRESHOLDS = Thresholds(pos_dist=10.0, neg_dist=25.0, pos_angle=None, units=METRES)


def parse(src: Path, options: ImportOptions) -> ParsedDataset:
    files = {split: src / f for split, f in SPLIT_FILES.items() if (src / f).is_file()}
    if not files:
        raise DataError(src, f"no {' or '.join(SPLIT_FILES.values())} here")
    focals = None if options.focal is not None else read_nvm_focals(src / NVM)
    frames = []
    for split, path in files.items():
        for lineno, fields in _records(path):
            frames.append(_frame(src, path, lineno, fields, split, options.focal, focals))
    return ParsedDataset(frames, src, thresholds=THRESHOLDS)


def _records(path: Path):
    """(line number, fields) of each data line after the header; blank lines skipped."""
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(path, f"cannot read ({e})") from None
    for lineno, line in enumerate(lines[HEADER_LINES:], HEADER_LINES + 1):
        if line.strip():
            yield lineno, line.split()


def _frame(src: Path, path: Path, lineno: int, fields: list[str], split: str,
           focal: float | None, focals: dict[str, float] | None) -> SourceFrame:
    if len(fields) != 8:
        raise DataError(path, f"expected 8 fields 'IMAGE X Y Z W P Q R', got {len(fields)}", lineno)
    values = _floats(fields[1:], path, lineno)
    name, image = resolve_image(src, fields[0], path, lineno)
    width, height = image_size(image, f"listed at {path.name}:{lineno}")
    f = focal if focal is not None else _nvm_focal(focals, name, path, lineno)
    K = intrinsics_matrix(f, f, width / 2 - 0.5, height / 2 - 0.5)
    with pose_context(path, lineno):
        cam = Camera.from_cambridge(values, K, width, height)
    parts = PurePosixPath(name).parts
    session = parts[0] if len(parts) > 1 else "session0"
    return SourceFrame(name, image, cam, path, lineno, split=split, session=session)


def _floats(fields: list[str], path: Path, lineno: int) -> np.ndarray:
    try:
        return np.array([float(v) for v in fields])
    except ValueError:
        raise DataError(path, f"expected numbers after the image name, got {' '.join(fields)!r}",
                        lineno) from None


def _nvm_focal(focals: dict | None, name: str, path: Path, lineno: int) -> float:
    if focals is None:
        raise DataError(path, f"no intrinsics: {NVM} is missing; pass --focal F (pixels)", lineno)
    key = _stem(name)
    if key not in focals:
        raise DataError(path, f"{name} has no camera in {NVM}; pass --focal F (pixels)", lineno)
    return focals[key]


def _stem(name: str) -> str:
    return str(PurePosixPath(name.replace("\\", "/")).with_suffix(""))


def read_nvm_focals(path: Path) -> dict[str, float] | None:
    """NVM_V3 camera list -> {image path without suffix: focal in pixels}; None if no file."""
    if not path.is_file():
        return None
    lines = iter(enumerate(path.read_text(errors="replace").splitlines(), 1))
    lineno, header = next(lines, (1, ""))
    if not header.startswith("NVM_V3"):
        raise DataError(path, "expected an 'NVM_V3' header", lineno)
    lineno, count = next(((n, line) for n, line in lines if line.strip()), (lineno, ""))
    if not count.strip().isdigit():
        raise DataError(path, f"expected the camera count, got {count.strip()!r}", lineno)
    focals = {}
    for _ in range(int(count)):
        lineno, line = next(lines, (lineno + 1, ""))
        name, focal = _nvm_camera(line, path, lineno)
        focals[_stem(name)] = focal
    return focals


def _nvm_camera(line: str, path: Path, lineno: int) -> tuple[str, float]:
    fields = line.split()
    if len(fields) != 11:
        raise DataError(path, "expected 11 fields 'NAME FOCAL QW QX QY QZ CX CY CZ RADIAL 0', "
                              f"got {len(fields)}", lineno)
    try:
        focal = float(fields[1])
    except ValueError:
        raise DataError(path, f"focal {fields[1]!r} is not a number", lineno) from None
    if not (np.isfinite(focal) and focal > 0):
        raise DataError(path, f"focal must be positive, got {focal}", lineno)
    return fields[0], focal
