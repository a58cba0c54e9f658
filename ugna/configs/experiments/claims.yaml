# The paper's two claims at convergence on the embedded world: (i) ours > regular, (ii) ours >
# ours without UE, beside the other paradigms and the paper-literal organisation.
#   ugna experiment configs/experiments/claims.yaml --out runs/claims-oracle          # upper bound
#   ugna experiment configs/experiments/claims.yaml --out runs/claims-points --renderer points
#   ugna experiment configs/experiments/claims.yaml --out runs/claims-nerf-h --renderer nerf-h \
#       --only regular ours "ours without UE" ours-regular
# The selection modes with a backend (`synthesis.selection`, ugna.synthesis.selection):
#   ugna experiment claims --out runs/selection-points --renderer points \
#       --only regular ours "ours without UE" "ours (ue-confidence)" "ours (confidence only)"
# MixVPR (ResNet-18 trunk from scratch) at 48x64, every training query every epoch, early
# stopping on validation Recall@1 with the paper's patience of 10 and a cap of 60 epochs (the
# regular run's validation curve has flattened well before it: RESULTS.md), one thread per run.
title: The paper's claims at convergence (MixVPR, 48x64, patience 10)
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
  - {label: regular, paradigm: regular}
  - {label: ours, paradigm: ugna, synthesis: {organisation: ugna}}
  - {label: ours without UE, paradigm: ugna, synthesis: {organisation: ugna, selection: random}}
  - {label: "ours (ue-confidence)", paradigm: ugna,
     synthesis: {organisation: ugna, selection: ue-confidence}}
  - {label: "ours (confidence only)", paradigm: ugna,
     synthesis: {organisation: ugna, selection: confidence}}
  - {label: ours paper-literal, paradigm: ugna, synthesis: {organisation: ugna-literal}}
  - {label: ours-regular, paradigm: ugna, synthesis: {organisation: regular}}
  - {label: yu, paradigm: yu}
  - {label: zhou, paradigm: zhou}
  - {label: chen, paradigm: chen}
  - {label: feldmann, paradigm: feldmann}
comparisons:
  - [ours, regular]
  - [ours, ours without UE]
  - ["ours (ue-confidence)", ours without UE]
  - ["ours (ue-confidence)", ours]
  - ["ours (confidence only)", ours without UE]
  - [ours, ours paper-literal]
  - [ours-regular, regular]
