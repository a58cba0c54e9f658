"""The dense stage: depth maps of the reference views (plane sweep or SGBM against chosen
neighbours), multi-view consistency filter, ground-plane completion, hole filling, fusion."""
from __future__ import annotations

import warnings

import numpy as np
from tqdm import tqdm

from backends.mesh.config import ReconstructionConfig
from backends.mesh.depth import backproject, consistency_filter, fill_holes
from backends.mesh.stereo import sgbm_depth
from backends.mesh.sweep import axis_families, fronto_family, street_axes, sweep_depth
from backends.mesh.fusion import DenseModel, poisson_fuse, tsdf_fuse
from backends.mesh.ground import apply_ground, ground_height
from backends.common.views import View, depth_ranges, select_sources, source_scores


def world_up(views: list[View]) -> np.ndarray:
    """The cameras' mean "up" direction (minus the OpenCV y axis) in world coordinates, [3]."""
    up = -np.mean([v.camera.c2w[:3, 1] for v in views], axis=0)
    return up / np.linalg.norm(up)


def plane_families(views: list[View], ref: int, rng: np.ndarray, sparse_xyz: np.ndarray,
                   cfg: ReconstructionConfig) -> list:
    """Fronto-parallel planes over the view's depth range, plus ground / facade planes."""
    near, far, _ = rng
    families = [fronto_family(near, far, cfg.planes)]
    if cfg.sweep_planes == "fronto":
        return families
    cam = views[ref].camera
    down, right = street_axes(cam, world_up(views))
    families += axis_families(cam, down, sparse_xyz, cfg.planes, sides=(1,))
    if cfg.sweep_planes == "street":
        families += axis_families(cam, right, sparse_xyz, cfg.planes)
    return families


def view_depth(views: list[View], ref: int, rng: np.ndarray, sparse_xyz: np.ndarray,
               cfg: ReconstructionConfig) -> np.ndarray:
    """Depth map [H, W] of view `ref` from its best neighbours (0 where unknown)."""
    near, far, _ = rng
    cams = [v.camera for v in views]
    src = select_sources(cams, ref, sparse_xyz, cfg.neighbours, cfg.ideal_angle_deg,
                         cfg.max_view_angle_deg)
    r = views[ref]
    if not src:
        return np.zeros((r.camera.height, r.camera.width), np.float32)
    if cfg.depth_method == "sweep":
        families = plane_families(views, ref, rng, sparse_xyz, cfg)
        return sweep_depth(r.camera, r.rgb, [(cams[j], views[j].rgb) for j in src], families,
                           near, far, cfg.ncc_window, cfg.min_score)
    return stereo_depth(r, [views[j] for j in src], near, far, cfg.sgbm_block)


def stereo_depth(ref: View, sources: list[View], near: float, far: float, block: int) -> np.ndarray:
    """Per-pixel median of the SGBM depths of `ref` against each sideways source, [H, W]."""
    maps = [sgbm_depth(ref.camera, ref.rgb, s.camera, s.rgb, near, far, block) for s in sources]
    maps = [np.where((d >= near) & (d <= far), d, np.nan) for d in maps if np.any(d > 0)]
    if not maps:
        return np.zeros((ref.camera.height, ref.camera.width), np.float32)
    with warnings.catch_warnings():  # all-NaN pixels: no source saw them
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(np.stack(maps), axis=0)
    return np.nan_to_num(med, nan=0.0).astype(np.float32)


def consistency_partners(views: list[View], refs: list[int], sparse_xyz: np.ndarray,
                         cfg: ReconstructionConfig) -> list[list[int]]:
    """For each reference (by position in `refs`), the other references to check it against."""
    cams = [views[i].camera for i in refs]
    out = []
    for k in range(len(refs)):
        score = source_scores(cams, k, sparse_xyz, cfg.ideal_angle_deg, cfg.max_view_angle_deg)
        order = np.argsort(-score, kind="stable")
        out.append([int(j) for j in order[:cfg.neighbours] if score[j] > 0])
    return out


