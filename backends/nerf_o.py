"""`nerf-o`: the original NeRF (Mildenhall et al., ECCV 2020): positional encoding, a coarse and
a fine MLP, hierarchical (stratified + importance) sampling, the sum of both networks' MSE.

Presets (``configs/renderers/nerf-o.yaml``): ``paper`` is the published recipe — 8 x 256 MLPs,
PE 10 / 4, 64 + 128 samples, 4096 rays per step, Adam 5e-4 -> 5e-5, ReLU density — for a GPU;
``default`` (the `NerfConfig` defaults) is the same method sized for a 2-core CPU; ``tiny`` is
for the conformance suite. Every preset keeps the method; only sizes and the shared
accelerations (occupancy grid, bf16 matmuls where measured faster) differ. Renders ignore the
appearance (NeRF-O has no appearance control) and return z-depth. Differences from the
reference code, stated: world-space sampling linear in inverse depth instead of NDC for forward-facing (LLFF) captures
(so that views facing other ways render too), linear in depth elsewhere; OpenCV camera axes
throughout (`backends.nerf.rays`); the CPU default starts from a nearly empty density
(`NerfConfig.density_bias_init`), the ``paper`` preset from PyTorch's initialisation.
"""
from __future__ import annotations

from dataclasses import dataclass

from backends.nerf.config import NerfConfig
from backends.nerf.renderer import NerfRendererBase
from ugna.render import RendererSpec


@dataclass(frozen=True)
class NerfOConfig(NerfConfig):
    """NeRF-O has no settings beyond the shared `NerfConfig` ones."""


class NerfORenderer(NerfRendererBase):
    spec = RendererSpec(
        name="nerf-o",
        description="NeRF (Mildenhall et al.): coarse + fine MLPs, hierarchical sampling; CPU-sized default",
        config=NerfOConfig, requires=("torch",), depth=True, appearance=False)
