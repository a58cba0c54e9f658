# Run preset `quick` (`ugna train --preset quick`): the same pipeline, smaller and faster -
# fewer epochs, a random subset of the training queries each epoch, half-size network input
# (renders are made at the network's input size, so they cost a quarter), the renderer's
# `quick` preset (NeRF: a short fit), fewer failures per epoch and a short UE training.
model:
  image_size: [48, 64]
train:
  epochs: 3
  queries_per_epoch: 60
synthesis:
  renderer_preset: quick
  failures: 8
ue:
  epochs: 3
