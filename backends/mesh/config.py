"""Configuration of the `mesh` and `points` backends: one flat dataclass each, defaults on fields.

Presets are small overrides in ``configs/renderers/mesh.yaml`` and ``points.yaml``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

from backends.common.sfm import SparseSettings
from ugna.presets import Range

DepthMethod = Literal["sweep", "sgbm"]
Fusion = Literal["tsdf", "poisson"]
Background = Literal["black", "mean", "border", "auto"]
SweepPlanes = Literal["fronto", "ground", "street"]
Colour = Literal["vertex", "blend"]
AppearanceMode = Literal["none", "match"]


@dataclass(frozen=True)
class ReconstructionConfig(SparseSettings):
    """Sparse (pycolmap, known poses: `SparseSettings`) + dense (OpenCV depth, open3d fusion)
    reconstruction."""

    seed: int = 0
    """Seed of pycolmap's RANSAC and triangulation (same seed, same input: same model)."""
    # -- dense depth --------------------------------------------------------------------------
    depth_method: DepthMethod = "sweep"
    """Per-view depth: plane sweep with NCC over neighbours, or rectified-pair StereoSGBM."""
    dense_max_size: int = 320
    """Longest image side (pixels) of the depth maps and the images fused into the model."""
    ref_stride: int = 1
    """Estimate a depth map for every n-th training frame (1 = all)."""
    neighbours: int = 4
    """Source views per reference view (sweep: all; sgbm: median over the sideways ones)."""
    ideal_angle_deg: float = 8.0
    """Preferred triangulation angle between a reference and a source view, degrees."""
    max_view_angle_deg: float = 45.0
    """Source views whose viewing direction differs more than this are not used."""
    planes: int = 64
    """Depth hypotheses of the plane sweep (uniform in inverse depth over the sparse range)."""
    sweep_planes: SweepPlanes = "fronto"
    """Plane families swept: fronto-parallel only, + ground, or + ground + both side facades."""
    ncc_window: int = 7
    """Side of the square NCC window (sweep), pixels."""
    min_score: float = 0.4
    """Minimum matching score kept (sweep: aggregated NCC in [-1, 1])."""
    sgbm_block: int = 5
    """StereoSGBM block size (odd)."""
    consistency_views: int = 1
    """A depth must agree with at least this many other depth maps (0 = no check)."""
    consistency_tol: float = 0.02
    """Relative depth difference accepted as agreement."""
    consistency_px: float = 1.0
    """And the other map's surface point must reproject within this many pixels of the
    pixel (forward-backward check; 0 = off; chosen on held-out training views: RESULTS.md,
    "Mesh and points")."""
    ground_prior: bool = True
    """Complete depth maps with the ground plane found in the sparse + dense points (roads)."""
    depth_fill_max: float = 0.0
    """Inpaint depth-map holes up to this fraction of the image before fusion (0 = none)."""
    # -- fusion -------------------------------------------------------------------------------
    fusion: Fusion = "tsdf"
    """Fuse depth maps by TSDF (voxel-block grid) or screened Poisson on the merged cloud."""
    voxel_rel: float = 0.005
    """Voxel size as a fraction of the median sparse-point depth (TSDF voxel, cloud grid)."""
    voxel_max_px: float = 1.5
    """Cap the voxel at this many pixel footprints (median depth / median focal length at the
    dense resolution), so that narrow-angle views are not fused coarser than they see (0 = no
    cap; it binds on narrow-angle captures: RESULTS.md, "Mesh and points")."""
    sdf_trunc_voxels: float = 4.0
    """TSDF truncation distance in voxels."""
    tsdf_min_weight: float = 1.5
    """Keep TSDF surface only where this much weight (about: depth maps) was fused."""
    poisson_depth: int = 9
    """Octree depth of Poisson reconstruction."""
    poisson_trim: float = 0.05
    """Remove Poisson vertices below this quantile of point density."""
    poisson_max_dist: float = 2.0
    """Remove Poisson vertices farther than this many voxels from the fused cloud (0 = keep;
    chosen on held-out training views: RESULTS.md, "Mesh and points")."""
    min_component: float = 0.002
    """Drop mesh components with fewer than this fraction of the triangles (floaters)."""
    # -- rendering ----------------------------------------------------------------------------
    colour: Colour = "blend"
    """Where a render's colours come from: ``vertex``, the fused geometry's own colours (at
    the fusion resolution), or ``blend``, the training images reprojected through the
    geometry's depth and blended by viewing angle (`backends.mesh.blend`; the images are kept
    with the fit at `texture_max_size`)."""
    appearance: AppearanceMode = "match"
    """With ``colour: blend``, what a render's `Appearance` does: ``none`` (ignored: every view
    in the training images' own lighting) or ``match``: a session with training images is
    drawn from that session's images, an unseen one gets the lighting of the appearance image
    (`backends.common.lighting`)."""
    texture_max_size: int = 640
    """Longest side (pixels) of the training images kept for ``colour: blend``."""
    blend_sources: int = 4
    """Training images blended per rendered view (``colour: blend``; `PointsConfig` blends
    more)."""
    blend_angle_deg: float = 5.0
    """Angular falloff of a source image's weight: exp(-(a / blend_angle_deg)^2 / 2) for the
    angle a between its ray and the rendered view's ray to the surface point."""
    blend_depth_tol: float = 0.03
    """A source image sees a surface point when the geometry's depth in that image agrees
    with the point's within this fraction (else it is occluded there and not used)."""
    blend_max_view_deg: float = 90.0
    """Source images looking more than this many degrees away from the view are not used."""
    blend_fill_holes: bool = True
    """Pixels the geometry misses take the source images through a plane at the view's
    median depth (before inpainting and the background)."""
    background: Background = "auto"
    """Colour where nothing was reconstructed: black, the mean training-image colour, the
    median colour of the training images' border bands (the backdrop), or auto: the border
    colour when the training frames show a uniform backdrop (`backdrop_min_share`), else the
    mean colour with every hole inpainted, and a view that drew nothing at all (nothing to
    inpaint from) shows the training frames' colour by elevation (`backends.mesh.environment`)."""
    inpaint_empty: bool = True
    """Inpaint pixels where nothing was drawn (OpenCV Telea) instead of showing the background
    (chosen on the default world's val split: RESULTS.md)."""
    inpaint_max: float = 0.1
    """Largest hole (connected undrawn region) inpainted, as a fraction of the image; larger
    holes show the background colour (>= 1: inpaint every hole; with background 'auto' only
    where a backdrop was found; chosen on held-out training views: RESULTS.md, "Mesh and
    points")."""
    backdrop_min_share: float = 0.75
    """The training frames show a uniform backdrop when at least this share of their border
    pixels is within `BACKDROP_TOL` grey levels of the border's median colour (the shares of
    the shipped captures: RESULTS.md, "Mesh and points")."""

    RANGES: ClassVar[dict[str, Range]] = {
        **SparseSettings.RANGES,
        **{k: Range(16) for k in ("dense_max_size", "texture_max_size")},
        **{k: Range(1) for k in ("ref_stride", "neighbours", "blend_sources")},
        **{k: Range(0) for k in ("seed", "consistency_views", "consistency_tol", "consistency_px",
                                 "voxel_max_px", "sdf_trunc_voxels", "tsdf_min_weight",
                                 "poisson_max_dist", "inpaint_max")},
        **{k: Range(0, 180, low_open=True) for k in ("ideal_angle_deg", "max_view_angle_deg",
                                                     "blend_max_view_deg")},
        **{k: Range(0, low_open=True) for k in ("blend_angle_deg", "blend_depth_tol")},
        **{k: Range(0, 1) for k in ("depth_fill_max", "poisson_trim", "min_component",
                                    "backdrop_min_share")},
        "planes": Range(2), "ncc_window": Range(3, odd=True), "sgbm_block": Range(1, odd=True),
        "min_score": Range(-1, 1), "voxel_rel": Range(0, 1, low_open=True, high_open=True),
        "poisson_depth": Range(1)}


@dataclass(frozen=True)
class MeshConfig(ReconstructionConfig):
    """The `mesh` backend: the fused, vertex-coloured mesh, drawn unlit."""

    fusion: Fusion = "poisson"
    """Fusion; Poisson gave the mesh a higher held-out PSNR than TSDF (fern, default world)."""


@dataclass(frozen=True)
class PointsConfig(ReconstructionConfig):
    """The `points` backend: the fused coloured point cloud, drawn as square splats."""

    blend_sources: int = 8
    """Training images blended per rendered view (``colour: blend``; chosen with the other
    blend settings by leaving one capture out, `tools/loco_mesh.py`)."""
    point_size: float = 2.0
    """Splat side in pixels at the fused images' resolution (scaled with the output size;
    chosen on the default world's val split: RESULTS.md)."""

