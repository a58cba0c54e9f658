"""Candidate poses around a training frame (paper section III-C), inside the scene's valid region.

The paper samples M poses "near the failure pose"; the released code draws world-axis offsets
with a fixed seed every call and clamps them to a box pooled over scenes. Here offsets and
angles are drawn in the failing camera's own axes (`ugna.cameras.perturb_pose`), scaled by the
dataset's positive radius (`CandidateConfig`), from the run's seeded generator (fresh draws
every epoch, exact on resume), and a candidate is kept only if its centre lies within
``max_from_train x pos_dist`` of a real training camera of the same scene — the region the
renderer was fitted on. A draw outside it is redrawn (up to `MAX_TRIES` times); after that the
offsets of the last draw are halved until it is inside (at zero offset the candidate sits at
the failing camera itself, which is a training camera, so this ends).
"""
from __future__ import annotations

import numpy as np

from ugna.cameras import perturb_pose
from ugna.synthesis.config import CandidateConfig

MAX_TRIES = 50


def draw_offsets(cfg: CandidateConfig, pos_dist: float, n: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n offsets [n, 3] (camera axes, world units) and angles [n, 3] (pitch, yaw, roll, deg)."""
    half = np.array([cfg.lateral, cfg.vertical, cfg.forward]) * pos_dist
    angles = np.array([cfg.pitch_deg, cfg.yaw_deg, cfg.roll_deg])
    return rng.uniform(-half, half, size=(n, 3)), rng.uniform(-angles, angles, size=(n, 3))


def sample_candidates(c2w: np.ndarray, n: int, cfg: CandidateConfig, pos_dist: float,
                      train_centres: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
    """n candidate camera-to-world poses around `c2w`; centres within the valid region around
    `train_centres` [C, 3] (the real training cameras of the scene)."""
    radius = cfg.max_from_train * pos_dist
    out = []
    for _ in range(n):
        for _try in range(MAX_TRIES):
            offset, ang = draw_offsets(cfg, pos_dist, 1, rng)
            pose = perturb_pose(c2w, offset[0], *ang[0])
            if _inside(pose, train_centres, radius):
                break
        else:
            pose = _pulled_inside(c2w, offset[0], ang[0], train_centres, radius)
        out.append(pose)
    return out


def _pulled_inside(c2w, offset, ang, centres, radius) -> np.ndarray:
    """The draw with its offset halved until its centre is inside (zero offset at the end)."""
    for k in range(1, 40):
        pose = perturb_pose(c2w, offset * 0.5 ** k, *ang)
        if _inside(pose, centres, radius):
            return pose
    return perturb_pose(c2w, np.zeros(3), *ang)


def _inside(pose: np.ndarray, centres: np.ndarray, radius: float) -> bool:
    return bool(np.min(np.linalg.norm(centres - pose[:3, 3], axis=1)) <= radius + 1e-9)
