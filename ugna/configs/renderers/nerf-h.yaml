# Presets of the `nerf-h` renderer: overrides of NerfHConfig (backends/nerf_h.py).
# `default` is the dataclass defaults: the CPU default (issue 17): the occupancy grid seeded
# from the `points` reconstruction of each scene's training frames (it counts against the
# 600 s; needs pycolmap, open3d and OpenCV, else the scene is fitted unseeded), tri-plane
# features into 2 x 64 MLPs, 48 + 32 samples, 1024 rays, half-resolution training, capped at
# 600 s of fitting; renders march the seeded grid with the fine network at 64 depths per ray; the histogram codes (10 bins, Embedding(1000, 5) / (1000, 2)) and the
# 4 x 64 transient head are DFNet's at every preset.
#
# `paper`: DFNet's NeRF-Hist (Chen et al., ECCV 2022): 8 x 128 MLPs with the skip at layer 4,
# PE 10 / 4, softplus density, 64 stratified + 64 importance samples, 1536 rays per step, Adam
# 5e-4 (constant), the 10-bin histogram codes and the 4 x 64 transient head. DFNet trains
# Cambridge at 1/4 resolution: import the dataset at that size (train_scale 1 here). The
# accelerations that do not change the method stay on (occupancy-grid skipping, bf16 matmuls
# where they measure faster): occupancy_grid=false precision=fp32 gives the reference
# arithmetic. For comparison on a CPU only.
paper:
  depth: 8
  width: 128
  encoding: frequency
  grid_seed: "off"
  render_samples: 0
  pos_freqs: 10
  dir_freqs: 4
  density_bias_init: 0.0
  density_activation: softplus
  coarse_samples: 64
  fine_samples: 64
  batch_rays: 1536
  lr: 5.0e-4
  lr_final: 5.0e-4
  iterations: 600000
  train_scale: 1.0
  max_seconds: 0

# `tiny`: for the conformance suite on the tiny embedded world (~28 frames of 160 x 120, two
# scenes): 400 steps of 256 rays per scene. The default's tri-plane features into 2 x 64 MLPs
# (at 128 cells: the world is small), unseeded (the reconstruction would take longer than the
# fit): on positional encoding so short a NeRF-W fit renders the streets as left-right
# symmetric blurs, which the camera-convention check cannot tell from their mirror images.
# Linear spacing, no direction frequencies and a nearly empty start, so that so short a fit
# already puts the surfaces at roughly the right depth instead of in front of each camera.
# One fitting thread: the suite must not oversubscribe the cores when other work runs beside it.
tiny:
  threads: 1
  depth: 2
  width: 64
  encoding: triplane
  plane_resolution: 128
  grid_seed: "off"
  render_samples: 0
  pos_freqs: 6
  dir_freqs: 0
  density_bias_init: -2.0
  coarse_samples: 24
  fine_samples: 16
  spacing: linear
  far_rel: 3.0
  batch_rays: 256
  iterations: 400
  lr: 5.0e-3
  lr_final: 5.0e-4
  grid_warmup: 100
  grid_every: 16
  grid_resolution: 64
  checkpoint_every: 0
  max_seconds: 0

# `quick` (`ugna train --preset quick`): the previous CPU default (`frequency`) with a 90 s fit
# (shared by the scenes), fewer samples per ray and an early occupancy grid, so that the whole
# quick pipeline stays short. Unseeded: the world's five reconstructions alone take ~150 s.
quick:
  encoding: frequency
  depth: 4
  width: 96
  grid_seed: "off"
  render_samples: 0
  max_seconds: 90
  coarse_samples: 32
  fine_samples: 16
  grid_warmup: 30

# `frequency`: the CPU default before issue 17, for comparison: NeRF's positional encoding
# (8 / 4 frequencies) into 4 x 96 MLPs, an occupancy grid learned from the coarse density only
# (the A/B against the default: RESULTS.md, issue 17).
frequency:
  encoding: frequency
  depth: 4
  width: 96
  grid_seed: "off"
  render_samples: 0
