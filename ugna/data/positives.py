"""Ground-truth place matches: which database frames are positives / negatives of a query.

A database frame is a **positive** of a query when both are in the same scene, their camera
centres are within `pos_dist` (inclusive, world units) and, when `pos_angle` is set, their
viewing directions differ by at most `pos_angle` degrees. It is a **negative** when it is
farther than `neg_dist` (or in another scene). Frames in between are neither.

A `PairRule` removes database frames a query must not be matched with (in training only; the
evaluation splits use the plain geometry): views *at the query's own pose* (a render of the
query's own camera is a copy of it, not a place match) and, with ``cross_session``, frames of
the query's own session within ``neg_dist`` (same lighting and transients: easier than the
cross-session pairs of real data). Excluded frames are neither positives nor negatives.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ugna.cameras import viewing_angle_deg
from ugna.data.frame import Frame


METRES = "m"
CAPTURE_UNITS = "capture units"
METRIC_FORMATS = ("synth", "cambridge")
"""Store formats whose poses are in metres (a store written before ``units`` was recorded)."""


@dataclass(frozen=True)
class Thresholds:
    pos_dist: float
    neg_dist: float
    pos_angle: float | None = None
    units: str = METRES
    """What the distances are measured in: metres (`METRES`: the embedded world, Cambridge) or
    the capture's own arbitrary units (`CAPTURE_UNITS`: SfM / NeRF reconstructions)."""

    @classmethod
    def from_meta(cls, meta: dict) -> "Thresholds":
        if meta.get("pos_dist") is None:
            raise KeyError("dataset has no pos_dist threshold in its meta")
        return cls(float(meta["pos_dist"]), float(meta.get("neg_dist") or 2.5 * meta["pos_dist"]),
                   None if meta.get("pos_angle") is None else float(meta["pos_angle"]),
                   meta_units(meta))

    def describe(self) -> str:
        ang = "any direction" if self.pos_angle is None else f"<= {self.pos_angle:g} deg"
        u = self.units
        return f"positive: <= {self.pos_dist:g} {u} and {ang}; negative: > {self.neg_dist:g} {u}"



def meta_units(meta: dict) -> str:
    """The distance unit of a store's manifest: its ``units``, else metres for the metric
    formats and capture units for the rest."""
    return meta.get("units") or (METRES if meta.get("format") in METRIC_FORMATS else CAPTURE_UNITS)


OWN_POSE_TOL = 1e-6
"""A database frame is at a query's own pose when its camera centre is within
``OWN_POSE_TOL x pos_dist`` and its viewing direction within 1e-3 degrees."""


@dataclass(frozen=True)
class PairRule:
    """Which database frames within ``neg_dist`` a query may not be paired with (training)."""

    exclude_own_pose: bool = False
    """Drop views at the query's own pose (renders of its own camera)."""
    cross_session: bool = False
    """Drop frames of the query's own session (same appearance) within ``neg_dist``."""

    @property
    def active(self) -> bool:
        return self.exclude_own_pose or self.cross_session


def _arrays(frames: list[Frame]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    centres = np.array([f.camera.center for f in frames]).reshape(-1, 3)
    forwards = np.array([f.camera.forward for f in frames]).reshape(-1, 3)
    scenes = np.array([f.scene for f in frames])
    return centres, forwards, scenes


def positives(queries: list[Frame], database: list[Frame], th: Thresholds,
              rule: PairRule = PairRule()) -> list[np.ndarray]:
    """For each query, sorted indices into `database` of its positives (less `rule`'s
    exclusions)."""
    if not rule.active:
        return _within(queries, database, th.pos_dist, th.pos_angle)
    return training_pairs(queries, database, th, rule)[0]


def training_pairs(queries: list[Frame], database: list[Frame], th: Thresholds,
                   rule: PairRule) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """(positives less `rule`'s exclusions, non-negatives, excluded) for each query, each
    radius searched once (what mining and failure detection need together)."""
    pos = _within(queries, database, th.pos_dist, th.pos_angle)
    near = non_negatives(queries, database, th)
    excl = excluded(queries, database, th, rule, near)
    if rule.active:
        pos = [np.setdiff1d(p, x, assume_unique=True) for p, x in zip(pos, excl)]
    return pos, near, excl


def excluded(queries: list[Frame], database: list[Frame], th: Thresholds,
             rule: PairRule, near: list[np.ndarray] | None = None) -> list[np.ndarray]:
    """For each query, sorted indices of the database frames `rule` forbids pairing it with
    (all within ``neg_dist``: own-pose views, and own-session frames with ``cross_session``;
    `near`: the queries' `non_negatives`, when already known)."""
    if not rule.active:
        return [np.zeros(0, dtype=np.int64) for _ in queries]
    near = non_negatives(queries, database, th) if near is None else near
    if not database:
        return near
    dc, df, _ = _arrays(database)
    sessions = np.array([f.session for f in database])
    out = []
    for q, idx in zip(queries, near):
        drop = np.zeros(len(idx), bool)
        if rule.exclude_own_pose and idx.size:
            close = np.linalg.norm(dc[idx] - q.camera.center, axis=1) <= OWN_POSE_TOL * th.pos_dist
            drop |= close & (viewing_angle_deg(q.camera.forward, df[idx]) <= 1e-3)
        if rule.cross_session and idx.size:
            drop |= sessions[idx] == q.session
        out.append(idx[drop])
    return out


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
