# Presets of the `mesh` renderer: overrides of MeshConfig (backends/mesh/config.py).
# `default` is the dataclass defaults. `tiny`: small images, few features and planes, so that
# fitting the tiny embedded world (~30 train frames, 2 scenes) takes seconds; TSDF, because
# Poisson closes such sparse, small depth maps into blobs around the cameras.
tiny: &tiny
  sparse_max_size: 160
  max_features: 1024
  dense_max_size: 128
  neighbours: 2
  planes: 24
  ncc_window: 5
  voxel_rel: 0.01
  fusion: tsdf
# `quick` (`ugna train --preset quick`): the tiny reconstruction settings, for a fast run.
quick: *tiny
# `small`: real captures of a few dozen frames in well under a minute on 2 cores (the tests'
# dino and fox fits at half resolution); default fusion and splat size.
small:
  sparse_max_size: 320
  max_features: 2000
  dense_max_size: 240
  neighbours: 3
  planes: 32
  ncc_window: 5
