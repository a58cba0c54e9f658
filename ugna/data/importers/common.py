"""Shared parts of the importers: options, the report, source-frame records, validation helpers.

Conventions every importer follows:

- a frame's ``name`` is its image path relative to the format's image root, as the source names
  it (POSIX, normalised); the image is stored under ``images/<name>``;
- principal points follow `ugna.cameras` (pixel centres at integer coordinates, OpenCV). Formats
  that put the first pixel's centre at 0.5 (COLMAP, nerfstudio) are shifted by `PIXEL_CENTER`;
- every pose goes through `Camera` validation; a `PoseError` becomes a `DataError` naming the
  file and the line or frame.
"""
from __future__ import annotations

import ast
import inspect
import posixpath
import re
from contextlib import contextmanager
from functools import lru_cache
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np
from PIL import Image, UnidentifiedImageError

from ugna.cameras import Camera, PoseError
from ugna.data.imageio import IMAGE_SUFFIXES, decode_image
from ugna.data.positives import CAPTURE_UNITS
from ugna.errors import DataError, UgnaError

PIXEL_CENTER = 0.5
"""First pixel centre of COLMAP / nerfstudio principal points (ours: 0, as OpenCV)."""

ASPECT_TOL = 0.01
"""Relative aspect-ratio difference under which a camera is rescaled to its image's size."""

SFM_CAMERAS = ("SIMPLE_RADIAL", "PINHOLE")


@dataclass(frozen=True)
class ImportOptions:
    """Everything `ugna data import` can be told; each default lives here, once."""

    scene: str | None = None
    """Scene name given to every frame (default: the SRC folder's name)."""
    split: tuple[str, ...] = ()
    """Split rules SPLIT=SELECTOR, in order, later ones win, e.g. test=every:8
    (default: the format's - cambridge train/test from its files, others train - with val and
    test carved from train where the format gives none: the last whole sessions when there
    are 3 or more, else the last 15% + 15% of the frames in name order as contiguous val and
    test blocks; any --split rule turns the carving off)."""
    session: tuple[str, ...] = ()
    """Session rules NAME=SELECTOR, e.g. night=glob:*night*
    (default: cambridge the seqN folder, others session0)."""
    role: tuple[str, ...] = ()
    """Role rules database|query=SELECTOR
    (default: in a split of several sessions the largest is the database and the others are
    queries; in a split of one session every 2nd frame in name order is a query)."""
    downscale: int = 1
    """Integer factor to shrink images by; intrinsics are rescaled to match."""
    pos_dist: float | None = None
    """VPR positive radius in world units (default: cambridge 10 m; others auto =
    10% of the camera-centre bounding-box diagonal)."""
    neg_dist: float | None = None
    """VPR negative radius (default: cambridge 25 m; others, or with --pos-dist given,
    2.5 x pos_dist)."""
    pos_angle: float | None = None
    """VPR positive max viewing-direction difference in degrees
    (default: none, no angle condition)."""
    focal: float | None = None
    """cambridge: focal length in pixels for every image
    (default: per image from reconstruction.nvm)."""
    images: str | None = None
    """llff/colmap: image folder relative to SRC (default: llff the first of images,
    images_4, images_8, ... holding N images; colmap images)."""
    model: str | None = None
    """colmap: sparse model folder relative to SRC
    (default: the first of sparse/0, sparse, SRC that holds a model)."""
    sfm_camera: str = "SIMPLE_RADIAL"
    """images: the one camera model SfM estimates for all images."""
    sfm_max_features: int = 8192
    """images: most SIFT features per image."""
    threads: int = 2
    """images: CPU threads for feature extraction, matching and mapping."""
    seed: int = 0
    """images: random seed of the incremental mapper."""
    force: bool = False
    """Replace DST if it is an existing frame store
    (the old one is removed only once the new one is in place)."""

    def __post_init__(self) -> None:
        for name in ("split", "session", "role"):
            rules = getattr(self, name) or ()
            object.__setattr__(self, name, (rules,) if isinstance(rules, str) else tuple(rules))
        _check_options(self)
        object.__setattr__(self, "downscale", int(self.downscale))


