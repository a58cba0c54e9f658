# table1 at test size: the same rows, one seed, two epochs, every network's tiny preset,
# the oracle's tiny preset, a small budget; `tests/test_experiment.py` resolves its rows.
title: "(tiny) Table I: training paradigms x VPR networks"
network: mixvpr
size: tiny
preset: default
seeds: [0]
base:
  train: {epochs: 2, num_threads: 1}
  synthesis: {renderer: oracle, renderer_preset: tiny, failures: 2, K: 1, M: 4}
  ue: {epochs: 1, threads: 1}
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
