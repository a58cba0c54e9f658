"""Shared pieces of the depth estimators (`sweep`, `stereo`) and the multi-view consistency filter.

Depth maps are float32 [H, W] camera z in world units, 0 where unknown.
"""
from __future__ import annotations

import numpy as np

from ugna.cameras import Camera

def gray(rgb: np.ndarray) -> np.ndarray:
    """uint8 [H, W, 3] -> float32 [H, W] in [0, 1]."""
    import cv2

    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0


def relative_pose(ref: Camera, src: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(R [3, 3], t [3]) with x_src = R x_ref + t (camera coordinates, OpenCV axes)."""
    m = src.w2c @ ref.c2w
    return m[:3, :3], m[:3, 3]


def small_holes(empty: np.ndarray, max_fraction: float) -> np.ndarray:
    """uint8 mask [H, W] of the 4-connected regions of `empty` (uint8 [H, W], 1 = hole) that
    cover at most `max_fraction` of the image."""
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStats(empty, connectivity=4)
    small = np.zeros(n, bool)
    small[1:] = stats[1:, cv2.CC_STAT_AREA] <= max_fraction * empty.size
    return small[labels].astype(np.uint8)


def fill_holes(depth: np.ndarray, max_fraction: float, radius: int = 5) -> np.ndarray:
    """Inpaint (Telea, in inverse depth) holes of depth [H, W] up to `max_fraction` of the image.

    A hole is a connected region of zeros; larger ones (e.g. sky) stay empty. 0 disables.
    """
    import cv2

    empty = (depth <= 0).astype(np.uint8)
    if max_fraction <= 0 or not empty.any() or empty.all():
        return depth
    mask = small_holes(empty, max_fraction)
    if not mask.any():
        return depth
    inv = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-12), 0).astype(np.float32)
    filled = cv2.inpaint(inv, mask, radius, cv2.INPAINT_TELEA)
    out = depth.copy()
    sel = (mask > 0) & (filled > 0)
    out[sel] = 1.0 / filled[sel]
    return out


# -- multi-view consistency ---------------------------------------------------------------------
def backproject(cam: Camera, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points [M, 3] of the valid pixels of depth [H, W], and their flat indices [M]."""
    idx = np.flatnonzero(depth > 0)
    ys, xs = np.divmod(idx, depth.shape[1])
    z = depth.reshape(-1)[idx].astype(np.float64)
    pc = np.stack([(xs - cam.cx) / cam.fx * z, (ys - cam.cy) / cam.fy * z, z], -1)
    return pc @ cam.c2w[:3, :3].T + cam.c2w[:3, 3], idx


def agreement(points: np.ndarray, cam: Camera, depth: np.ndarray, tol: float,
              ref: Camera | None = None, ref_uv: np.ndarray | None = None,
              max_px: float = 0.0) -> np.ndarray:
    """Whether each world point [M, 3] matches `depth` [H, W] of `cam` within relative `tol`.

    With `max_px` > 0 the partner's surface point (its depth at the pixel the point lands on)
    must also reproject into `ref` within `max_px` pixels of the point's own pixel `ref_uv`
    [M, 2] (forward-backward geometric consistency, as in COLMAP's MVS): a relative depth
    tolerance alone is loose for narrow-angle views, whose depth is weakly constrained.
    """
    uv, z = cam.project(points)
    u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    d = np.zeros(len(points))
    d[inside] = depth[v[inside], u[inside]]
    ok = inside & (d > 0) & (np.abs(d - z) <= tol * z)
    if max_px > 0 and ok.any():
        k = np.flatnonzero(ok)
        local = np.stack([(uv[k, 0] - cam.cx) / cam.fx * d[k],
                          (uv[k, 1] - cam.cy) / cam.fy * d[k], d[k]], -1)
        back, _ = ref.project(local @ cam.c2w[:3, :3].T + cam.c2w[:3, 3])
        ok[k] = np.linalg.norm(back - ref_uv[k], axis=1) <= max_px
    return ok


def consistency_filter(cams: list[Camera], depths: list[np.ndarray], partners: list[list[int]],
                       min_views: int, tol: float, max_px: float = 0.0) -> list[np.ndarray]:
    """Zero each depth that fewer than `min_views` of its partners' depth maps agree with
    (relative depth within `tol` and, when `max_px` > 0, reprojection within `max_px`)."""
    if min_views <= 0:
        return depths
    out = []
    for i, depth in enumerate(depths):
        pts, idx = backproject(cams[i], depth)
        ys, xs = np.divmod(idx, depth.shape[1])
        ref_uv = np.stack([xs, ys], -1).astype(np.float64)
        votes = np.zeros(len(idx), np.int32)
        for j in partners[i]:
            votes += agreement(pts, cams[j], depths[j], tol, cams[i], ref_uv, max_px)
        kept = np.zeros(depth.size, np.float32)
        kept[idx[votes >= min_views]] = depth.reshape(-1)[idx[votes >= min_views]]
        out.append(kept.reshape(depth.shape))
    return out