def _check_options(o: ImportOptions) -> None:
    if int(o.downscale) != o.downscale or o.downscale < 1:
        raise UgnaError(f"--downscale must be a positive integer, got {o.downscale}")
    for flag, v in (("--pos-dist", o.pos_dist), ("--neg-dist", o.neg_dist), ("--focal", o.focal)):
        if v is not None and not (np.isfinite(v) and v > 0):
            raise UgnaError(f"{flag} must be a positive number, got {v}")
    if o.pos_dist is not None and o.neg_dist is not None and o.neg_dist < o.pos_dist:
        raise UgnaError(f"--neg-dist ({o.neg_dist}) must be >= --pos-dist ({o.pos_dist})")
    if o.pos_angle is not None and not 0 < o.pos_angle <= 180:
        raise UgnaError(f"--pos-angle must be in (0, 180] degrees, got {o.pos_angle}")
    if o.sfm_camera not in SFM_CAMERAS:
        raise UgnaError(f"--sfm-camera must be one of {', '.join(SFM_CAMERAS)}, "
                        f"got {o.sfm_camera!r}")
    if o.threads < 1 or o.sfm_max_features < 1:
        raise UgnaError("--threads and --sfm-max-features must be >= 1")


@lru_cache(maxsize=None)
def field_docs(cls) -> dict[str, str]:
    """Attribute docstrings of a dataclass (the string literal under each field)."""
    try:
        tree = ast.parse(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    body, docs = tree.body[0].body, {}
    for prev, node in zip(body, body[1:]):
        if (isinstance(prev, ast.AnnAssign) and isinstance(prev.target, ast.Name)
                and isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)):
            docs[prev.target.id] = " ".join(str(node.value.value).split())
    return docs


@dataclass(frozen=True)
class Thresholds:
    """A format's default VPR thresholds; None distances mean "auto" (see `ImportOptions`)."""

    pos_dist: float | None = None
    neg_dist: float | None = None
    pos_angle: float | None = None
    units: str = CAPTURE_UNITS  # what the format's poses are measured in


AUTO = Thresholds()
AUTO_POS_FRACTION = 0.10  # auto pos_dist = this x diagonal of the camera-centre bounding box
AUTO_NEG_FACTOR = 2.5  # neg_dist = this x pos_dist when not given


@dataclass
class SourceFrame:
    """One frame as a parser found it, before images are read and written."""

    name: str  # image path relative to the image root (POSIX); unique
    image: Path  # the source image file
    camera: Camera  # pinhole part, at the size the source states
    src_file: Path  # the file that listed it (for messages)
    where: str | int  # line number or frame label in `src_file`
    dist: np.ndarray | None = None  # OpenCV distortion (k1, k2, p1, p2[, k3...]) of `camera`
    split: str = "train"
    session: str = "session0"
    role: str | None = None  # None: the default role rule decides

    @property
    def origin(self) -> str:
        return origin(self.src_file, self.where)

    @property
    def listed_at(self) -> str:
        """Short location for messages about the image file: 'dataset_train.txt:5'."""
        return "listed at " + origin(self.src_file.name, self.where)

    @property
    def needs_undistort(self) -> bool:
        return self.dist is not None and bool(np.any(self.dist != 0))


@dataclass
class ParsedDataset:
    """What a format parser returns: frames plus whatever the store should keep beside them."""

    frames: list[SourceFrame]
    manifest: Path  # the main source file or folder (for messages)
    thresholds: Thresholds = AUTO
    meta: dict = field(default_factory=dict)  # format-specific store meta (e.g. llff bounds)
    arrays: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  # DST/<key> .npz files
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (name, reason)
    notes: list[str] = field(default_factory=list)


