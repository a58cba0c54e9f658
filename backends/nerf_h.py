"""`nerf-h`: DFNet's histogram-assisted NeRF-W ("NeRF-Hist", Chen et al., ECCV 2022), which
handles lighting that changes between capture sessions.

Recipe (DFNet's released configuration, as the project's reference notes record it): the coarse network is a static NeRF; the fine
network's colour branch also takes a 50-d appearance code, and a transient head on
[trunk feature, 20-d transient code] gives transient density, colour and uncertainty beta
(beta_min added after compositing). Both codes come from the image's 10-bin luminance
histogram (rounded integer percentages, each indexing shared ``Embedding(1000, 5)`` and
``Embedding(1000, 2)`` tables; `backends.nerf.appearance`). Loss: NeRF-W's
``0.5 MSE(coarse) + mean(|c - c_hat|^2 / 2 beta^2) + 3 + mean(log beta) + 0.01 mean(sigma_t)``.

`render(cameras, appearance)`: the appearance code comes from the histogram of
``appearance.image`` (in the UGNA loop: the failing query image, so the synthetic view has
its lighting); without an image, the mean code of the training frames. Addition to DFNet: an
image of a session the fit has no frames of (another time of day: codes learned from two or
three lightings do not extrapolate to it) takes the code of the training frame it resembles
most in structure, and the render is moved from that frame's colours to the image's
(`backends.common.lighting`). **Renders are the
static scene** — the static field with that appearance code, no transient head — because
they are used as augmentation; DFNet's released renderer returns the static + transient
composite at test time. Depth is the static field's z-depth.

Presets (``configs/renderers/nerf-h.yaml``): ``paper`` = DFNet's sizes (8 x 128, 64 + 64
samples, 1536 rays, Adam 5e-4); ``default`` = the CPU size (seeded occupancy grid, tri-plane
encoding, 2 x 64 MLPs, renders that march the grid); ``frequency`` = the previous CPU default (positional encoding, 4 x 96,
unseeded grid); ``tiny`` for the tests.
Addition to DFNet, stated in `backends.nerf.appearance`: unused embedding rows are filled by
interpolation after training, so that unseen histogram values map to known appearances.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from backends.nerf.config import Encoding, GridSeed, NerfConfig
from backends.nerf.renderer import NerfRendererBase
from ugna.presets import Range
from ugna.render import Appearance, RendererSpec


@dataclass(frozen=True)
class NerfHConfig(NerfConfig):
    """`NerfConfig` plus DFNet's histogram codes and NeRF-W's transient head and loss.

    NeRF-H's CPU default differs from NeRF-O's in how it samples and encodes, not in the model
    (chosen on validation views of several captures, never on test views; RESULTS.md): the
    occupancy grid is seeded from the `points` reconstruction, positions are encoded by
    tri-plane features into a 2 x 64 MLP, and renders march the grid with the fine network
    alone. The ``frequency`` preset is the previous default."""

    depth: int = 2
    """Layers of the density trunk (a small MLP suffices on tri-plane features)."""
    width: int = 64
    """Width of the trunk layers."""
    encoding: Encoding = "triplane"
    """Position encoding (see `NerfConfig.encoding`)."""
    grid_seed: GridSeed = "points"
    """Seed the occupancy grid from the `points` reconstruction (see `NerfConfig.grid_seed`);
    a scene the reconstruction cannot handle is fitted unseeded."""
    render_samples: int = 64
    """Renders march the seeded grid with the fine network at this many depths per ray
    (see `NerfConfig.render_samples`; 0 = coarse + fine as in training)."""

    histogram_bins: int = 10
    """Luminance histogram bins (DFNet: 10)."""
    vocab: int = 1000
    """Rows of each embedding table, indexed by a bin's percentage (DFNet: 1000)."""
    app_per_bin: int = 5
    """Appearance code width per bin (DFNet: 5 -> 50-d)."""
    transient_per_bin: int = 2
    """Transient code width per bin (DFNet: 2 -> 20-d)."""
    transient_depth: int = 4
    """Layers of the transient head (DFNet: 4)."""
    transient_width: int = 64
    """Width of the transient head (DFNet: 64)."""
    beta_min: float = 0.1
    """Minimum uncertainty, added after compositing beta (NeRF-W: 0.1)."""
    transient_weight: float = 0.01
    """Weight of the mean transient density in the loss (NeRF-W lambda_u: 0.01)."""

    RANGES: ClassVar[dict[str, Range]] = {
        **NerfConfig.RANGES,
        **{k: Range(1) for k in ("histogram_bins", "app_per_bin", "transient_per_bin",
                                 "transient_depth")},
        "vocab": Range(100, low_open=True),  # a bin's percentage (0-100) indexes the tables
        "transient_width": Range(4), "beta_min": Range(0, low_open=True),
        "transient_weight": Range(0)}


class NerfHRenderer(NerfRendererBase):
    spec = RendererSpec(
        name="nerf-h",
        description="DFNet's histogram-assisted NeRF-W: appearance from the image's luminance "
                    "histogram, transient head; renders the static scene; CPU-sized default",
        config=NerfHConfig, requires=("torch",), depth=True, appearance=True)

    def histogram_spec(self):
        from backends.nerf.model import HistogramSpec

        c = self.config
        return HistogramSpec(c.histogram_bins, c.vocab, c.app_per_bin, c.transient_per_bin,
                             c.transient_depth, c.transient_width)

    def recipe(self):
        from backends.nerf.train import Recipe

        return Recipe(nerfw=True, beta_min=self.config.beta_min,
                      transient_weight=self.config.transient_weight)

    def finish_scene(self, model, rays) -> None:
        """Infill unused embedding rows, then store the training frames' mean appearance code."""
        import torch

        idx = model.codes.indices(rays.histograms)  # [F, bins]
        model.codes.infill_unused(idx)
        with torch.no_grad():
            model.mean_app.copy_(model.codes(idx)[0].mean(dim=0))

    def training_frames(self, group: list, images: list, rays):
        """The training frames' sessions, histograms and `Lighting` (for unseen sessions)."""
        from backends.common.lighting import Lighting
        from backends.nerf.renderer import TrainingFrames

        return TrainingFrames([f.session for f in group], np.asarray(rays.histograms),
                              Lighting.of(images))

    def unseen_match(self, scene, appearance: Appearance | None) -> int | None:
        """With an appearance image of a session this scene has no training frames of (or of
        no named session): the training frame it resembles most (`Lighting.match`), whose
        code the render takes before `finish_image` moves it to the image's lighting; None
        otherwise (the image's own histogram picks the code, as DFNet does)."""
        frames = scene.frames
        if (appearance is None or appearance.image is None or frames is None
                or appearance.session in frames.sessions):
            return None
        return frames.lighting.match(appearance.image)

    def appearance_code(self, scene, appearance: Appearance | None):
        import torch

        from backends.nerf.appearance import luminance_histogram

        model = scene.model
        if appearance is None or appearance.image is None:
            return model.mean_app
        k = self.unseen_match(scene, appearance)
        hist = (scene.frames.histograms[k] if k is not None
                else luminance_histogram(appearance.image, self.config.histogram_bins))
        with torch.no_grad():
            return model.codes(model.codes.indices(np.asarray(hist)[None]))[0][0]

    def finish_image(self, scene, image, appearance: Appearance | None):
        """An unseen session's lighting: the render, drawn in the matched training frame's
        code, moved from that frame's colours to the appearance image's
        (`backends.common.lighting`)."""
        k = self.unseen_match(scene, appearance)
        if k is None:
            return image
        return scene.frames.lighting.transfer(image, appearance.image, k)
