# The paper's Table IV on the embedded world: the other NeRF-based paradigms with their own
# (regular) data organisation and with ours, beside ours.
#   ugna experiment table4 --out runs/table4 [--renderer NAME]
# The convergence schedule of `claims`; the oracle unless --renderer swaps it.
title: "Table IV: data organisation (MixVPR)"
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
