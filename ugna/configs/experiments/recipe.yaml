# How the training recipe was chosen (issue 29, RESULTS.md "Runs a user can trust"): `regular`
# on a held-out world, 5 seeds per variant, the test R@1 spread over seeds beside its mean.
#   ugna data synth runs/world1 --seed 1
#   ugna experiment recipe --data runs/world1 --out runs/recipe-world1 --jobs 2
# The convergence schedule of `claims`; rows spell out the margin, so the spec stays the same
# whatever the default is.
title: "Recipe variants: regular, seed-to-seed spread (MixVPR, 48x64)"
network: mixvpr
size: default
preset: default
seeds: [0, 1, 2, 3, 4]
base:
  model: {image_size: [48, 64]}
  train: {epochs: 60, patience: 10, num_threads: 1}
rows:
  - {label: margin 0.1, paradigm: regular, train: {margin: 0.1}}
  - {label: margin 0.1 lr 1e-4, paradigm: regular, train: {margin: 0.1, lr: 1.0e-4}}
  - {label: margin 0.1 lr 3e-5, paradigm: regular, train: {margin: 0.1, lr: 3.0e-5}}
  - {label: margin 0.1 decay 0.9, paradigm: regular, train: {margin: 0.1, lr_gamma: 0.9}}
  - {label: margin 0.1 average 0.5, paradigm: regular, train: {margin: 0.1, average: 0.5}}
  - {label: margin 0.1 average 0.8, paradigm: regular, train: {margin: 0.1, average: 0.8}}
  - {label: margin 0.2, paradigm: regular, train: {margin: 0.2}}
  - {label: margin 0.3, paradigm: regular, train: {margin: 0.3}}
  - {label: margin 0.3 average 0.8, paradigm: regular, train: {margin: 0.3, average: 0.8}}
  - {label: margin 0.5, paradigm: regular, train: {margin: 0.5}}
  - {label: margin 1.0, paradigm: regular, train: {margin: 1.0}}
  # ours (oracle, the claims' synthesis settings) at the default and the largest margin: does
  # its lead over regular hold when regular's training signal no longer dies by epoch 3?
  - {label: ours margin 0.2, paradigm: ugna, train: {margin: 0.2}, ue: {epochs: 5, threads: 1},
     synthesis: {renderer: oracle, renderer_preset: default, organisation: ugna, failures: 20,
                 K: 3, M: 20}}
  - {label: ours margin 1.0, paradigm: ugna, train: {margin: 1.0}, ue: {epochs: 5, threads: 1},
     synthesis: {renderer: oracle, renderer_preset: default, organisation: ugna, failures: 20,
                 K: 3, M: 20}}
comparisons:
  - [margin 0.2, margin 0.1]
  - [margin 0.3, margin 0.1]
  - [margin 1.0, margin 0.2]
  - [ours margin 0.2, margin 0.2]
  - [ours margin 1.0, margin 1.0]
  - [ours margin 1.0, ours margin 0.2]
