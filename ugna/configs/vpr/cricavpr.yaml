# CricaVPR presets (`ugna train --backbone cricavpr --size NAME`): overrides of RunConfig
# (ugna/vpr/config.py), whose field docstrings say what each key means. No DINOv2 here: the
# 14-token pooling and the cross-image encoder sit on a CNN trunk (see ugna/vpr/aggregators.py).
tiny:  # tests and smoke runs: seconds on the tiny world
  model:
    trunk: {arch: small, stage: layer3, widths: [8, 16, 32, 64]}
    image_size: [48, 64]
    descriptor_dim: 64
    cricavpr: {d_model: 32, heads: 2, layers: 1, ffn: 64}
  train: {epochs: 2, batch_queries: 4, negatives: 3, eval_batch: 8, num_threads: 1}
# default: the dataclass defaults - ResNet-18 cut after layer3 (256 ch = d_model), 96x128 input,
# a 2-layer cross-image encoder (8 heads, FFN 1024), 14 x 256 -> 512-d.
default: {}
paper:  # the published encoder (d_model 768, 16 heads, FFN 2048, 2 layers) at 224x224 on a
  # ResNet-50 cut after layer3 (1024 ch, a 14x14 map like DINOv2's 16x16 patch grid), 512-d
  model:
    trunk: {arch: resnet50, stage: layer3}
    image_size: [224, 224]
    cricavpr: {d_model: 768, heads: 16, ffn: 2048}
  train: {margin: 0.1}  # the paper's triplet margin (from pretrained weights)
