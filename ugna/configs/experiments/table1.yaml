# The paper's Table I on the embedded world: the seven training paradigms (regular, yu, zhou,
# chen, feldmann, ours-regular, ours) for each VPR network (MixVPR, EigenPlaces, CricaVPR),
# every network at its `default` size from scratch at 48x64, the renderer of the spec (oracle:
# perfect synthesis) unless --renderer swaps it for every row.
#   ugna experiment table1 --out runs/table1 && ugna report runs/table1
# The convergence schedule of `claims` (patience 10, cap 60 epochs, one thread per run).
title: "Table I: training paradigms x VPR networks"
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
  - {label: "MixVPR: regular", network: mixvpr, group: regular, column: MixVPR, paradigm: regular}
  - {label: "MixVPR: yu", network: mixvpr, group: yu, column: MixVPR, paradigm: yu}
  - {label: "MixVPR: zhou", network: mixvpr, group: zhou, column: MixVPR, paradigm: zhou}
  - {label: "MixVPR: chen", network: mixvpr, group: chen, column: MixVPR, paradigm: chen}
  - {label: "MixVPR: feldmann", network: mixvpr, group: feldmann, column: MixVPR, paradigm: feldmann}
  - {label: "MixVPR: ours-regular", network: mixvpr, group: ours-regular, column: MixVPR, paradigm: ugna, synthesis: {organisation: regular}}
  - {label: "MixVPR: ours", network: mixvpr, group: ours, column: MixVPR, paradigm: ugna, synthesis: {organisation: ugna}}
  - {label: "EigenPlaces: regular", network: eigenplaces, group: regular, column: EigenPlaces, paradigm: regular}
  - {label: "EigenPlaces: yu", network: eigenplaces, group: yu, column: EigenPlaces, paradigm: yu}
  - {label: "EigenPlaces: zhou", network: eigenplaces, group: zhou, column: EigenPlaces, paradigm: zhou}
  - {label: "EigenPlaces: chen", network: eigenplaces, group: chen, column: EigenPlaces, paradigm: chen}
  - {label: "EigenPlaces: feldmann", network: eigenplaces, group: feldmann, column: EigenPlaces, paradigm: feldmann}
  - {label: "EigenPlaces: ours-regular", network: eigenplaces, group: ours-regular, column: EigenPlaces, paradigm: ugna, synthesis: {organisation: regular}}
  - {label: "EigenPlaces: ours", network: eigenplaces, group: ours, column: EigenPlaces, paradigm: ugna, synthesis: {organisation: ugna}}
  - {label: "CricaVPR: regular", network: cricavpr, group: regular, column: CricaVPR, paradigm: regular}
  - {label: "CricaVPR: yu", network: cricavpr, group: yu, column: CricaVPR, paradigm: yu}
  - {label: "CricaVPR: zhou", network: cricavpr, group: zhou, column: CricaVPR, paradigm: zhou}
  - {label: "CricaVPR: chen", network: cricavpr, group: chen, column: CricaVPR, paradigm: chen}
  - {label: "CricaVPR: feldmann", network: cricavpr, group: feldmann, column: CricaVPR, paradigm: feldmann}
  - {label: "CricaVPR: ours-regular", network: cricavpr, group: ours-regular, column: CricaVPR, paradigm: ugna, synthesis: {organisation: regular}}
  - {label: "CricaVPR: ours", network: cricavpr, group: ours, column: CricaVPR, paradigm: ugna, synthesis: {organisation: ugna}}
comparisons:
  - ["MixVPR: ours", "MixVPR: regular"]
  - ["MixVPR: ours", "MixVPR: ours-regular"]
  - ["MixVPR: ours-regular", "MixVPR: regular"]
  - ["MixVPR: ours", "MixVPR: chen"]
  - ["EigenPlaces: ours", "EigenPlaces: regular"]
  - ["EigenPlaces: ours", "EigenPlaces: ours-regular"]
  - ["EigenPlaces: ours-regular", "EigenPlaces: regular"]
  - ["EigenPlaces: ours", "EigenPlaces: chen"]
  - ["CricaVPR: ours", "CricaVPR: regular"]
  - ["CricaVPR: ours", "CricaVPR: ours-regular"]
  - ["CricaVPR: ours-regular", "CricaVPR: regular"]
  - ["CricaVPR: ours", "CricaVPR: chen"]
