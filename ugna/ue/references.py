"""Which real frames a candidate is compared with, and the depth the warp assumes.

References of a pose are the N nearest real training frames **of the same scene**, sorted by
the pose distance ``|c_a - c_b| + rotation_weight * scene_scale * angle(a, b) / pi`` (centre
distance plus a small viewing-direction term, so that at equal distance a frame looking the
same way ranks first; ties keep frame order). In training a target never references itself.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ugna.cameras import Camera
from ugna.data.frame import Frame
from ugna.data.positives import Thresholds
from ugna.data.store import FrameStore
from ugna.errors import UgnaError
from ugna.data.store import POINTS_FILE

MAX_DEPTH_POINTS = 20000
"""Sparse points used for the median depth (a seeded subsample of larger clouds)."""


def pose_distance(centres_a: np.ndarray, forwards_a: np.ndarray, centres_b: np.ndarray,
                  forwards_b: np.ndarray, rotation_weight: float, scene_scale: float) -> np.ndarray:
    """Reference ranking distance between poses a [M, 3] and b [R, 3] (centres, unit forwards):
    [M, R] float64 (see the module docstring)."""
    dist = np.linalg.norm(centres_a[:, None] - centres_b[None], axis=-1)
    cos = np.clip(forwards_a @ forwards_b.T, -1.0, 1.0)
    return dist + rotation_weight * scene_scale * np.arccos(cos) / np.pi


def nearest_references(dist: np.ndarray, n: int, exclude: np.ndarray | None = None,
                       skip: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The `n` nearest columns of each row of `dist` [M, R], nearest first.

    `exclude` [M]: a column index per row that must never be chosen (a training target itself;
    -1 = none). `skip` [M]: start this many ranks down the ranking (0 = the nearest; clipped so
    that n references remain where possible). Rows with fewer than n candidates are padded with
    index 0 and mask False. Returns indices int64 [M, n] and mask bool [M, n].
    """
    m, r = dist.shape
    d = dist.astype(np.float64, copy=True)
    if exclude is not None:
        rows = np.flatnonzero(exclude >= 0)
        d[rows, exclude[rows]] = np.inf
    order = np.argsort(d, axis=1, kind="stable")  # [M, R]
    available = np.isfinite(np.take_along_axis(d, order, axis=1)).sum(axis=1)  # [M]
    start = np.zeros(m, np.int64) if skip is None else np.asarray(skip, np.int64)
    start = np.clip(np.minimum(start, available - n), 0, None)
    ranks = start[:, None] + np.arange(n)[None]  # [M, n]
    mask = ranks < available[:, None]
    idx = np.take_along_axis(order, np.minimum(ranks, r - 1), axis=1)
    return np.where(mask, idx, 0), mask


def camera_arrays(cameras: list[Camera]) -> tuple[np.ndarray, np.ndarray]:
    """Centres [M, 3] and unit viewing directions [M, 3] of `cameras`."""
    return (np.array([c.center for c in cameras]).reshape(-1, 3),
            np.array([c.forward for c in cameras]).reshape(-1, 3))


def scene_scale(store: FrameStore, configured: float) -> float:
    """`configured` if positive, else the dataset's positive radius ``pos_dist``."""
    if configured > 0:
        return float(configured)
    try:
        return Thresholds.from_meta(store.meta).pos_dist
    except KeyError:
        raise UgnaError(f"{store.root}: the dataset has no pos_dist in its meta; set the UE's "
                        "scene_scale explicitly") from None


def median_point_depth(points: np.ndarray, cameras: list[Camera]) -> float | None:
    """Median camera-z depth of `points` [P, 3] over every camera that sees them (in front and
    inside the image); None when no camera sees any point."""
    depths = []
    for cam in cameras:
        uv, z = cam.project(points)
        seen = (z > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= cam.width - 0.5) \
            & (uv[:, 1] >= -0.5) & (uv[:, 1] <= cam.height - 0.5)
        depths.append(z[seen])
    depths = np.concatenate(depths) if depths else np.zeros(0)
    return float(np.median(depths)) if depths.size else None


