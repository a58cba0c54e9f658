# table4 at test size: the same rows, one seed, two epochs (synthesis after the first),
# the tiny network, the oracle's tiny preset, a small budget. `tests/test_experiment.py`
# resolves its rows; `ugna experiment table4-tiny --data TINY_WORLD --out D` took 15-20 s
# on 2 cores.
title: "(tiny) Table IV: data organisation (MixVPR)"
network: mixvpr
size: tiny
preset: default
seeds: [0]
base:
  train: {epochs: 2, num_threads: 1}
  synthesis: {renderer: oracle, renderer_preset: tiny, failures: 2, K: 1, M: 4}
  ue: {epochs: 1, threads: 1}
rows:
  - {label: zhou, paradigm: zhou, synthesis: {organisation: regular}}
  - {label: zhou + our organisation, paradigm: zhou, synthesis: {organisation: ugna}}
  - {label: chen, paradigm: chen, synthesis: {organisation: regular}}
  - {label: chen + our organisation, paradigm: chen, synthesis: {organisation: ugna}}
  - {label: feldmann, paradigm: feldmann, synthesis: {organisation: regular}}
  - {label: feldmann + our organisation, paradigm: feldmann, synthesis: {organisation: ugna}}
  - {label: ours, paradigm: ugna, synthesis: {organisation: ugna}}
comparisons:
  - [zhou + our organisation, zhou]
  - [chen + our organisation, chen]
  - [feldmann + our organisation, feldmann]
  - [ours, zhou + our organisation]
