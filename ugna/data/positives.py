"""Ground-truth place matches: which database frames are positives / negatives of a query.

A database frame is a **positive** of a query when both are in the same scene, their camera
centres are within `pos_dist` (inclusive, world units) and, when `pos_angle` is set, their
viewing directions differ by at most `pos_angle` degrees. It is a **negative** when it is
farther than `neg_dist` (or in another scene). Frames in between are neither.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ugna.cameras import viewing_angle_deg
from ugna.data.frame import Frame


@dataclass(frozen=True)
class Thresholds:
    pos_dist: float
    neg_dist: float
    pos_angle: float | None = None

    @classmethod
    def from_meta(cls, meta: dict) -> "Thresholds":
        if meta.get("pos_dist") is None:
            raise KeyError("dataset has no pos_dist threshold in its meta")
        return cls(float(meta["pos_dist"]), float(meta.get("neg_dist") or 2.5 * meta["pos_dist"]),
                   None if meta.get("pos_angle") is None else float(meta["pos_angle"]))

    def describe(self) -> str:
        ang = "any direction" if self.pos_angle is None else f"<= {self.pos_angle:g} deg"
        return f"positive: <= {self.pos_dist:g} m and {ang}; negative: > {self.neg_dist:g} m"


def _arrays(frames: list[Frame]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    centres = np.array([f.camera.center for f in frames]).reshape(-1, 3)
    forwards = np.array([f.camera.forward for f in frames]).reshape(-1, 3)
    scenes = np.array([f.scene for f in frames])
    return centres, forwards, scenes


def positives(queries: list[Frame], database: list[Frame], th: Thresholds) -> list[np.ndarray]:
    """For each query, sorted indices into `database` of its positives."""
    return _within(queries, database, th.pos_dist, th.pos_angle)


def non_negatives(queries: list[Frame], database: list[Frame], th: Thresholds) -> list[np.ndarray]:
    """For each query, indices of database frames that are *not* negatives (within neg_dist)."""
    return _within(queries, database, th.neg_dist, None)


def _within(queries, database, radius: float, max_angle: float | None) -> list[np.ndarray]:
    if not database:
        return [np.zeros(0, dtype=np.int64) for _ in queries]
    qc, qf, qs = _arrays(queries)
    dc, df, ds = _arrays(database)
    hits = cKDTree(dc).query_ball_point(qc, r=radius) if len(qc) else []
    out = []
    for i, idx in enumerate(hits):
        idx = np.asarray(sorted(idx), dtype=np.int64)
        idx = idx[ds[idx] == qs[i]] if idx.size else idx
        if max_angle is not None and idx.size:
            idx = idx[viewing_angle_deg(qf[i], df[idx]) <= max_angle]
        out.append(idx)
    return out