def plane_depth(store: FrameStore, frames: list[Frame], configured: float, fallback: float,
                scale: float, seed: int = 0) -> tuple[float, str]:
    """The warp's plane depth and where it came from (see `UEConfig.plane_depth`)."""
    if configured > 0:
        return float(configured), "configured"
    path = Path(store.root) / POINTS_FILE
    if path.is_file():
        with np.load(path) as data:
            xyz = np.asarray(data["xyz"], np.float64).reshape(-1, 3)
        if len(xyz) > MAX_DEPTH_POINTS:
            pick = np.random.default_rng(seed).choice(len(xyz), MAX_DEPTH_POINTS, replace=False)
            xyz = xyz[np.sort(pick)]
        depth = median_point_depth(xyz, [f.camera for f in frames])
        if depth is not None and depth > 0:
            return depth, f"median depth of {POINTS_FILE}"
    return fallback * scale, f"fallback: {fallback:g} x scene scale"


class ReferenceBank:
    """The real frames references are chosen from: poses, scenes, K at the feature-map size and,
    once computed, their encoder feature maps (one per frame, reused by every candidate)."""

    def __init__(self, names: list[str], scenes: list[str], c2w: np.ndarray, k_feat: np.ndarray,
                 features=None):
        self.names = list(names)
        self.scenes = np.asarray(scenes, dtype=object)
        self.c2w = np.asarray(c2w, np.float64).reshape(-1, 4, 4)  # [R, 4, 4]
        self.k_feat = np.asarray(k_feat, np.float64).reshape(-1, 3, 3)  # [R, 3, 3]
        self.centres = self.c2w[:, :3, 3]
        self.forwards = self.c2w[:, :3, 2]
        self.features = features  # Tensor [R, C, h, w] or None
        self._members = {s: np.flatnonzero(self.scenes == s) for s in dict.fromkeys(scenes)}

    @classmethod
    def from_frames(cls, frames: list[Frame], feature_hw: tuple[int, int]) -> "ReferenceBank":
        from ugna.ue.geometry import feature_intrinsics

        cams = [f.camera for f in frames]
        return cls([f.name for f in frames], [f.scene for f in frames],
                   np.stack([c.c2w for c in cams]), feature_intrinsics(cams, feature_hw))

    def __len__(self) -> int:
        return len(self.names)

    @property
    def scene_names(self) -> list[str]:
        return list(self._members)

    def members(self, scene: str) -> np.ndarray:
        """Bank indices of `scene`'s frames (int64 [R_s]); UgnaError for an unknown scene."""
        if scene not in self._members:
            raise UgnaError(f"the UE network has no reference frames in scene {scene!r}; its "
                            f"scenes: {', '.join(self.scene_names)}")
        return self._members[scene]

    def select(self, centres: np.ndarray, forwards: np.ndarray, scenes: list[str], n: int,
               rotation_weight: float, scale: float, exclude: np.ndarray | None = None,
               skip: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """References of M poses (centres, forwards [M, 3]; a scene each): the `n` nearest bank
        frames of the pose's scene, nearest first (`nearest_references` for `exclude` / `skip`,
        given here as bank indices / ranks). Returns bank indices [M, n] and mask [M, n]."""
        m = len(centres)
        idx, mask = np.zeros((m, n), np.int64), np.zeros((m, n), bool)
        scenes = np.asarray(scenes, dtype=object)
        for scene in dict.fromkeys(scenes.tolist()):
            rows = np.flatnonzero(scenes == scene)
            members = self.members(scene)
            dist = pose_distance(centres[rows], forwards[rows], self.centres[members],
                                 self.forwards[members], rotation_weight, scale)
            local_ex = None
            if exclude is not None:
                pos = {int(g): i for i, g in enumerate(members)}
                local_ex = np.array([pos.get(int(e), -1) for e in exclude[rows]], np.int64)
            local, ok = nearest_references(dist, n, local_ex, None if skip is None else skip[rows])
            idx[rows], mask[rows] = members[local], ok
        return idx, mask
