"""The dense stage: depth maps for the reference views, consistency filter, fusion."""
from __future__ import annotations

import numpy as np
from tqdm import tqdm

from backends.mesh.config import ReconstructionConfig
from backends.mesh.depth import consistency_filter, sgbm_depth, sweep_depth
from backends.mesh.fusion import DenseModel, poisson_fuse, tsdf_fuse
from backends.mesh.views import View, depth_ranges, source_scores, select_sources


def view_depth(views: list[View], ref: int, rng: np.ndarray, cfg: ReconstructionConfig) -> np.ndarray:
    """Depth map [H, W] of view `ref` from its best neighbours (0 where unknown)."""
    near, far, median = rng
    cams = [v.camera for v in views]
    src = select_sources(cams, ref, median, cfg.neighbours, cfg.ideal_angle_deg,
                         cfg.max_view_angle_deg)
    r = views[ref]
    empty = np.zeros((r.camera.height, r.camera.width), np.float32)
    if not src:
        return empty
    if cfg.depth_method == "sweep":
        return sweep_depth(r.camera, r.rgb, [(cams[j], views[j].rgb) for j in src], near, far,
                           cfg.planes, cfg.ncc_window, cfg.min_score)
    for j in src:  # the best-placed partner with a horizontal baseline
        d = sgbm_depth(r.camera, r.rgb, cams[j], views[j].rgb, near, far, cfg.sgbm_block)
        if np.any(d > 0):
            return np.where((d >= near) & (d <= far), d, 0).astype(np.float32)
    return empty


def consistency_partners(views: list[View], refs: list[int], ranges: np.ndarray,
                         cfg: ReconstructionConfig) -> list[list[int]]:
    """For each reference (by position in `refs`), the other references to check it against."""
    cams = [views[i].camera for i in refs]
    out = []
    for k in range(len(refs)):
        score = source_scores(cams, k, ranges[refs[k], 2], cfg.ideal_angle_deg,
                              cfg.max_view_angle_deg)
        order = np.argsort(-score, kind="stable")
        out.append([int(j) for j in order[:cfg.neighbours] if score[j] > 0])
    return out


def estimate_depths(views: list[View], sparse_xyz: np.ndarray, cfg: ReconstructionConfig,
                    progress: bool = False) -> tuple[list[int], list[np.ndarray], np.ndarray]:
    """(reference indices, filtered depth maps, per-view (near, far, median) [N, 3])."""
    ranges = depth_ranges([v.camera for v in views], sparse_xyz)
    refs = list(range(0, len(views), cfg.ref_stride))
    depths = [view_depth(views, i, ranges[i], cfg)
              for i in tqdm(refs, desc=f"depth ({cfg.depth_method})", disable=not progress,
                            leave=False)]
    partners = consistency_partners(views, refs, ranges, cfg)
    depths = consistency_filter([views[i].camera for i in refs], depths, partners,
                                cfg.consistency_views, cfg.consistency_tol)
    return refs, depths, ranges


def reconstruct_dense(views: list[View], sparse_xyz: np.ndarray, cfg: ReconstructionConfig,
                      progress: bool = False) -> tuple[DenseModel, dict]:
    """Depth maps of the views fused into a coloured mesh and cloud; returns (model, stats)."""
    refs, depths, ranges = estimate_depths(views, sparse_xyz, cfg, progress)
    scale = float(np.median(ranges[:, 2]))
    voxel = cfg.voxel_rel * scale
    triples = [(views[i].camera, views[i].rgb, d) for i, d in zip(refs, depths)]
    if cfg.fusion == "tsdf":
        model = tsdf_fuse(triples, voxel, cfg.sdf_trunc_voxels, cfg.tsdf_min_weight,
                          cfg.min_component)
    else:
        model = poisson_fuse(triples, voxel, cfg.poisson_depth, cfg.poisson_trim, cfg.min_component)
    valid = float(np.mean([np.mean(d > 0) for d in depths])) if depths else 0.0
    stats = {"depth_maps": len(depths), "valid_depth_fraction": round(valid, 4),
             "voxel": voxel, "scene_scale": scale, "vertices": int(len(model.vertices)),
             "triangles": int(len(model.faces)), "points": int(len(model.points))}
    return model, stats
