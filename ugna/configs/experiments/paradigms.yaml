# The paper's paradigm comparison (its Tables I and II in spirit) on the embedded world:
# `ugna experiment configs/experiments/paradigms.yaml --out runs/paradigms`.
# One network (MixVPR, ResNet-18 trunk from scratch), 3 seeds, the same synthetic budget for
# every paradigm (failures x K = 8 x 3 = 24 views per synthesis event), NeRF-H as the renderer
# (its default preset: fitted once, <= 10 min, cached and shared with `ugna train`).
# Reduced schedule so that the 24 runs fit in well under an hour on 2 cores: 48x64 network
# input (renders are made at that size), 4 epochs over all training queries, a 5-epoch UE.
title: Paradigms on the embedded world (MixVPR, reduced schedule, NeRF-H)
network: mixvpr
size: default
preset: default
seeds: [0, 1, 2]
base:
  model: {image_size: [48, 64]}
  train: {epochs: 4, num_threads: 1}
  synthesis: {renderer: nerf-h, renderer_preset: default, failures: 8, K: 3, M: 20}
  ue: {epochs: 5, threads: 1}
rows:  # the paper's claims first: (i) ours vs regular, (ii) ours vs ours without UE
  - {label: regular, paradigm: regular}
  - {label: ours, paradigm: ugna, synthesis: {organisation: ugna}}
  - {label: ours without UE, paradigm: ugna, synthesis: {organisation: ugna, selection: random}}
  - {label: ours-regular, paradigm: ugna, synthesis: {organisation: regular}}
  - {label: yu, paradigm: yu}
  - {label: zhou, paradigm: zhou}
  - {label: chen, paradigm: chen}
  - {label: feldmann, paradigm: feldmann}