def origin(path: str | Path, where: str | int | None) -> str:
    """'file:line' or 'file [frame]', as `DataError` prints locations."""
    if isinstance(where, int):
        return f"{path}:{where}"
    return str(path) if where is None else f"{path} [{where}]"


@contextmanager
def pose_context(path: Path, where: str | int):
    """Turn a `PoseError` raised inside into a `DataError` naming `path` and `where`."""
    try:
        yield
    except PoseError as e:
        raise DataError(path, f"bad camera: {e}", where) from None


def resolve_image(root: Path, rel: str, src_file: Path, where) -> tuple[str, Path]:
    """Manifest image path -> (normalised name, file path); refuses paths leaving `root`."""
    text = str(rel).replace("\\", "/")
    if PurePosixPath(text).is_absolute() or re.match(r"^[A-Za-z]:/", text):
        raise DataError(src_file, f"image path {rel!r} is absolute; it must be relative to {root}",
                        where)
    name = posixpath.normpath(text) if text else "."
    if name == "." or name == ".." or name.startswith("../"):
        raise DataError(src_file, f"image path {rel!r} escapes the dataset root {root}", where)
    path = root / name
    if not path.resolve().is_relative_to(root.resolve()):
        raise DataError(src_file, f"image path {rel!r} resolves outside the dataset root {root} "
                                  f"(to {path.resolve()})", where)
    return name, path


def image_size(path: Path, where=None) -> tuple[int, int]:
    """(width, height) from the image header; missing/unreadable/undecodable -> `DataError`."""
    try:
        with Image.open(path) as im:
            return im.size
    except FileNotFoundError:
        raise DataError(path, "image file is missing", where) from None
    except (UnidentifiedImageError, SyntaxError, ValueError) as e:
        raise DataError(path, f"image cannot be decoded ({e})", where) from None
    except OSError as e:
        raise DataError(path, f"image file is unreadable ({e.strerror or e})", where) from None


