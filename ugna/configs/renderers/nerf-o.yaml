# Presets of the `nerf-o` renderer: overrides of NerfOConfig (backends/nerf/config.py).
# `default` is the dataclass defaults: the CPU default (4 x 96 MLPs, 48 + 32 samples, 1024 rays,
# half-resolution training, occupancy grid, bf16 matmuls where they measure faster: precision
# auto), capped at 600 s of fitting.
#
# `paper`: Mildenhall et al. (ECCV 2020) as published: 8 x 256 MLPs with the skip at layer 4,
# PE 10 / 4 frequencies, 64 stratified + 128 importance samples, 4096 rays per step, Adam
# 5e-4 -> 5e-5 (exponential), ReLU density, full-resolution training. The accelerations that do
# not change the method stay on (occupancy-grid skipping of empty space, bf16 matmuls where they
# measure faster): occupancy_grid=false precision=fp32 gives the reference arithmetic. The
# published run is 200k-300k steps on a GPU; on a 2-core CPU this preset is for comparison, not
# for use.
paper:
  depth: 8
  width: 256
  pos_freqs: 10
  dir_freqs: 4
  density_bias_init: 0.0
  density_activation: relu
  coarse_samples: 64
  fine_samples: 128
  batch_rays: 4096
  lr: 5.0e-4
  lr_final: 5.0e-5
  iterations: 200000
  train_scale: 1.0
  max_seconds: 0

# `tiny`: for the conformance suite on the tiny embedded world (~28 frames of 160 x 120, two
# scenes): 150 steps of 256 rays per scene, ~20 s per fit on 2 busy cores. Lower frequencies,
# linear spacing, no direction frequencies and a nearly empty start, so that so short a fit
# already puts the surfaces at roughly the right depth instead of in front of each camera.
# One fitting thread: the suite must not oversubscribe the cores when other work runs beside it.
tiny:
  threads: 1
  depth: 4
  width: 64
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

# `quick` (`ugna train --preset quick`): the CPU default with a 90 s fit (shared by the scenes),
# fewer samples per ray and an early occupancy grid, so that the whole quick pipeline stays short.
quick:
  max_seconds: 90
  coarse_samples: 32
  fine_samples: 16
  grid_warmup: 30
