# EigenPlaces presets (`ugna train --backbone eigenplaces --size NAME`): overrides of RunConfig
# (ugna/vpr/config.py), whose field docstrings say what each key means.
tiny:  # tests and smoke runs: seconds on the tiny world
  model:
    trunk: {arch: small, stage: layer4, widths: [8, 16, 32, 64]}
    image_size: [48, 64]
    descriptor_dim: 64
  train: {epochs: 2, batch_queries: 4, negatives: 3, eval_batch: 8, num_threads: 1}
default:  # EigenPlaces' ResNet-18 / 512-d variant: the whole trunk (layer4, 512 ch, stride 32)
  model:
    trunk: {arch: resnet18, stage: layer4}
paper:  # ResNet-50 to layer4 (2048 ch) -> GeM -> FC 512, at the paper's 224x224
  # The published code trains from ImageNet weights: add --weights resnet50.pth (and
  # --train-from layer2 to freeze the stem and layer1 as it does) when you have them.
  model:
    trunk: {arch: resnet50, stage: layer4}
    image_size: [224, 224]
  train: {margin: 0.1}  # the paper's triplet margin (from pretrained weights)
