# MixVPR presets (`ugna train --backbone mixvpr --size NAME`): overrides of RunConfig
# (ugna/vpr/config.py), whose field docstrings say what each key means.
tiny:  # tests and smoke runs: seconds on the tiny world
  model:
    trunk: {arch: small, stage: layer3, widths: [8, 16, 32, 64]}
    image_size: [48, 64]
    descriptor_dim: 64
    mixvpr: {mix_depth: 1}
  train: {epochs: 2, batch_queries: 4, negatives: 3, eval_batch: 8, num_threads: 1}
# default: the dataclass defaults - ResNet-18 cut after layer3 (256 ch, stride 16), 96x128 input,
# 4 Feature-Mixers, 256 channels x 2 rows = 512-d.
default: {}
paper:  # MixVPR's published trunk: ResNet-50 cut after layer3 (1024 ch), the paper's 224x224, 512-d
  # The published code freezes conv1..layer2 of ImageNet weights: add
  # --weights resnet50.pth --train-from layer3 when you have them.
  model:
    trunk: {arch: resnet50, stage: layer3}
    image_size: [224, 224]
  train: {margin: 0.1}  # the paper's triplet margin (from pretrained weights)
