"""Session appearance: sun, ambient light, sky, exposure and white balance.

Lighting is applied in the GL scene (a directional sun and an ambient term, no shadows); the
sky and the camera response are a post-process on the rendered uint8 image, in this order:
sky gradient composited where depth == 0 (nothing hit), then exposure x white balance applied
in linear light through per-channel lookup tables (exact and deterministic).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ugna.data.synth.config import WorldConfig
from ugna.data.synth.textures import hsv


@dataclass(frozen=True)
class Appearance:
    """One capture condition. Colours are sRGB in [0, 1]; `sun_direction` points to the sun."""

    sun_direction: tuple[float, float, float]
    sun_color: tuple[float, float, float]
    sun_intensity: float
    ambient: tuple[float, float, float]
    sky_zenith: tuple[float, float, float]
    sky_horizon: tuple[float, float, float]
    exposure: float
    white_balance: tuple[float, float, float]

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "Appearance":
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})


NEUTRAL = Appearance(sun_direction=tuple(np.array([0.42, 0.3, 0.86]) / np.linalg.norm([0.42, 0.3, 0.86])),
                     sun_color=(1.0, 0.97, 0.92), sun_intensity=4.0, ambient=(0.42, 0.43, 0.45),
                     sky_zenith=(0.38, 0.56, 0.85), sky_horizon=(0.78, 0.85, 0.93),
                     exposure=1.0, white_balance=(1.0, 1.0, 1.0))
"""Static appearance of `World.render(..., session=None)`: mid-day sun, no transients."""


def random_appearance(rng: np.random.Generator, cfg: WorldConfig) -> Appearance:
    """A random but plausible condition: sunny at some time of day, or overcast."""
    elev = np.radians(rng.uniform(*cfg.sun_elevation_range_deg))
    azim = rng.uniform(0.0, 2 * np.pi)
    sun = (np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev))
    warm = float(np.clip(1.0 - (np.degrees(elev) - 10.0) / 45.0, 0.0, 1.0))  # low sun = warm
    sun_color = np.array([1.0, 0.97 - 0.2 * warm, 0.92 - 0.38 * warm])
    overcast = rng.random() < 0.25
    intensity = rng.uniform(*cfg.sun_intensity_range) * (0.3 if overcast else 1.0)
    amb = rng.uniform(*cfg.ambient_range) * (1.5 if overcast else 1.0)
    ambient = amb * np.array([0.95, 0.98, 1.05]) if not overcast else np.full(3, amb)
    if overcast:
        grey = rng.uniform(0.55, 0.8)
        zenith, horizon = np.full(3, grey * 0.9), np.full(3, min(1.0, grey * 1.1))
    else:
        zenith = hsv(rng.uniform(0.55, 0.62), rng.uniform(0.35, 0.7), rng.uniform(0.6, 0.92))
        horizon = 0.55 * zenith + 0.45 * np.array([1.0, 0.9 - 0.1 * warm, 0.85 - 0.3 * warm])
    j = cfg.white_balance_jitter
    wb = 1.0 + rng.uniform(-j, j, 3)
    return Appearance(tuple(map(float, sun)), tuple(map(float, sun_color)), float(intensity),
                      tuple(map(float, ambient)), tuple(map(float, zenith)), tuple(map(float, horizon)),
                      float(rng.uniform(*cfg.exposure_range)), tuple(map(float, wb / wb[1])))


def camera_lut(app: Appearance) -> np.ndarray:
    """Per-channel lookup tables [3, 256] uint8: exposure x white balance in linear light."""
    v = (np.arange(256) / 255.0) ** 2.2  # pyrender writes pow(linear, 1/2.2)
    gains = app.exposure * np.asarray(app.white_balance)[:, None]
    return np.rint(np.clip(v[None] * gains, 0.0, 1.0) ** (1 / 2.2) * 255).astype(np.uint8)


def sky_colours(app: Appearance, up: np.ndarray) -> np.ndarray:
    """Sky colour from the world-up component of unit rays, up [N] -> uint8 [N, 3]."""
    t = np.clip(up / 0.6, 0.0, 1.0) ** 0.8  # 0 at the horizon, 1 high up
    zen, hor = np.asarray(app.sky_zenith), np.asarray(app.sky_horizon)
    return np.rint((hor + (zen - hor) * t[:, None]) * 255).astype(np.uint8)


def postprocess(rgb: np.ndarray, depth: np.ndarray, rays_cam: np.ndarray, R: np.ndarray,
                app: Appearance, lut: np.ndarray) -> np.ndarray:
    """The camera's uint8 image from a GL render.

    rgb uint8 [H, W, 3]; depth [H, W] (0 = nothing hit: sky); rays_cam [H, W, 3] unit pixel rays
    in camera axes; R [3, 3] camera-to-world rotation; lut [3, 256] from `camera_lut`.
    """
    out = np.array(rgb)
    sky = depth <= 0
    if sky.any():
        out[sky] = sky_colours(app, rays_cam[sky] @ R[2])  # world z of each sky ray
    for c in range(3):
        np.take(lut[c], out[..., c], out=out[..., c])
    return out
