"""Camera trajectories of the capture sessions, in each street's frame.

Single-viewpoint training (the limitation the paper targets): ``forward`` sessions drive the
forward lane (right of the axis, ``y = -lane_offset``) looking along +x with small jitter.
Tests add what training never shows: ``shifted`` queries cycle through *reversed* (reverse
lane, yaw 180), *yawed* (+-30..60 deg) and *offset* (moved 2..3.5 m towards the street centre);
``aligned`` queries look forward like training. The ``omni`` test database looks in every
direction of `test_db_yaws_deg` at each station, so every test query has a positive.

Every view carries a `kind` (forward | yawed | reversed | offset) that ends its frame name.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ugna.cameras import Camera, intrinsics_matrix, look_at
from ugna.data.synth.config import WorldConfig

KINDS = ("forward", "yawed", "reversed", "offset")
SHIFT_CYCLE = ("reversed", "yawed", "offset")


@dataclass(frozen=True)
class View:
    """A camera in the street frame: position (m), yaw from +x and pitch (degrees), kind."""

    x: float
    y: float
    yaw: float
    pitch: float
    kind: str


def stations(cfg: WorldConfig, spacing: float) -> np.ndarray:
    """Evenly spaced positions along the street, `street_margin` from both ends, [N]."""
    lo, hi = cfg.street_margin, cfg.street_length - cfg.street_margin
    n = int(np.floor((hi - lo) / spacing + 1e-9)) + 1
    return lo + (hi - lo - (n - 1) * spacing) / 2 + spacing * np.arange(n)


def session_views(cfg: WorldConfig, trajectory: str, rng: np.random.Generator) -> list[View]:
    """The views of one session in one scene (deterministic in `rng`)."""
    if trajectory == "omni":
        return _omni(cfg, rng)
    xs = stations(cfg, cfg.frame_spacing) + rng.uniform(-0.5, 0.5) * cfg.frame_spacing  # session phase
    make = _shifted if trajectory == "shifted" else _forward
    return [make(cfg, rng, float(x), i) for i, x in enumerate(xs)]


def _jitter(cfg: WorldConfig, rng) -> tuple[float, float, float, float]:
    return (rng.normal(0, cfg.along_jitter), rng.normal(0, cfg.lateral_jitter),
            rng.normal(0, cfg.yaw_jitter_deg), rng.normal(0, cfg.pitch_jitter_deg))


def _clip_y(cfg: WorldConfig, y: float) -> float:
    return float(np.clip(y, -cfg.camera_band, cfg.camera_band))


def _forward(cfg: WorldConfig, rng, x: float, i: int) -> View:
    dx, dy, dyaw, dp = _jitter(cfg, rng)
    return View(x + dx, _clip_y(cfg, -cfg.lane_offset + dy), dyaw, dp, "forward")


def _shifted(cfg: WorldConfig, rng, x: float, i: int) -> View:
    dx, dy, dyaw, dp = _jitter(cfg, rng)
    kind = SHIFT_CYCLE[i % len(SHIFT_CYCLE)]
    if kind == "reversed":
        return View(x + dx, _clip_y(cfg, cfg.lane_offset + dy), 180.0 + dyaw, dp, kind)
    if kind == "yawed":
        yaw = rng.choice([-1.0, 1.0]) * rng.uniform(*cfg.test_yaw_range_deg)
        return View(x + dx, _clip_y(cfg, -cfg.lane_offset + dy), float(yaw), dp, kind)
    shift = rng.uniform(*cfg.test_offset_range)
    return View(x + dx, _clip_y(cfg, -cfg.lane_offset + shift), dyaw, dp, kind)


def _omni(cfg: WorldConfig, rng) -> list[View]:
    views = []
    for x in stations(cfg, cfg.test_db_spacing):
        for yaw in cfg.test_db_yaws_deg:
            dx, dy, dyaw, dp = _jitter(cfg, rng)
            reverse = abs(((yaw + 180.0) % 360.0) - 180.0) > 90.0
            lane = cfg.lane_offset if reverse else -cfg.lane_offset
            kind = "reversed" if reverse else ("forward" if abs(yaw) < 1e-6 else "yawed")
            views.append(View(float(x) + dx, _clip_y(cfg, lane + dy), yaw + dyaw / 2, dp / 2, kind))
    return views


def intrinsics(cfg: WorldConfig) -> np.ndarray:
    """K [3, 3] at the dataset resolution: square pixels, centred principal point (OpenCV)."""
    f = (cfg.width / 2) / np.tan(np.radians(cfg.hfov_deg) / 2)
    return intrinsics_matrix(f, f, (cfg.width - 1) / 2, (cfg.height - 1) / 2)


def view_camera(cfg: WorldConfig, view: View, transform: np.ndarray) -> Camera:
    """The world `Camera` of a street-frame `view` (scene placed by `transform` [4, 4])."""
    yaw, pitch = np.radians(view.yaw), np.radians(view.pitch)
    eye = np.array([view.x, view.y, cfg.camera_height])
    ahead = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
    c2w = transform @ look_at(eye, eye + ahead, up=(0.0, 0.0, 1.0))
    return Camera(c2w, intrinsics(cfg), cfg.width, cfg.height)
