# table3 at test size: the same rows, one seed, two epochs (synthesis after the first),
# the tiny network, the oracle's tiny preset, a small budget. `tests/test_experiment.py`
# runs it; `ugna experiment table3-tiny --data TINY_WORLD --out D` took 15-20 s on 2 cores.
title: "(tiny) Table III: candidate poses per failure, M (MixVPR)"
network: mixvpr
size: tiny
preset: default
seeds: [0]
base:
  train: {epochs: 2, num_threads: 1}
  synthesis: {renderer: oracle, renderer_preset: tiny, failures: 2, K: 1, organisation: ugna}
  ue: {epochs: 1, threads: 1}
rows:
  - {label: M=0, paradigm: regular, synthesis: {organisation: regular}}
  - {label: M=2, paradigm: ugna, synthesis: {M: 2}}
  - {label: M=4, paradigm: ugna, synthesis: {M: 4}}
  - {label: M=6, paradigm: ugna, synthesis: {M: 6}}
comparisons:
  - [M=2, M=0]
  - [M=4, M=0]
  - [M=6, M=0]
  - [M=4, M=2]
  - [M=4, M=6]