def read_image_bytes(path: Path, where=None) -> tuple[bytes, np.ndarray]:
    """The file's bytes and their strict decoding (uint8 [H, W, 3] RGB)."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise DataError(path, "image file is missing", where) from None
    except OSError as e:
        raise DataError(path, f"image file is unreadable ({e.strerror})", where) from None
    return data, decode_image(data, path, where)


def fit_camera(sf: SourceFrame, width: int, height: int) -> Camera:
    """The frame's camera at the image's actual size (rescaled if only the resolution differs)."""
    cam = sf.camera
    if (cam.width, cam.height) == (width, height):
        return cam
    if abs((width / height) / (cam.width / cam.height) - 1) > ASPECT_TOL:
        raise DataError(sf.image, f"image is {width}x{height} but {sf.origin} gives a "
                                  f"{cam.width}x{cam.height} camera (different aspect ratio)",
                        sf.listed_at)
    return cam.scaled(width, height)


def check_frames(parsed: ParsedDataset) -> None:
    """Non-empty, unique names; every image present with a size that fits its camera."""
    if not parsed.frames:
        raise DataError(parsed.manifest, "the dataset has no frames")
    seen: dict[str, SourceFrame] = {}
    for sf in parsed.frames:
        if sf.name in seen:
            raise DataError(sf.src_file, f"duplicate image name {sf.name!r} (also listed at "
                                         f"{seen[sf.name].origin})", sf.where)
        seen[sf.name] = sf
    for sf in parsed.frames:
        sf.camera = fit_camera(sf, *image_size(sf.image, sf.listed_at))


def resolve_thresholds(frames: list[SourceFrame], defaults: Thresholds,
                       options: ImportOptions) -> tuple[dict, list[str]]:
    """Meta ``pos_dist``, ``neg_dist``, ``pos_angle`` from the options and the format defaults."""
    notes = []
    pos = options.pos_dist if options.pos_dist is not None else defaults.pos_dist
    if pos is None:
        centres = np.array([f.camera.center for f in frames])  # [N, 3]
        diagonal = float(np.linalg.norm(centres.max(0) - centres.min(0)))
        pos = AUTO_POS_FRACTION * diagonal
        notes.append(f"pos_dist auto: {AUTO_POS_FRACTION:.0%} of the camera-centre bounding-box "
                     f"diagonal ({diagonal:.4g})")
        if diagonal == 0:
            notes.append("all camera centres coincide: pos_dist is 0; pass --pos-dist")
    neg = options.neg_dist
    if neg is None:
        use_default = options.pos_dist is None and defaults.neg_dist is not None
        neg = defaults.neg_dist if use_default else AUTO_NEG_FACTOR * pos
    if neg < pos:
        raise UgnaError(f"neg_dist ({neg:.4g}) must be >= pos_dist ({pos:.4g}); set --neg-dist")
    angle = options.pos_angle if options.pos_angle is not None else defaults.pos_angle
    return {"pos_dist": float(pos), "neg_dist": float(neg),
            "pos_angle": None if angle is None else float(angle), "units": defaults.units}, notes


@dataclass
class ImportReport:
    """What an import did; `summary` is the text `ugna data import` prints."""

    format: str
    source: Path
    destination: Path
    frames: int  # frames imported
    counts: dict[str, dict[str, int]]  # split -> role -> frames
    sessions: dict[str, int]  # session -> frames
    thresholds: dict
    undistorted: int = 0  # frames undistorted to pinhole
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (name, reason)
    seconds: dict[str, float] = field(default_factory=dict)  # phase -> wall time
    notes: list[str] = field(default_factory=list)
    layout: str = ""  # the written store's table (`ugna data info`), printed after the summary

    MAX_LISTED = 20  # skipped frames listed by name in the summary

    def summary(self) -> str:
        total = sum(self.seconds.values())
        phases = ", ".join(f"{k} {v:.1f} s" for k, v in self.seconds.items())
        lines = [f"imported {self.frames} frames ({self.format}) from {self.source} into "
                 f"{self.destination} in {total:.1f} s ({phases})"]
        for split, roles in self.counts.items():
            lines.append(f"  {split}: " + ", ".join(f"{n} {r}" for r, n in roles.items()))
        lines.append("  sessions: " + ", ".join(f"{s} ({n})" for s, n in self.sessions.items()))
        if self.undistorted:
            lines.append(f"  undistorted {self.undistorted} frames to pinhole (OpenCV)")
        t = self.thresholds
        units = t.get("units", CAPTURE_UNITS)
        lines.append(f"  thresholds: pos_dist {t['pos_dist']:.4g} {units}, neg_dist "
                     f"{t['neg_dist']:.4g} {units}, pos_angle "
                     f"{'none' if t['pos_angle'] is None else t['pos_angle']}")
        lines += self._skipped_lines() + [f"  note: {n}" for n in self.notes]
        if self.layout:
            lines += ["", self.layout]
        return "\n".join(lines)

    def _skipped_lines(self) -> list[str]:
        if not self.skipped:
            return []
        out = [f"  skipped {len(self.skipped)} of {len(self.skipped) + self.frames} frames:"]
        out += [f"    {name}: {why}" for name, why in self.skipped[:self.MAX_LISTED]]
        if len(self.skipped) > self.MAX_LISTED:
            out.append(f"    ... and {len(self.skipped) - self.MAX_LISTED} more")
        return out


def list_images(folder: Path, recursive: bool = False) -> list[str]:
    """Image files in `folder` (by suffix, hidden ones skipped) as sorted relative POSIX names."""
    found = folder.rglob("*") if recursive else folder.iterdir()
    names = []
    for p in found:
        rel = p.relative_to(folder)
        hidden = any(part.startswith(".") for part in rel.parts)
        if hidden or p.suffix.lower() not in IMAGE_SUFFIXES:
            continue
        if p.is_file() or p.is_symlink():
            names.append(rel.as_posix())
    return sorted(names)
