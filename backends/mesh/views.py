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


def load_views(frames, store, max_size: int) -> list[View]:
    """The frames' images from `store`, resized to `max_size` with matching intrinsics."""
    return [resize_view(f.camera, store.image(f), max_size) for f in frames]


def visible_depths(camera: Camera, points: np.ndarray) -> np.ndarray:
    """Camera z of the sparse `points` [N, 3] that project inside the image, [M]."""
    uv, z = camera.project(points)
    inside = ((z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width)
              & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height))
    return z[inside]


def depth_ranges(cameras: list[Camera], points: np.ndarray, margin: float = 0.25
                 ) -> np.ndarray:
    """Per camera (near, far, median) depth from the sparse points it sees, [N, 3].

    Views that see fewer than `MIN_RANGE_POINTS` points take the range of all views.
    """
    out = np.full((len(cameras), 3), np.nan)
    for i, cam in enumerate(cameras):
        z = visible_depths(cam, points)
        if len(z) >= MIN_RANGE_POINTS:
            lo, med, hi = np.percentile(z, [2, 50, 98])
            out[i] = lo * (1 - margin), hi * (1 + margin), med
    if np.all(np.isnan(out[:, 0])):
        raise ValueError("no view sees enough sparse points to bound its depth")
    fallback = np.nanmin(out[:, 0]), np.nanmax(out[:, 1]), np.nanmedian(out[:, 2])
    out[np.isnan(out[:, 0])] = fallback
    return out


def source_scores(cameras: list[Camera], ref: int, median_depth: float, ideal_deg: float,
                  max_view_deg: float) -> np.ndarray:
    """How good each camera is as a stereo partner of `ref`, [N] (0 = unusable).

    Scores the triangulation angle at the reference's median-depth point against `ideal_deg`
    (Gaussian, wider above the ideal) and rejects views turned more than `max_view_deg` away.
    """
    r = cameras[ref]
    target = r.center + median_depth * r.forward  # [3]
    centres = np.stack([c.center for c in cameras])  # [N, 3]
    forwards = np.stack([c.forward for c in cameras])  # [N, 3]
    rays_s = target - centres
    rays_s /= np.linalg.norm(rays_s, axis=1, keepdims=True)
    tri = np.degrees(np.arccos(np.clip(rays_s @ r.forward, -1, 1)))  # [N]
    view = np.degrees(np.arccos(np.clip(forwards @ r.forward, -1, 1)))  # [N]
    sigma = np.where(tri < ideal_deg, ideal_deg / 2, ideal_deg * 1.5)
    score = np.exp(-0.5 * ((tri - ideal_deg) / sigma) ** 2)
    score[(tri < 0.25) | (view > max_view_deg)] = 0.0
    score[ref] = 0.0
    return score


def select_sources(cameras: list[Camera], ref: int, median_depth: float, count: int,
                   ideal_deg: float, max_view_deg: float) -> list[int]:
    """Indices of up to `count` best stereo partners of `ref`, best first."""
    score = source_scores(cameras, ref, median_depth, ideal_deg, max_view_deg)
    order = np.argsort(-score, kind="stable")
    return [int(i) for i in order[:count] if score[i] > 0]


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
