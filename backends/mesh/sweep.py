"""Multi-view plane sweep with NCC (``depth_method='sweep'``).

For each plane hypothesis ``n . X = d`` (reference camera coordinates) every source view is
warped onto the reference by the plane's homography and compared by windowed NCC; a plane's
score at a pixel is the mean NCC of the better half of the sources (robust to occlusion).
Planes come in families sampled uniformly in ``1 / d`` (uniform in disparity): fronto-parallel
planes, and optionally planes parallel to the ground (normal = the cameras' mean "up") and to
the two street facades (normal = the camera's horizontal right), which fit road and walls seen
at grazing angles far better under forward motion (Gallup et al., CVPR 2007).
The best plane per pixel is refined to sub-plane precision by a parabola through its neighbours.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from backends.mesh.depth import gray, relative_pose
from ugna.cameras import Camera

TEXTURE_EPS = 1e-4
"""Minimum grey-level variance (images in [0, 1]) of a window for its NCC to count."""


@dataclass(frozen=True)
class PlaneFamily:
    """Planes n . X = d in reference camera coordinates, sampled by their inverse offsets."""

    normal: np.ndarray  # [3] unit, reference camera axes
    inv_d: np.ndarray  # [D] 1/d, uniformly spaced


def plane_homography(ref: Camera, src: Camera, normal: np.ndarray, d: float) -> np.ndarray:
    """Homography [3, 3] taking reference pixels to source pixels for the plane n . X = d."""
    R, t = relative_pose(ref, src)
    return src.K @ (R + np.outer(t, normal) / d) @ np.linalg.inv(ref.K)


def fronto_family(near: float, far: float, planes: int) -> PlaneFamily:
    return PlaneFamily(np.array([0.0, 0.0, 1.0]), np.linspace(1.0 / far, 1.0 / near, planes))


def axis_families(ref: Camera, axis_world: np.ndarray, points: np.ndarray, planes: int,
                  sides: tuple[int, ...] = (-1, 1)) -> list[PlaneFamily]:
    """Planes perpendicular to `axis_world` on each requested side of the camera.

    For side s, offsets span 0.1x to 1.5x the distance along s * axis of the outermost sparse
    points [N, 3] the camera sees on that side (2nd / 98th percentile); a side without points
    gets no family. With axis = down this is the ground; with axis = right, the two facades.
    """
    n = ref.w2c[:3, :3] @ axis_world  # [3] axis in camera coordinates
    dist = (points - ref.center) @ axis_world  # [N] signed distance along the axis
    families = []
    for side in sides:
        outer = float(np.percentile(dist, 98 if side > 0 else 2)) if len(dist) else 0.0
        if outer * side <= 0:
            continue
        # n . X = d with d = outer-ish on this side; uniform in 1/d over [0.1, 1.5] x outer
        inv_d = np.linspace(1.0 / (1.5 * outer), 1.0 / (0.1 * outer), planes)
        families.append(PlaneFamily(n, inv_d))
    return families


def street_axes(ref: Camera, up_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(down, horizontal right) of the reference camera in world coordinates, unit [3] each."""
    right = ref.c2w[:3, 0] - (ref.c2w[:3, 0] @ up_world) * up_world
    return -up_world, right / max(np.linalg.norm(right), 1e-12)


# -- scoring ------------------------------------------------------------------------------------
def _window_stats(img: np.ndarray, win: int) -> tuple[np.ndarray, np.ndarray]:
    """Windowed mean and variance of img [H, W]."""
    import cv2

    mu = cv2.boxFilter(img, -1, (win, win), borderType=cv2.BORDER_REFLECT)
    var = cv2.boxFilter(img * img, -1, (win, win), borderType=cv2.BORDER_REFLECT) - mu * mu
    return mu, var


def _seen(H: np.ndarray, shape: tuple[int, int], src_shape: tuple[int, int],
          win: int) -> np.ndarray:
    """Reference pixels whose whole window maps inside the source image, bool [H, W]."""
    import cv2

    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w]
    q = H @ np.stack([xs.ravel(), ys.ravel(), np.ones(h * w)])  # [3, HW]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = q[0] / q[2], q[1] / q[2]
    ok = (q[2] > 0) & (u >= 0) & (u <= src_shape[1] - 1) & (v >= 0) & (v <= src_shape[0] - 1)
    ok = ok.reshape(h, w).astype(np.uint8)
    return cv2.erode(ok, np.ones((win, win), np.uint8), borderType=cv2.BORDER_REPLICATE) > 0


