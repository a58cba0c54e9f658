"""Training views at a working resolution, their depth ranges, and source-view selection."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ugna.cameras import Camera

MIN_RANGE_POINTS = 12
"""Sparse points a view must see to get its own depth range (else the global range is used)."""


@dataclass(frozen=True)
class View:
    """One training frame resized to the working resolution."""

    camera: Camera  # intrinsics at rgb's size
    rgb: np.ndarray  # [H, W, 3] uint8


def fit_size(width: int, height: int, max_size: int) -> tuple[int, int]:
    """(w, h) scaled so that the longest side is at most `max_size` (never upscaled)."""
    s = min(1.0, max_size / max(width, height))
    return max(1, round(width * s)), max(1, round(height * s))


def resize_view(camera: Camera, rgb: np.ndarray, max_size: int) -> View:
    import cv2

    w, h = fit_size(camera.width, camera.height, max_size)
    if (w, h) == (camera.width, camera.height):
        return View(camera, rgb)
    small = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
    return View(camera.scaled(w, h), small)


def visible_depths(camera: Camera, points: np.ndarray) -> np.ndarray:
    """Camera z of the sparse `points` [N, 3] that project inside the image, [M]."""
    return camera.project(points[in_view(camera, points)])[1]


def depth_ranges(cameras: list[Camera], points: np.ndarray, near_margin: float = 0.5,
                 far_margin: float = 0.25) -> np.ndarray:
    """Per camera (near, far, median) depth from the sparse points it sees, [N, 3].

    near = 2nd percentile x (1 - near_margin) (low-texture ground is closer than the features),
    far = 98th percentile x (1 + far_margin).
    Views that see fewer than `MIN_RANGE_POINTS` points take the range of all views.
    """
    out = np.full((len(cameras), 3), np.nan)
    for i, cam in enumerate(cameras):
        z = visible_depths(cam, points)
        if len(z) >= MIN_RANGE_POINTS:
            lo, med, hi = np.percentile(z, [2, 50, 98])
            out[i] = lo * (1 - near_margin), hi * (1 + far_margin), med
    if np.all(np.isnan(out[:, 0])):
        raise ValueError("no view sees enough sparse points to bound its depth")
    fallback = np.nanmin(out[:, 0]), np.nanmax(out[:, 1]), np.nanmedian(out[:, 2])
    out[np.isnan(out[:, 0])] = fallback
    return out


def in_view(camera: Camera, points: np.ndarray) -> np.ndarray:
    """Whether each world point [N, 3] projects inside the image in front of the camera, [N]."""
    uv, z = camera.project(points)
    return ((z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width)
            & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height))


def angle_weight(angle_deg: np.ndarray, ideal_deg: float) -> np.ndarray:
    """Gaussian preference for triangulation angles around `ideal_deg` (wider above), [...]."""
    sigma = np.where(angle_deg < ideal_deg, ideal_deg / 2, ideal_deg * 1.5)
    w = np.exp(-0.5 * ((angle_deg - ideal_deg) / sigma) ** 2)
    return np.where(angle_deg >= 0.25, w, 0.0)


def depth_balance(depths: np.ndarray, bins: int = 8) -> np.ndarray:
    """Point weights [M] that give every log-depth bin the same total (sum 1).

    Sparse points crowd on distant, well-textured surfaces; balancing lets near content pick
    its own stereo partners too.
    """
    logz = np.log(np.maximum(depths, 1e-9))
    edges = np.linspace(logz.min(), logz.max() + 1e-9, bins + 1)
    idx = np.clip(np.digitize(logz, edges) - 1, 0, bins - 1)
    counts = np.bincount(idx, minlength=bins)
    w = 1.0 / counts[idx]
    return w / w.sum()


def partner_weights(cameras: list[Camera], ref: int, points: np.ndarray, ideal_deg: float,
                    max_view_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(W [N, M], point weights [M]) over the sparse points `ref` sees.

    W[j, m] = (camera j sees point m) x a Gaussian of their triangulation angle around
    `ideal_deg`; 0 for `ref` itself and for cameras turned more than `max_view_deg` away.
    """
    r = cameras[ref]
    pts = points[in_view(r, points)]
    W = np.zeros((len(cameras), len(pts)))
    if len(pts) == 0:
        return W, np.zeros(0)
    ray_r = pts - r.center
    depth = np.linalg.norm(ray_r, axis=1)
    ray_r /= depth[:, None]
    for j, c in enumerate(cameras):
        if j == ref or np.degrees(np.arccos(np.clip(c.forward @ r.forward, -1, 1))) > max_view_deg:
            continue
        ray_s = pts - c.center
        ray_s /= np.linalg.norm(ray_s, axis=1, keepdims=True)
        tri = np.degrees(np.arccos(np.clip(np.sum(ray_s * ray_r, 1), -1, 1)))
        W[j] = in_view(c, pts) * angle_weight(tri, ideal_deg)
    return W, depth_balance(depth)


def source_scores(cameras: list[Camera], ref: int, points: np.ndarray, ideal_deg: float,
                  max_view_deg: float) -> np.ndarray:
    """How good each camera is as a stereo partner of `ref` on its own, [N] (0 = unusable)."""
    W, pw = partner_weights(cameras, ref, points, ideal_deg, max_view_deg)
    return W @ pw if len(pw) else np.zeros(len(cameras))


def select_sources(cameras: list[Camera], ref: int, points: np.ndarray, count: int,
                   ideal_deg: float, max_view_deg: float) -> list[int]:
    """Up to `count` stereo partners of `ref`, chosen greedily to cover its sparse points.

    Each pick maximises the gain in (depth-balanced) best-partner weight over the points, so
    that near and far content each get partners with a good triangulation angle.
    """
    W, pw = partner_weights(cameras, ref, points, ideal_deg, max_view_deg)
    chosen: list[int] = []
    best = np.zeros(W.shape[1])
    for _ in range(min(count, len(cameras) - 1)):
        gain = (np.maximum(W, best) - best) @ pw
        gain[chosen] = -1.0
        j = int(np.argmax(gain))
        if gain[j] <= 1e-9:
            break
        chosen.append(j)
        best = np.maximum(best, W[j])
    return chosen


def pose_neighbours(cameras: list[Camera], count: int) -> list[tuple[int, int]]:
    """Unordered pairs (i < j) linking each camera to its `count` nearest by centre distance,

    among cameras facing within 90 degrees (for matching when exhaustive is too many)."""
    centres = np.stack([c.center for c in cameras])  # [N, 3]
    forwards = np.stack([c.forward for c in cameras])  # [N, 3]
    dist = np.linalg.norm(centres[:, None] - centres[None], axis=-1)  # [N, N]
    dist[forwards @ forwards.T < 0] = np.inf
    np.fill_diagonal(dist, np.inf)
    pairs = set()
    for i in range(len(cameras)):
        for j in np.argsort(dist[i], kind="stable")[:count]:
            if np.isfinite(dist[i, j]):
                pairs.add((min(i, int(j)), max(i, int(j))))
    return sorted(pairs)
