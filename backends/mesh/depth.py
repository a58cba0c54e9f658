"""Per-view depth maps from neighbouring posed views (OpenCV), and their consistency filter.

Two estimators, chosen by ``depth_method``:

- ``sweep``: fronto-parallel plane sweep in inverse depth; each source view is warped onto the
  reference by the plane's homography and scored by windowed NCC; the per-plane score is the
  mean of the better half of the sources (robust to occlusion); sub-plane parabolic refinement.
- ``sgbm``: the best-placed source is rectified with the reference (``cv2.stereoRectify``),
  ``cv2.StereoSGBM`` gives disparity, and depth is mapped back to the reference's own pixels.

Depth maps are float32 [H, W] camera z in world units, 0 where unknown.
"""
from __future__ import annotations

import numpy as np

from ugna.cameras import Camera

TEXTURE_EPS = 1e-4
"""Minimum grey-level variance (images in [0, 1]) of a window for its NCC to count."""


def gray(rgb: np.ndarray) -> np.ndarray:
    """uint8 [H, W, 3] -> float32 [H, W] in [0, 1]."""
    import cv2

    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0


def relative_pose(ref: Camera, src: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(R [3, 3], t [3]) with x_src = R x_ref + t (camera coordinates, OpenCV axes)."""
    m = src.w2c @ ref.c2w
    return m[:3, :3], m[:3, 3]


def plane_homography(ref: Camera, src: Camera, depth: float) -> np.ndarray:
    """Homography [3, 3] taking reference pixels to source pixels for the plane z_ref = depth."""
    R, t = relative_pose(ref, src)
    n = np.array([0.0, 0.0, 1.0])
    return src.K @ (R + np.outer(t, n) / depth) @ np.linalg.inv(ref.K)


# -- plane sweep ---------------------------------------------------------------------------------
def _window_stats(img: np.ndarray, win: int) -> tuple[np.ndarray, np.ndarray]:
    """Windowed mean and variance of img [H, W]."""
    import cv2

    mu = cv2.boxFilter(img, -1, (win, win), borderType=cv2.BORDER_REFLECT)
    var = cv2.boxFilter(img * img, -1, (win, win), borderType=cv2.BORDER_REFLECT) - mu * mu
    return mu, var


def _seen(H: np.ndarray, shape: tuple[int, int], src_shape: tuple[int, int], win: int) -> np.ndarray:
    """Reference pixels whose whole window maps inside the source image, bool [H, W]."""
    import cv2

    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w]
    p = np.stack([xs.ravel(), ys.ravel(), np.ones(h * w)]).astype(np.float64)  # [3, HW]
    q = H @ p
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
    """Mean of the better half of the sources per plane and pixel: [S, D, H, W] -> [D, H, W]."""
    s = np.where(np.isnan(scores), -1.0, scores)
    keep = max(1, (s.shape[0] + 1) // 2)
    s = -np.sort(-s, axis=0)[:keep]
    return s.mean(axis=0)


def _refine(volume: np.ndarray, inv_depths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best plane with parabolic sub-plane refinement -> (inverse depth [H, W], score [H, W])."""
    d = volume.shape[0]
    best = np.argmax(volume, axis=0)  # [H, W]
    score = np.take_along_axis(volume, best[None], 0)[0]
    lo, hi = np.clip(best - 1, 0, d - 1), np.clip(best + 1, 0, d - 1)
    s0 = np.take_along_axis(volume, lo[None], 0)[0]
    s2 = np.take_along_axis(volume, hi[None], 0)[0]
    denom = s0 - 2 * score + s2
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = np.where((denom < 0) & (best > 0) & (best < d - 1), 0.5 * (s0 - s2) / denom, 0.0)
    step = inv_depths[1] - inv_depths[0]
    return inv_depths[best] + np.clip(offset, -0.5, 0.5) * step, score


def sweep_depth(ref: Camera, ref_rgb: np.ndarray, sources: list[tuple[Camera, np.ndarray]],
                near: float, far: float, planes: int, win: int, min_score: float) -> np.ndarray:
    """Plane-sweep depth of the reference view, float32 [H, W] (0 = unknown)."""
    ref_g = gray(ref_rgb)
    stats = _window_stats(ref_g, win)
    inv_depths = np.linspace(1.0 / far, 1.0 / near, planes)  # [D]
    src_g = [(cam, gray(rgb)) for cam, rgb in sources]
    scores = np.empty((len(src_g), planes) + ref_g.shape, np.float32)  # [S, D, H, W]
    for k, inv in enumerate(inv_depths):
        for s, (cam, g) in enumerate(src_g):
            scores[s, k] = ncc_to_source(ref_g, stats, g, plane_homography(ref, cam, 1.0 / inv), win)
    inv, score = _refine(_combine_sources(scores), inv_depths)
    ok = (score >= min_score) & (stats[1] >= TEXTURE_EPS) & (inv > 0)
    return np.where(ok, 1.0 / np.maximum(inv, 1e-12), 0.0).astype(np.float32)


# -- rectified stereo (SGBM) --------------------------------------------------------------------
def _rectify(ref: Camera, src: Camera):
    """cv2.stereoRectify of (ref, src) -> (R1, P1, P2, map of ref, map of src)."""
    import cv2

    R, t = relative_pose(ref, src)
    size = (ref.width, ref.height)
    R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(ref.K, None, src.K, None, size,
                                                np.ascontiguousarray(R), t.reshape(3, 1).copy(),
                                                flags=cv2.CALIB_ZERO_DISPARITY, alpha=0,
                                                newImageSize=size)
    maps = [cv2.initUndistortRectifyMap(K, None, Rr, P, size, cv2.CV_32FC1)
            for K, Rr, P in ((ref.K, R1, P1), (src.K, R2, P2))]
    return R1, P1, P2, maps


def _disparity(left: np.ndarray, right: np.ndarray, dmin: float, dmax: float,
               block: int) -> np.ndarray:
    """StereoSGBM disparity (float32 pixels, NaN = invalid) of the left image."""
    import cv2

    lo = int(np.floor(max(dmin, 0.0)))
    num = int(np.ceil((dmax - lo + 1) / 16.0)) * 16
    sgbm = cv2.StereoSGBM_create(minDisparity=lo, numDisparities=max(16, num), blockSize=block,
                                 P1=8 * block * block, P2=32 * block * block, disp12MaxDiff=1,
                                 uniquenessRatio=10, speckleWindowSize=50, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    disp = sgbm.compute(left, right).astype(np.float32) / 16.0
    disp[disp < lo + 0.5] = np.nan
    return disp


def sgbm_depth(ref: Camera, ref_rgb: np.ndarray, src: Camera, src_rgb: np.ndarray,
               near: float, far: float, block: int, max_disparity: int = 256) -> np.ndarray:
    """Depth of the reference from one rectified pair, float32 [H, W] (0 = unknown)."""
    import cv2

    R1, P1, P2, maps = _rectify(ref, src)
    if abs(P2[1, 3]) > abs(P2[0, 3]):  # vertical baseline: SGBM searches rows only
        return np.zeros((ref.height, ref.width), np.float32)
    f, baseline = P1[0, 0], abs(P2[0, 3] / P2[0, 0])
    rect = [cv2.remap(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), mx, my, cv2.INTER_LINEAR)
            for img, (mx, my) in zip((ref_rgb, src_rgb), maps)]
    flip = P2[0, 3] > 0  # the source is on the left: mirror both so the reference is left
    if flip:
        rect = [np.ascontiguousarray(r[:, ::-1]) for r in rect]
    dmin, dmax = f * baseline / far, min(f * baseline / near, max_disparity)
    disp = _disparity(rect[0], rect[1], dmin, dmax, block)
    if flip:
        disp = disp[:, ::-1]
    z_rect = np.where(np.isfinite(disp), f * baseline / np.maximum(np.nan_to_num(disp), 1e-6), 0)
    return _unrectify_depth(ref, z_rect.astype(np.float32), R1, P1)


def _unrectify_depth(ref: Camera, z_rect: np.ndarray, R1: np.ndarray, P1: np.ndarray) -> np.ndarray:
    """Depth on the rectified grid -> depth at the reference's own pixels (same centre)."""
    import cv2

    h, w = ref.height, ref.width
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    pix = np.stack([xs, ys, np.ones_like(xs)], -1).reshape(-1, 3)  # [HW, 3]
    rays_rect = pix @ (R1 @ np.linalg.inv(ref.K)).T  # ray of each original pixel, rectified axes
    proj = rays_rect @ P1[:, :3].T
    uv = (proj[:, :2] / proj[:, 2:3]).astype(np.float32).reshape(h, w, 2)
    z_r = cv2.remap(z_rect, uv[..., 0], uv[..., 1], cv2.INTER_NEAREST,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    # z_rect is along the rectified axis: scale to the original camera's z along the same ray
    ratio = (1.0 / rays_rect[:, 2]).reshape(h, w)  # original z = 1 on rays_rect
    return np.where(z_r > 0, z_r * ratio.astype(np.float32), 0).astype(np.float32)


# -- multi-view consistency ---------------------------------------------------------------------
def backproject(cam: Camera, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points [M, 3] of the valid pixels of depth [H, W], and their flat indices [M]."""
    idx = np.flatnonzero(depth > 0)
    ys, xs = np.divmod(idx, depth.shape[1])
    z = depth.reshape(-1)[idx].astype(np.float64)
    pc = np.stack([(xs - cam.cx) / cam.fx * z, (ys - cam.cy) / cam.fy * z, z], -1)
    return pc @ cam.c2w[:3, :3].T + cam.c2w[:3, 3], idx


def agreement(points: np.ndarray, cam: Camera, depth: np.ndarray, tol: float) -> np.ndarray:
    """Whether each world point [M, 3] matches `depth` [H, W] of `cam` within relative `tol`."""
    uv, z = cam.project(points)
    u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    d = np.zeros(len(points))
    d[inside] = depth[v[inside], u[inside]]
    return inside & (d > 0) & (np.abs(d - z) <= tol * z)


def consistency_filter(cams: list[Camera], depths: list[np.ndarray], partners: list[list[int]],
                       min_views: int, tol: float) -> list[np.ndarray]:
    """Zero each depth that fewer than `min_views` of its partners' depth maps agree with."""
    if min_views <= 0:
        return depths
    out = []
    for i, depth in enumerate(depths):
        pts, idx = backproject(cams[i], depth)
        votes = np.zeros(len(idx), np.int32)
        for j in partners[i]:
            votes += agreement(pts, cams[j], depths[j], tol)
        kept = np.zeros(depth.size, np.float32)
        kept[idx[votes >= min_views]] = depth.reshape(-1)[idx[votes >= min_views]]
        out.append(kept.reshape(depth.shape))
    return out