def ncc_to_source(ref_g: np.ndarray, ref_stats, src_g: np.ndarray, H: np.ndarray,
                  win: int) -> np.ndarray:
    """NCC [H, W] between the reference and the source warped by H (NaN where unseen)."""
    import cv2

    h, w = ref_g.shape
    warped = cv2.warpPerspective(src_g, H, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_REPLICATE)
    mu_r, var_r = ref_stats
    mu_s, var_s = _window_stats(warped, win)
    cov = cv2.boxFilter(ref_g * warped, -1, (win, win), borderType=cv2.BORDER_REFLECT) - mu_r * mu_s
    ncc = cov / np.sqrt(np.maximum(var_r * var_s, 1e-12))
    ncc[(var_s < TEXTURE_EPS) | ~_seen(H, (h, w), src_g.shape, win)] = np.nan
    return ncc


def _combine_sources(scores: np.ndarray) -> np.ndarray:
    """Mean of the better half of the sources that see each plane and pixel (-1 if none).

    scores [S, D, H, W] (NaN = unseen) -> [D, H, W].
    """
    seen = np.isfinite(scores)
    count = seen.sum(axis=0)  # [D, H, W]
    ranked = -np.sort(-np.where(seen, scores, -np.inf), axis=0)  # best first, unseen last
    sums = np.cumsum(np.where(np.isfinite(ranked), ranked, 0.0), axis=0)
    keep = np.maximum(1, (count + 1) // 2)
    mean = np.take_along_axis(sums, (keep - 1)[None], 0)[0] / keep
    return np.where(count > 0, mean, -1.0).astype(np.float32)


def _refine(volume: np.ndarray, inv_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best plane with parabolic sub-plane refinement -> (1/d [H, W], score [H, W])."""
    n = volume.shape[0]
    best = np.argmax(volume, axis=0)  # [H, W]
    score = np.take_along_axis(volume, best[None], 0)[0]
    s0 = np.take_along_axis(volume, np.clip(best - 1, 0, n - 1)[None], 0)[0]
    s2 = np.take_along_axis(volume, np.clip(best + 1, 0, n - 1)[None], 0)[0]
    denom = s0 - 2 * score + s2
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = np.where((denom < 0) & (best > 0) & (best < n - 1), 0.5 * (s0 - s2) / denom, 0.0)
    return inv_d[best] + np.clip(offset, -0.5, 0.5) * (inv_d[1] - inv_d[0]), score


def family_sweep(ref: Camera, ref_g: np.ndarray, stats, sources: list[tuple[Camera, np.ndarray]],
                 family: PlaneFamily, win: int) -> tuple[np.ndarray, np.ndarray]:
    """Sweep one family -> (depth [H, W] (<= 0 where the plane is behind), score [H, W])."""
    scores = np.empty((len(sources), len(family.inv_d)) + ref_g.shape, np.float32)  # [S, D, H, W]
    for k, inv in enumerate(family.inv_d):
        for s, (cam, g) in enumerate(sources):
            H = plane_homography(ref, cam, family.normal, 1.0 / inv)
            scores[s, k] = ncc_to_source(ref_g, stats, g, H, win)
    inv_d, score = _refine(_combine_sources(scores), family.inv_d)
    h, w = ref_g.shape
    ys, xs = np.mgrid[0:h, 0:w]
    rays = np.stack([(xs - ref.cx) / ref.fx, (ys - ref.cy) / ref.fy, np.ones((h, w))], -1)
    n_dot_r = rays @ family.normal  # [H, W]; depth z = d / (n . r) since r_z = 1
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(np.abs(inv_d * n_dot_r) > 1e-12, 1.0 / (inv_d * n_dot_r), 0.0)
    return depth, score


def sweep_depth(ref: Camera, ref_rgb: np.ndarray, sources: list[tuple[Camera, np.ndarray]],
                families: list[PlaneFamily], near: float, far: float, win: int,
                min_score: float) -> np.ndarray:
    """Plane-sweep depth of the reference view, float32 [H, W] (0 = unknown)."""
    ref_g = gray(ref_rgb)
    stats = _window_stats(ref_g, win)
    src = [(cam, gray(rgb)) for cam, rgb in sources]
    best_depth = np.zeros(ref_g.shape)
    best_score = np.full(ref_g.shape, -np.inf)
    for family in families:
        depth, score = family_sweep(ref, ref_g, stats, src, family, win)
        score = np.where((depth >= near) & (depth <= far), score, -np.inf)
        take = score > best_score
        best_depth[take], best_score[take] = depth[take], score[take]
    ok = (best_score >= min_score) & (stats[1] >= TEXTURE_EPS)
    return np.where(ok, best_depth, 0.0).astype(np.float32)
