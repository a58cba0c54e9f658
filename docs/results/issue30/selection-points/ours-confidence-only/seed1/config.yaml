schema_version: 1
paradigm: ugna
data: /root/.cache/ugna/world-default-seed0
seed: 1
model:
  network: mixvpr
  trunk:
    arch: resnet18
    stage: layer3
    weights: null
    train_from: stem
    widths:
    - 32
    - 64
    - 128
    - 256
  image_size:
  - 48
  - 64
  descriptor_dim: 512
  mixvpr:
    mix_depth: 4
    mlp_ratio: 1.0
    out_rows: 2
  eigenplaces:
    gem_p: 3.0
  cricavpr:
    d_model: 256
    heads: 8
    layers: 2
    ffn: 1024
    dropout: 0.1
    gem_p: 3.0
train:
  epochs: 60
  batch_queries: 8
  negatives: 10
  margin: 0.2
  lr: 0.0003
  weight_decay: 0.001
  lr_gamma: 0.99
  patience: 10
  average: 0.0
  queries_per_epoch: 0
  eval_batch: 32
  num_threads: 1
  rank_threads: 0
  device: auto
  time_limit_min: 0.0
synthesis:
  renderer: points
  renderer_preset: default
  renderer_dir: ''
  organisation: ugna
  failures: 20
  M: 20
  K: 3
  selection: confidence
  confidence_weight: 1.0
  retain: false
  ue_epoch: 1
  candidates:
    lateral: 0.4
    forward: 0.4
    vertical: 0.02
    yaw_deg: 45.0
    pitch_deg: 3.0
    roll_deg: 2.0
    max_from_train: 0.5
ue:
  references: 5
  rotation_weight: 0.25
  plane_depth: 0.0
  depth_fallback: 2.5
  scene_scale: 0.0
  far_references: 0.25
  pe_frequencies: 6
  feat_width: 128
  image_feature_width: 256
  out_width: 256
  dropout: 0.2
  logvar_clamp: 5.0
  eps: 0.0001
  train_from: last
  epochs: 5
  batch_size: 16
  lr: 0.001
  lr_gamma: 0.999
  colour_jitter: 0.1
  label_batch: 32
  uncertainty: delta
  mc_samples: 100
  score_batch: 256
  seed: 0
  threads: 1
