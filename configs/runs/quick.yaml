# Run preset `quick` (`ugna train --preset quick`): the same run, smaller and faster - fewer
# epochs, a random subset of the training queries each epoch.
train:
  epochs: 3
  queries_per_epoch: 60
