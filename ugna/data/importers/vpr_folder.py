"""The VPR folder format of the common VPR evaluation tools: ``database/`` and ``queries/``
folders of images named ``@UTM_east@UTM_north@zone@letter@lat@lon@pano_id@tile@heading@pitch@
roll@height@timestamp@note@.jpg`` (only the UTM easting and northing are required).

Layout: ``SRC/database`` + ``SRC/queries`` are one split, ``test`` (evaluate a network on them
with ``ugna eval RUN --data DST``); ``SRC/{train,val,test}/{database,queries}`` give those
splits (train with ``--paradigm regular``). The folder is the role; the session is
``database`` or ``queries``.

Poses are positions only: the camera centre is (east, north, 0) in metres from the folder's
smallest easting and northing, looking along the heading where the name carries one (degrees
clockwise from north), else north, level; the intrinsics are a nominal pinhole (focal = image
width, a 53 degree horizontal field of view) since the format has none. The store is marked
``poses: position``, and the paradigms that render novel views refuse it in one line (they need
6-DoF poses: ``ugna data import images`` poses frames with SfM). Thresholds: the format's
convention, positives within 25 m and negatives beyond 25 m, no angle condition, metres. All
frames must share one UTM zone.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ugna.cameras import Camera, intrinsics_matrix, look_at
from ugna.data.importers.common import (ImportOptions, ParsedDataset, SourceFrame, Thresholds,
                                        image_size, list_images)
from ugna.data.info import POSITIONS_ONLY
from ugna.data.positives import METRES
from ugna.errors import DataError

DESCRIPTION = "VPR folder (database/ + queries/, UTM in the file names), positions only"
THRESHOLDS = Thresholds(pos_dist=25.0, neg_dist=25.0, pos_angle=None, units=METRES)
ROLE_FOLDERS = {"database": "database", "queries": "query"}
SPLIT_FOLDERS = ("train", "val", "test")
NAME_FIELDS = "@UTM_east@UTM_north@zone@letter@lat@lon@pano_id@tile@heading@..."


def parse(src: Path, options: ImportOptions) -> ParsedDataset:
    if not src.is_dir():
        raise DataError(src, "expected a folder with database/ and queries/ (or train/, val/, "
                             "test/ each holding them)")
    groups = _groups(src)
    labels = []
    for split, role_dir, role in groups:
        for rel in list_images(role_dir):
            labels.append((split, role, role_dir, rel, _utm(role_dir / rel)))
    if not labels:
        raise DataError(src, "no images in its database/ and queries/ folders")
    zones = {zone for *_, (_, _, zone, _) in labels}
    if len(zones) > 1:
        raise DataError(src, f"images from several UTM zones ({', '.join(sorted(zones))}): "
                             "positions from different zones cannot be compared")
    east0 = min(e for *_, (e, _, _, _) in labels)
    north0 = min(n for *_, (_, n, _, _) in labels)
    frames = []
    for split, role, role_dir, rel, (east, north, _, heading) in labels:
        path = role_dir / rel
        w, h = image_size(path, rel)
        centre = np.array([east - east0, north - north0, 0.0])
        a = np.deg2rad(heading or 0.0)
        c2w = look_at(centre, centre + np.array([np.sin(a), np.cos(a), 0.0]))
        cam = Camera(c2w, intrinsics_matrix(w, w, (w - 1) / 2, (h - 1) / 2), w, h)
        name = path.relative_to(src).as_posix()
        frames.append(SourceFrame(name, path, cam, src, name, split=split,
                                  session=role_dir.name, role=role))
    headings = sum(lab[4][3] is not None for lab in labels)
    notes = [f"positions only (no 6-DoF poses): {headings} of {len(labels)} names carry a heading; "
             "synthesis paradigms need posed images (`ugna data import images`)"]
    return ParsedDataset(frames, src, THRESHOLDS, meta={"poses": POSITIONS_ONLY, "utm_zone": zones.pop(),
                                                       "utm_origin": [east0, north0]},
                         notes=notes)


def _groups(src: Path) -> list[tuple[str, Path, str]]:
    """(split, role folder, role) of SRC's layout (module docstring)."""
    if any((src / r).is_dir() for r in ROLE_FOLDERS):
        parents = [("test", src)]
    else:
        parents = [(s, src / s) for s in SPLIT_FOLDERS if (src / s).is_dir()]
    out = [(split, parent / folder, role) for split, parent in parents
           for folder, role in ROLE_FOLDERS.items() if (parent / folder).is_dir()]
    if not out:
        raise DataError(src, "expected database/ and queries/ folders here (or in train/, val/ "
                             "and test/)")
    return out


def _utm(path: Path) -> tuple[float, float, str, float | None]:
    """(east, north, zone, heading or None) from a VPR file name."""
    fields = path.name.split("@")
    try:
        east, north = float(fields[1]), float(fields[2])
    except (IndexError, ValueError):
        raise DataError(path, f"file name carries no UTM position (expected {NAME_FIELDS})") from None
    if not (np.isfinite(east) and np.isfinite(north)):
        raise DataError(path, "UTM position is not finite")
    zone = "".join(fields[3:5]) if len(fields) > 4 else ""
    heading = None
    if len(fields) > 9 and fields[9].strip():
        try:
            heading = float(fields[9])
        except ValueError:
            raise DataError(path, f"heading field {fields[9]!r} is not a number") from None
    return east, north, zone, heading
