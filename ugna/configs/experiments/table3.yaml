# The paper's Table III on the embedded world: the number M of candidate poses sampled around
# each failing query (the UE ranks them, the top K = 3 are rendered); M = 0 adds no synthetic
# view at all (the paper: "regular").
#   ugna experiment table3 --out runs/table3 [--renderer NAME]
# The convergence schedule of `claims`; the oracle unless --renderer swaps it.
title: "Table III: candidate poses per failure, M (MixVPR)"
network: mixvpr
size: default
preset: default
seeds: [0, 1, 2]
base:
  model: {image_size: [48, 64]}
  train: {epochs: 60, patience: 10, num_threads: 1}
  synthesis: {renderer: oracle, renderer_preset: default, failures: 20, K: 3, organisation: ugna}
  ue: {epochs: 5, threads: 1}
rows:
  - {label: M=0, paradigm: regular, synthesis: {organisation: regular}}
  - {label: M=10, paradigm: ugna, synthesis: {M: 10}}
  - {label: M=20, paradigm: ugna, synthesis: {M: 20}}
  - {label: M=30, paradigm: ugna, synthesis: {M: 30}}
comparisons:
  - [M=10, M=0]
  - [M=20, M=0]
  - [M=30, M=0]
  - [M=20, M=10]
  - [M=20, M=30]
