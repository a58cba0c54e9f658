# The paper's Table II on the embedded world: the UE network on / off (ranking the M candidates
# by uncertainty, or K of them at random) x keeping earlier epochs' synthetic views or not.
#   ugna experiment table2 --out runs/table2 [--renderer NAME]
# The convergence schedule of `claims` (MixVPR, 48x64, up to 60 epochs, patience 10); the
# renderer is the oracle unless --renderer swaps it. table2-tiny is the same grid at test size.
title: "Table II: uncertainty estimation and keeping earlier epochs' views (MixVPR)"
network: mixvpr
size: default
preset: default
seeds: [0, 1, 2]
base:
  model: {image_size: [48, 64]}
  train: {epochs: 60, patience: 10, num_threads: 1}
  synthesis: {renderer: oracle, renderer_preset: default, failures: 20, K: 3, M: 20}
  ue: {epochs: 5, threads: 1}
rows:
  - {label: ours, paradigm: ugna, synthesis: {organisation: ugna}}
  - {label: ours keeping views, paradigm: ugna, synthesis: {organisation: ugna, retain: true}}
  - {label: without UE, paradigm: ugna, synthesis: {organisation: ugna, selection: random}}
  - {label: without UE keeping views, paradigm: ugna,
     synthesis: {organisation: ugna, selection: random, retain: true}}
comparisons:
  - [ours, without UE]
  - [ours keeping views, without UE keeping views]
  - [ours keeping views, ours]
