"""Rectified two-view stereo: ``cv2.stereoRectify`` + ``cv2.StereoSGBM`` (``depth_method='sgbm'``).

The best-placed source with a mostly horizontal baseline is rectified with the reference,
SGBM gives disparity on the rectified grid, and depth is mapped back to the reference's own
pixels (rectification only rotates the camera about its centre).
"""
from __future__ import annotations

import numpy as np

from backends.mesh.depth import relative_pose
from ugna.cameras import Camera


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
    """StereoSGBM disparity (float32 pixels, NaN = invalid) of the left image.

    The search range [dmin, dmax] is clipped to at most half the image width.
    """
    import cv2

    lo = int(np.floor(max(dmin, 0.0)))
    limit = max(16, (left.shape[1] // 2) // 16 * 16)
    num = min(limit, max(16, int(np.ceil((dmax - lo + 1) / 16.0)) * 16))
    lo = min(lo, max(0, left.shape[1] - num - block))
    sgbm = cv2.StereoSGBM_create(minDisparity=lo, numDisparities=num, blockSize=block,
                                 P1=8 * block * block, P2=32 * block * block, disp12MaxDiff=1,
                                 uniquenessRatio=10, speckleWindowSize=50, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    disp = sgbm.compute(left, right).astype(np.float32) / 16.0
    disp[disp < lo + 0.5] = np.nan
    return disp


MAX_BASELINE_TILT = 0.5
"""Largest |forward component| / |baseline| accepted: rectifying forward motion is degenerate."""


def lateral_baseline(ref: Camera, src: Camera) -> bool:
    """Whether the baseline is mostly sideways in the reference (rectification is well posed)."""
    b = ref.w2c[:3, :3] @ (src.center - ref.center)  # [3] reference camera axes
    n = np.linalg.norm(b)
    return n > 0 and abs(b[2]) / n <= MAX_BASELINE_TILT and abs(b[0]) >= abs(b[1])


def sgbm_depth(ref: Camera, ref_rgb: np.ndarray, src: Camera, src_rgb: np.ndarray,
               near: float, far: float, block: int) -> np.ndarray:
    """Depth of the reference from one rectified pair, float32 [H, W] (0 = unknown)."""
    import cv2

    if not lateral_baseline(ref, src):  # SGBM searches rows of a sideways pair only
        return np.zeros((ref.height, ref.width), np.float32)
    R1, P1, P2, maps = _rectify(ref, src)
    f, baseline = P1[0, 0], abs(P2[0, 3] / P2[0, 0])
    rect = [cv2.remap(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), mx, my, cv2.INTER_LINEAR)
            for img, (mx, my) in zip((ref_rgb, src_rgb), maps)]
    flip = P2[0, 3] > 0  # the source is on the left: mirror both so the reference is left
    if flip:
        rect = [np.ascontiguousarray(r[:, ::-1]) for r in rect]
    dmin, dmax = f * baseline / far, f * baseline / near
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