def with_ground(views: list[View], refs: list[int], depths: list[np.ndarray], ranges: np.ndarray,
                sparse_xyz: np.ndarray) -> list[np.ndarray]:
    """The depth maps completed by the planar ground prior (unchanged if no ground is found).

    The ground height comes from the sparse points and the (consistency-filtered) dense points.
    """
    up = world_up(views)
    dense = [backproject(views[i].camera, d)[0][::7] for i, d in zip(refs, depths)]  # thinned
    height = ground_height(np.concatenate([sparse_xyz, *dense]), up, [v.camera for v in views],
                           bin_size=0.01 * float(np.median(ranges[:, 2])))
    if height is None:
        return depths
    return [apply_ground(d, views[i].camera, up, height, ranges[i, 1])
            for i, d in zip(refs, depths)]


def estimate_depths(views: list[View], sparse_xyz: np.ndarray, cfg: ReconstructionConfig,
                    progress: bool = False) -> tuple[list[int], list[np.ndarray], np.ndarray]:
    """(reference indices, filtered depth maps, per-view (near, far, median) [N, 3])."""
    ranges = depth_ranges([v.camera for v in views], sparse_xyz)
    refs = list(range(0, len(views), cfg.ref_stride))
    depths = [view_depth(views, i, ranges[i], sparse_xyz, cfg)
              for i in tqdm(refs, desc=f"depth ({cfg.depth_method})", disable=not progress,
                            leave=False)]
    partners = consistency_partners(views, refs, sparse_xyz, cfg)
    depths = consistency_filter([views[i].camera for i in refs], depths, partners,
                                cfg.consistency_views, cfg.consistency_tol,
                                cfg.consistency_px)
    if cfg.ground_prior:
        depths = with_ground(views, refs, depths, ranges, sparse_xyz)
    depths = [fill_holes(d, cfg.depth_fill_max) for d in depths]
    return refs, depths, ranges


def fusion_voxel(views: list[View], scale: float, cfg: ReconstructionConfig) -> float:
    """The fusion voxel: `voxel_rel` x the scene scale, capped at `voxel_max_px` pixel
    footprints at that depth (median focal length of the views, pixels)."""
    voxel = cfg.voxel_rel * scale
    if cfg.voxel_max_px > 0:
        focal = float(np.median([0.5 * (v.camera.fx + v.camera.fy) for v in views]))
        voxel = min(voxel, cfg.voxel_max_px * scale / focal)
    return voxel


def reconstruct_dense(views: list[View], sparse_xyz: np.ndarray, cfg: ReconstructionConfig,
                      progress: bool = False) -> tuple[DenseModel, dict]:
    """Depth maps of the views fused into a coloured mesh and cloud; returns (model, stats)."""
    refs, depths, ranges = estimate_depths(views, sparse_xyz, cfg, progress)
    scale = float(np.median(ranges[:, 2]))
    voxel = fusion_voxel(views, scale, cfg)
    triples = [(views[i].camera, views[i].rgb, d) for i, d in zip(refs, depths)]
    if cfg.fusion == "tsdf":
        model = tsdf_fuse(triples, voxel, cfg.sdf_trunc_voxels, cfg.tsdf_min_weight,
                          cfg.min_component)
    else:
        model = poisson_fuse(triples, voxel, cfg.poisson_depth, cfg.poisson_trim, cfg.min_component,
                             cfg.poisson_max_dist)
    valid = float(np.mean([np.mean(d > 0) for d in depths])) if depths else 0.0
    stats = {"depth_maps": len(depths), "valid_depth_fraction": round(valid, 4),
             "voxel": voxel, "scene_scale": scale, "vertices": int(len(model.vertices)),
             "triangles": int(len(model.faces)), "points": int(len(model.points))}
    return model, stats
