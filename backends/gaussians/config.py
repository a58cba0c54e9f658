"""`GaussiansConfig`: every knob of the `gaussians` backend, each default once on its field.

The defaults are a **CPU default**: training images at their stored size (longest side up to
1024 px), the paper's learning rates and L1 + D-SSIM loss, and its densification schedule
compressed to a short fit (Kerbl et al. 2023 densify every 100 of 15 000 iterations and reset
opacity every 3 000; here the same steps over 3 000 iterations) under a wall-clock cap, with
the compiled CPU rasteriser (`native`). No torch here: the class is read by ``ugna renderers``
without loading the backend.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import ClassVar, Literal

from backends.common.sfm import SparseSettings
from ugna.presets import Range, require

Background = Literal["mean", "black"]
InitPoints = Literal["sparse", "random"]
RasterBackend = Literal["auto", "native", "torch", "gsplat"]
TileSize = Literal[8, 16, 32]


@dataclass(frozen=True)
class GaussiansConfig(SparseSettings):
    """Initialisation (the sparse one: `SparseSettings`), optimisation, densification and
    rasterisation of one 3DGS fit."""

    # -- runtime ---------------------------------------------------------------------------
    threads: int = 0
    """CPU threads of the compiled rasteriser and of torch while fitting and rendering (0 =
    every core this process may use; 2 beat 1 by 1.2x in training iterations/s on fern on a
    2-core machine, RESULTS.md). With more than one thread a fit is still reproducible: each
    thread's share of the tiles is fixed and their gradients are summed in a fixed order."""
    seed: int = 0
    """Seed of initialisation, view order and densification (same seed, same data: same fit)."""
    backend: RasterBackend = "auto"
    """Rasteriser: our compiled CPU one (native; built by tools/setup.sh, else on first use),
    our plain-PyTorch reference (torch, any device), gsplat's CUDA one, or auto (gsplat when
    the renderer runs on a CUDA device, `--device`, and gsplat is installed; else native on
    the CPU, falling back to torch with one warning line where it cannot be built)."""
    # -- initialisation ----------------------------------------------------------------------
    init_points: InitPoints = "sparse"
    """Initial means: the store's sparse points else pycolmap's known-pose triangulation of the
    training frames (sparse), or uniform in the cameras' bounding box (random)."""
    max_init_points: int = 20000
    """At most this many initial Gaussians (a seeded random subset of the points)."""
    random_points: int = 4000
    """Initial Gaussians of the random initialisation (also the fallback when too few points)."""
    init_opacity: float = 0.1
    """Opacity of every initial Gaussian."""
    # -- representation ----------------------------------------------------------------------
    sh_degree: int = 3
    """Highest spherical-harmonics degree of the view-dependent colour (0 = diffuse)."""
    sh_increase_every: int = 500
    """Raise the active SH degree by one every this many iterations (paper: 1000)."""
    # -- optimisation ------------------------------------------------------------------------
    iterations: int = 3000
    """Optimisation steps, one training image each (the fit also stops at max_seconds)."""
    max_seconds: float = 540.0
    """Wall-clock cap of the fit in seconds (0 = none; with a cap a fit is not bit-reproducible)."""
    train_max_size: int = 1024
    """Longest side (pixels) of the training images: larger ones are downscaled (INTER_AREA),
    smaller ones are used as stored (fern, fox, dino: native); 0 = always as stored."""
    lr_means: float = 1.6e-4
    """Initial learning rate of the means, times the scene extent (paper)."""
    lr_means_final: float = 1.6e-6
    """Final learning rate of the means (log-linear decay over the iterations), times extent."""
    lr_sh_dc: float = 2.5e-3
    """Learning rate of the degree-0 SH coefficients (paper)."""
    lr_sh_rest: float = 1.25e-4
    """Learning rate of the higher SH coefficients (paper: lr_sh_dc / 20)."""
    lr_opacity: float = 0.05
    """Learning rate of the opacity logits (paper)."""
    lr_scales: float = 5e-3
    """Learning rate of the log-scales (paper)."""
    lr_quats: float = 1e-3
    """Learning rate of the rotation quaternions (paper)."""
    ssim_weight: float = 0.2
    """lambda of the loss (1 - lambda) L1 + lambda D-SSIM (paper: 0.2)."""
    # -- densification -------------------------------------------------------------------------
    densify_from: int = 100
    """First iteration of densification (paper: 500)."""
    densify_until: int = 1500
    """Last iteration of densification (paper: 15 000)."""
    densify_every: int = 100
    """Clone / split / prune every this many iterations (paper: 100)."""
    densify_grad: float = 2e-4
    """Mean view-space gradient norm (NDC units, as in the paper) above which a Gaussian is
    cloned (small) or split (large)."""
    percent_dense: float = 0.01
    """Gaussians larger than this fraction of the scene extent are split, smaller ones cloned."""
    opacity_reset_every: int = 1000
    """Reset all opacities to at most 0.01 every this many iterations (0 = never; paper: 3000)."""
    prune_opacity: float = 0.005
    """Prune Gaussians whose opacity fell below this (paper)."""
    prune_extent: float = 0.1
    """Prune Gaussians larger than this fraction of the scene extent at every densification
    (the paper starts this after the first opacity reset; short fits may have none)."""
    max_gaussians: int = 100000
    """Densification stops adding Gaussians beyond this many per scene (bounds CPU time and
    render ms; chosen on validation views, leaving one capture out: RESULTS.md)."""
    # -- appearance ----------------------------------------------------------------------------
    appearance: bool = True
    """Learn a per-training-image affine colour transform (3x3 + bias) and reuse it at render."""
    lr_appearance: float = 1e-3
    """Learning rate of the appearance transforms."""
    appearance_match_rmse: float = 0.03
    """A query image whose 16x16 thumbnail is within this RMSE of a training image's (0-1
    colours) takes that image's transform; else its session's mean transform; else identity."""
    # -- rasterisation ---------------------------------------------------------------------
    tile_size: TileSize = 8
    """Side of the screen tiles Gaussians are binned into, pixels (the faster of 8 and 16:
    RESULTS.md)."""
    chunk: int = 32
    """Gaussians composited per tile in the first pass (depth order; later passes double, up
    to 4x); a tile stops when all its pixels saturate."""
    eps2d: float = 0.3
    """Screen-space low-pass filter added to each projected covariance, pixels^2 (paper)."""
    near_plane: float = 0.01
    """Gaussians nearer than this camera depth (world units) are culled."""
    background: Background = "mean"
    """Colour behind the Gaussians: the mean training-image colour or black."""
    depth_min_alpha: float = 0.5
    """Depth output is 0 (nothing hit) where the accumulated opacity is below this."""

    RANGES: ClassVar[dict[str, Range]] = {
        **{k: Range(0) for k in ("threads", "seed", "max_seconds", "densify_from", "densify_until",
                                 "opacity_reset_every", "prune_opacity", "prune_extent",
                                 "densify_grad", "percent_dense", "eps2d", "near_plane")},
        **SparseSettings.RANGES,
        **{k: Range(1) for k in ("iterations", "sh_increase_every", "densify_every", "chunk",
                                 "max_init_points", "random_points")},
        **{k: Range(0, low_open=True) for k in ("lr_means", "lr_means_final", "lr_sh_dc",
                                                "lr_sh_rest", "lr_opacity", "lr_scales",
                                                "lr_quats", "lr_appearance")},
        "sh_degree": Range(0, 3), "train_max_size": Range(8, zero=True),
        "init_opacity": Range(0, 1, low_open=True, high_open=True),
        "ssim_weight": Range(0, 1), "appearance_match_rmse": Range(0),
        "depth_min_alpha": Range(0, 1)}

    def validate(self) -> None:
        """Rules across fields (each field's own bounds are its `RANGES`)."""
        require(self.densify_from <= self.densify_until, "densify_from must be <= densify_until",
                type(self).__name__)
        require(self.max_gaussians >= self.random_points, "max_gaussians must be >= random_points",
                type(self).__name__)

    def cpu_threads(self) -> int:
        """`threads`, with 0 resolved to the cores this process may use."""
        if self.threads:
            return self.threads
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # not Linux
            return max(1, os.cpu_count() or 1)
