"""`SceneFrame`: the normalised coordinates one NeRF works in, and its near/far.

Normalisation (as DFNet: centred on the average camera, scaled into a small box): world
points map to ``(x - centre) * scale``; rotations are unchanged. The unit of length is the
scene's typical viewing depth, ``sqrt(near * far)`` (the middle of the near-far range in
inverse depth), so the positional encoding's frequencies resolve what the cameras see at the
same level of detail in every scene, and one sample interval needs a density of order one to
become opaque. The *content box* (unit coordinates; the occupancy grid covers it) bounds the
region the geometry can occupy.

Where near/far and the content box come from, in order (`SceneFrame.source` says which):

1. ``config``: `NerfConfig.near` / `far` in world units, when both are set;
2. ``points``: the store's sparse points (``sparse_points.npz``, COLMAP imports): near/far from
   the 1st/99th percentile depth of the points each training camera sees (x0.8 / x1.2), the
   content box from the points' 1st-99th percentiles and the camera centres;
3. ``bounds``: the store meta's per-frame ``bounds`` (LLFF imports): near = 0.9 x the smallest
   near, far = 1.1 x the largest far, the content box from the view frusta up to far;
4. ``cameras``: otherwise, near/far = `near_rel` / `far_rel` x the radius of the camera
   positions around their mean, the content box from the view frusta up to far.

Config near/far given alone override only that bound. Numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ugna.cameras import Camera
from ugna.errors import UgnaError



@dataclass
class SceneFrame:
    """One scene's normalisation: world -> unit coordinates, stated near/far (unit coordinates)."""

    centre: np.ndarray  # [3] world
    scale: float  # unit length per world unit
    near: float  # unit coordinates
    far: float  # unit coordinates
    box_min: np.ndarray  # [3] unit coordinates, content box
    box_max: np.ndarray  # [3]
    source: str  # config | points | bounds | cameras

    def to_unit(self, points: np.ndarray) -> np.ndarray:
        """World points [..., 3] -> unit coordinates [..., 3]."""
        return (np.asarray(points, np.float64) - self.centre) * self.scale

    def to_dict(self) -> dict:
        return {"centre": self.centre.tolist(), "scale": self.scale, "near": self.near,
                "far": self.far, "box_min": self.box_min.tolist(),
                "box_max": self.box_max.tolist(), "source": self.source}

    @classmethod
    def from_dict(cls, d: dict) -> "SceneFrame":
        return cls(np.asarray(d["centre"], np.float64), float(d["scale"]), float(d["near"]),
                   float(d["far"]), np.asarray(d["box_min"], np.float64),
                   np.asarray(d["box_max"], np.float64), str(d["source"]))


def scene_frame(cameras: Sequence[Camera], cfg, points: np.ndarray | None = None,
                bounds: Sequence[tuple[float, float]] | None = None) -> SceneFrame:
    """Normalisation of the scene seen by `cameras` (see the module docstring for the rules).

    `points`: world points [N, 3] or None; `bounds`: (near, far) per camera in world units or
    None. `cfg` supplies near/far overrides and the camera-radius fallback.
    """
    centres = np.stack([c.center for c in cameras])  # [C, 3]
    centre = centres.mean(axis=0)
    if points is not None:
        points = points[_seen_by_any(cameras, points)]
    near, far, source = _bounds(cameras, centres, centre, cfg, points, bounds)
    if source == "points":
        lo, hi = np.percentile(points, [1, 99], axis=0)
        content = np.concatenate([centres, np.stack([lo, hi])])
    else:
        content = np.concatenate([centres, _frustum_corners(cameras, far)])
    scale = float(1.0 / np.sqrt(near * far))  # a Python float, as `from_dict` gives
    lo, hi = (content.min(axis=0) - centre) * scale, (content.max(axis=0) - centre) * scale
    pad = 0.02 * float((hi - lo).max())
    return SceneFrame(centre, scale, float(near * scale), float(far * scale), lo - pad, hi + pad,
                      source)


def _bounds(cameras, centres, centre, cfg, points, bounds) -> tuple[float, float, str]:
    """(near, far, source) in world units."""
    if cfg.near > 0 and cfg.far > 0:
        return cfg.near, cfg.far, "config"
    if points is not None and len(points) >= 16:
        near, far = _bounds_from_points(cameras, points)
        source = "points"
    elif bounds is not None and len(bounds) == len(cameras):
        b = np.asarray(bounds, np.float64)
        near, far, source = 0.9 * b[:, 0].min(), 1.1 * b[:, 1].max(), "bounds"
    else:
        radius = float(np.linalg.norm(centres - centre, axis=1).max())
        if radius < 1e-6:
            raise UgnaError("NeRF: every training camera sits at one position, so the scene "
                            "scale is unknown; set the config's near and far (world units)")
        near, far, source = cfg.near_rel * radius, cfg.far_rel * radius, "cameras"
    near = cfg.near if cfg.near > 0 else near
    far = cfg.far if cfg.far > 0 else far
    if not (0 < near < far):
        raise UgnaError(f"NeRF: derived near {near:.4g} / far {far:.4g} ({source}) are not "
                        "0 < near < far; set the config's near and far (world units)")
    return float(near), float(far), source


def _in_view(cam: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mask [N] of points in front of `cam` and inside its image, their z-depths [N])."""
    uv, z = cam.project(points)
    ok = (z > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= cam.width - 0.5) \
        & (uv[:, 1] >= -0.5) & (uv[:, 1] <= cam.height - 0.5)
    return ok, z


def _seen_by_any(cameras, points: np.ndarray) -> np.ndarray:
    seen = np.zeros(len(points), dtype=bool)
    for cam in cameras:
        seen |= _in_view(cam, points)[0]
    return seen


def _bounds_from_points(cameras, points: np.ndarray) -> tuple[float, float]:
    nears, fars = [], []
    for cam in cameras:
        ok, z = _in_view(cam, points)
        if ok.sum() >= 8:
            lo, hi = np.percentile(z[ok], [1, 99])
            nears.append(lo)
            fars.append(hi)
    if not nears:
        raise UgnaError("NeRF: no training camera sees the sparse points; check the poses or set "
                        "the config's near and far (world units)")
    return 0.8 * min(nears), 1.2 * max(fars)


def _frustum_corners(cameras: Sequence[Camera], depth: float) -> np.ndarray:
    """World positions of each camera's image corners at z-depth `depth`, [4 C, 3]."""
    out = []
    for cam in cameras:
        u = np.array([-0.5, cam.width - 0.5])
        v = np.array([-0.5, cam.height - 0.5])
        uu, vv = np.meshgrid(u, v)
        d = np.stack([(uu.ravel() - cam.cx) / cam.fx, (vv.ravel() - cam.cy) / cam.fy,
                      np.ones(4)], axis=1) * depth
        out.append(d @ cam.c2w[:3, :3].T + cam.c2w[:3, 3])
    return np.concatenate(out)


def frame_bounds(store_meta: dict, frames: Sequence) -> list[tuple[float, float]] | None:
    """LLFF (near, far) per frame from the store meta's ``bounds``, or None if any is missing."""
    table = {b["name"]: (float(b["near"]), float(b["far"])) for b in store_meta.get("bounds") or []}
    out = [table.get(f.name) for f in frames]
    return None if not out or any(b is None for b in out) else out
