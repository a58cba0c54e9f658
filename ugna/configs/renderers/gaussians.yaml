# Presets of the `gaussians` renderer: overrides of GaussiansConfig (backends/gaussians/config.py).
# `default` is the dataclass defaults (CPU: training images at their stored size up to 1024 px,
# 3000 iterations, at most 100k Gaussians, 9-min cap, the compiled rasteriser).
# `tiny`: 64-px training images, 150 iterations and SH degree 1, so that fitting the tiny
# embedded world (~30 train frames, 2 scenes) takes seconds; no wall-clock cap, so a refit
# reproduces the fit exactly (the conformance suite checks it).
tiny:
  threads: 1
  sparse_max_size: 160
  max_features: 1024
  train_max_size: 64
  iterations: 150
  max_seconds: 0
  sh_degree: 1
  sh_increase_every: 50
  densify_from: 30
  densify_until: 120
  densify_every: 30
  opacity_reset_every: 0
  max_gaussians: 8000
# `quick` (`ugna train --preset quick`): 96-px training images, 600 iterations, 90 s cap.
quick:
  sparse_max_size: 320
  max_features: 2048
  train_max_size: 96
  iterations: 600
  max_seconds: 90
  sh_degree: 2
  sh_increase_every: 200
  densify_from: 50
  densify_until: 450
  densify_every: 50
  opacity_reset_every: 0
  max_gaussians: 20000
