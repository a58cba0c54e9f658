# table2 at test size: the same rows, one seed, two epochs (synthesis after the first),
# the tiny network, the oracle's tiny preset, a small budget. `tests/test_experiment.py`
# resolves its rows; `ugna experiment table2-tiny --data TINY_WORLD --out D` took 15-20 s
# on 2 cores.
title: "(tiny) Table II: uncertainty estimation and keeping earlier epochs' views (MixVPR)"
network: mixvpr
size: tiny
preset: default
seeds: [0]
base:
  train: {epochs: 2, num_threads: 1}
  synthesis: {renderer: oracle, renderer_preset: tiny, failures: 2, K: 1, M: 4}
  ue: {epochs: 1, threads: 1}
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
