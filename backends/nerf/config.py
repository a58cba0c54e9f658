"""`NerfConfig`: the knobs `nerf-o` and `nerf-h` share, each default once on its field.

The defaults are the **CPU default** (small MLPs, few samples, reduced training resolution,
occupancy grid, bf16 matmuls where they measure faster, a 10-minute cap): a faithful NeRF at
an honest size for a 2-core CPU. The published sizes are the ``paper`` presets in
``configs/renderers/nerf-o.yaml`` / ``nerf-h.yaml``. No torch here: the class is read by
``ugna renderers`` without loading the backend.
"""
from __future__ import annotations

from functools import partial

from dataclasses import dataclass
from typing import ClassVar, Literal

from ugna.presets import Range, require

Spacing = Literal["auto", "linear", "disparity"]
DensityActivation = Literal["softplus", "relu"]
Encoding = Literal["frequency", "triplane"]
GridSeed = Literal["off", "points"]
Precision = Literal["auto", "fp32", "bf16"]


@dataclass(frozen=True)
class NerfConfig:
    """Network, sampling, training and acceleration settings of one NeRF fit."""

    # -- network ---------------------------------------------------------------------------
    depth: int = 4
    """Layers of the density trunk; the encoded input re-joins after depth // 2 (paper: 8)."""
    width: int = 96
    """Width of the trunk layers; the colour branch has width // 2 (paper: 256)."""
    pos_freqs: int = 8
    """Positional-encoding frequencies of the 3-D position (paper: 10 -> 63-d). With the
    scene's unit of length = its typical viewing depth, 8 already resolves about a pixel of a
    256-pixel-wide training image at that depth; higher ones mostly fit noise on a short fit."""
    encoding: Encoding = "frequency"
    """Position encoding: NeRF's positional encoding (`pos_freqs`), or learned tri-plane
    features over the scene's content box (`plane_*`; a small MLP suffices on top)."""
    plane_resolution: int = 256
    """Tri-plane encoding: cells per side of the finest plane (coarser levels halve it)."""
    plane_levels: int = 3
    """Tri-plane encoding: resolution levels."""
    plane_features: int = 8
    """Tri-plane encoding: feature channels per plane and level."""
    plane_lr_scale: float = 10.0
    """Tri-plane encoding: the planes' learning rate is this times `lr` (and decays with it)."""
    dir_freqs: int = 4
    """Positional-encoding frequencies of the viewing direction (paper: 4 -> 27-d)."""
    density_activation: DensityActivation = "softplus"
    """Density non-linearity: softplus (DFNet) or relu (Mildenhall et al.)."""
    density_bias_init: float = -2.0
    """Initial bias of the density output (0 = PyTorch's default initialisation). Negative
    starts from nearly empty space (softplus(-2) = 0.13 per unit length), so that early
    gradients reach every depth of a ray instead of piling colour onto a sheet just in front
    of each camera, and the occupancy grid can skip free space early."""
    # -- sampling ----------------------------------------------------------------------------
    coarse_samples: int = 48
    """Stratified samples per ray for the coarse network (paper: 64)."""
    fine_samples: int = 32
    """Importance samples per ray added for the fine network (paper: 128)."""
    render_samples: int = 0
    """Rendering: 0 = as in training, coarse network then importance samples for the fine one;
    N > 0 = the fine network alone at N stratified depths, only those the occupancy grid keeps,
    front to back with early ray termination (a seeded grid takes the coarse network's place
    as the proposal; unseeded, the grid's learned bits do; without a grid, or before an
    unseeded one is active, renders use coarse + fine)."""
    spacing: Spacing = "auto"
    """Stratified spacing: linear in depth, linear in inverse depth, or auto: inverse depth for
    scenes bounded by LLFF depth bounds (forward-facing captures, where the reference code
    samples linearly in NDC, i.e. in inverse depth) and linear in depth otherwise."""
    density_noise: float = 0.0
    """Std of the noise added to the raw density while training (Mildenhall et al.: 1 on LLFF)."""
    near: float = 0.0
    """Near bound in world units (0 = from the data: sparse points, LLFF bounds, else near_rel)."""
    far: float = 0.0
    """Far bound in world units (0 = from the data: sparse points, LLFF bounds, else far_rel)."""
    near_rel: float = 0.05
    """Without points or bounds: near = near_rel x the radius of the camera positions."""
    far_rel: float = 3.0
    """Without points or bounds: far = far_rel x the radius of the camera positions."""
    # -- training ----------------------------------------------------------------------------
    iterations: int = 6000
    """Optimiser steps per scene (one NeRF per scene of the dataset)."""
    batch_rays: int = 1024
    """Rays per optimiser step (paper: 4096)."""
    train_chunk_rays: int = 1024
    """Rays per forward/backward pass inside one step (gradients accumulate over the batch).
    Same step either way, up to float rounding; one 1024-ray pass splits better over 2 threads
    than four of 256 (see `threads`)."""
    lr: float = 2e-3
    """Adam learning rate at the start."""
    lr_final: float = 1e-4
    """Learning rate at the end (exponential decay; paper: 5e-4 -> 5e-5)."""
    train_scale: float = 0.5
    """Training images are downscaled by this factor (area filter); renders are at any size."""
    max_seconds: float = 600.0
    """Wall-clock cap on a whole fit, shared by the scenes in proportion to their frames; the
    schedule follows the larger of step and time progress (0 = none; a capped fit is not
    bit-reproducible). Default: 10 minutes, so `ugna train` with a NeRF stays within half an
    hour on a 2-core CPU."""
    seed: int = 0
    """Seed of the run's torch generator (initialisation, ray batches, stratification)."""
    threads: int = 2
    """Torch CPU threads while fitting (fixed, for reproducible numbers on one machine; the
    ``tiny`` preset of the tests keeps 1 so that the suite does not oversubscribe the cores)."""
    render_threads: int = 0
    """Torch CPU threads while rendering; 0 = the caller's current torch thread count (in
    `ugna train`: the run's ``train.num_threads``). Renders are reproducible for a fixed count."""
    checkpoint_every: int = 500
    """Write a resumable checkpoint every this many steps (0 = only at the end of a scene)."""
    # -- acceleration (keeps the method) -----------------------------------------------------
    occupancy_grid: bool = True
    """Skip samples in empty cells of an occupancy grid fitted to the coarse density."""
    grid_resolution: int = 128
    """Cells along the longest side of the scene box (others in proportion)."""
    grid_warmup: int = 100
    """Steps before the grid starts skipping samples (it is all-occupied until then)."""
    grid_every: int = 32
    """Steps between grid updates."""
    grid_threshold: float = 0.01
    """A cell is empty when its opacity over one cell length is below this."""
    grid_seed: GridSeed = "off"
    """Seed the occupancy grid from a reconstruction of the training frames before the first
    step (``points``: the `points` backend's fused cloud at its `grid_seed_preset`; needs
    pycolmap, open3d and OpenCV): only cells within `grid_seed_dilate` cells of the
    reconstructed surface are sampled, and a ray that meets none of them (sky, a surface the
    stereo missed) samples its whole range. The reconstruction's time counts against
    `max_seconds`."""
    grid_seed_preset: str = "small"
    """Preset of the `points` reconstruction that seeds the grid."""
    grid_seed_dilate: int = 2
    """Cells of dilation around the reconstructed points."""
    precision: Precision = "auto"
    """Arithmetic of the MLPs on the fast path; encodings and compositing stay fp32. ``auto``:
    measured once per machine and network, bf16 where it is the faster there, separately for
    rendering and training (`backends.nerf.precision`; cached in the ugna cache directory);
    ``fp32`` / ``bf16``: that arithmetic. The environment variable ``UGNA_PRECISION=fp32|bf16|
    auto`` overrides this for every NeRF. On CUDA, auto and bf16 mean the device's autocast
    dtype. A saved config's former ``bf16: true / false`` reads as auto / fp32."""
    chunk_rays: int = 1024
    """Rays per batch when rendering whole images (small enough that a batch's activations
    stay in a CPU's L3 cache; RESULTS.md has the A/B)."""

    RANGES: ClassVar[dict[str, Range]] = {
        **{k: Range(0) for k in ("pos_freqs", "dir_freqs", "fine_samples", "render_samples",
                                 "near", "far", "density_noise", "max_seconds", "seed",
                                 "render_threads", "checkpoint_every", "grid_warmup",
                                 "grid_seed_dilate")},
        **{k: Range(1) for k in ("plane_levels", "plane_features", "iterations", "batch_rays",
                                 "train_chunk_rays", "threads", "grid_every", "chunk_rays")},
        **{k: Range(0, low_open=True) for k in ("plane_lr_scale", "lr", "lr_final", "near_rel")},
        "depth": Range(2), "width": Range(8), "plane_resolution": Range(4),
        "coarse_samples": Range(2), "train_scale": Range(0, 1, low_open=True),
        "grid_resolution": Range(8), "grid_threshold": Range(0, 1, low_open=True, high_open=True)}

    def validate(self) -> None:
        """Rules across fields (each field's own bounds are its `RANGES`)."""
        check(not (self.near and self.far) or self.near < self.far, "near must be below far")
        check(self.near_rel < self.far_rel, "near_rel must be below far_rel")
        check(self.grid_seed == "off" or self.occupancy_grid,
              "grid_seed needs occupancy_grid: true")


def current_keys(plain: dict) -> dict:
    """A saved NeRF config (plain mapping) in today's keys: the former ``bf16: bool`` request
    becomes `precision` (true -> auto, false -> fp32)."""
    if "bf16" not in plain:
        return plain
    out = {k: v for k, v in plain.items() if k != "bf16"}
    out.setdefault("precision", "auto" if plain["bf16"] else "fp32")
    return out


check = partial(require, family="NeRF config")
