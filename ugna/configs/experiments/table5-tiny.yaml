# table5 at test size: the same rows, one seed, two epochs (synthesis after the first), the
# tiny network and every renderer's tiny preset, a small budget. `tests/test_experiment.py`
# runs it and `ugna report` on it.
title: "(tiny) Table V: recognition with each synthesis backend (MixVPR)"
network: mixvpr
size: tiny
preset: default
seeds: [0]
base:
  train: {epochs: 2, num_threads: 1}
  synthesis: {renderer_preset: tiny, failures: 2, K: 1, M: 4}
  ue: {epochs: 1, threads: 1}
rows:
  - {label: regular, paradigm: regular, group: no synthesis, column: ours}
  - {label: "oracle: ours", group: oracle, column: ours, paradigm: ugna,
     synthesis: {renderer: oracle, organisation: ugna}}
  - {label: "oracle: ours without UE", group: oracle, column: ours without UE, paradigm: ugna,
     synthesis: {renderer: oracle, organisation: ugna, selection: random}}
  - {label: "oracle: ours-regular", group: oracle, column: ours-regular, paradigm: ugna,
     synthesis: {renderer: oracle, organisation: regular}}
  - {label: "gaussians: ours", group: gaussians, column: ours, paradigm: ugna,
     synthesis: {renderer: gaussians, organisation: ugna}}
  - {label: "gaussians: ours without UE", group: gaussians, column: ours without UE, paradigm: ugna,
     synthesis: {renderer: gaussians, organisation: ugna, selection: random}}
  - {label: "gaussians: ours-regular", group: gaussians, column: ours-regular, paradigm: ugna,
     synthesis: {renderer: gaussians, organisation: regular}}
  - {label: "nerf-h: ours", group: nerf-h, column: ours, paradigm: ugna,
     synthesis: {renderer: nerf-h, organisation: ugna}}
  - {label: "nerf-h: ours without UE", group: nerf-h, column: ours without UE, paradigm: ugna,
     synthesis: {renderer: nerf-h, organisation: ugna, selection: random}}
  - {label: "nerf-h: ours-regular", group: nerf-h, column: ours-regular, paradigm: ugna,
     synthesis: {renderer: nerf-h, organisation: regular}}
  - {label: "nerf-o: ours", group: nerf-o, column: ours, paradigm: ugna,
     synthesis: {renderer: nerf-o, organisation: ugna}}
  - {label: "nerf-o: ours without UE", group: nerf-o, column: ours without UE, paradigm: ugna,
     synthesis: {renderer: nerf-o, organisation: ugna, selection: random}}
  - {label: "nerf-o: ours-regular", group: nerf-o, column: ours-regular, paradigm: ugna,
     synthesis: {renderer: nerf-o, organisation: regular}}
  - {label: "points: ours", group: points, column: ours, paradigm: ugna,
     synthesis: {renderer: points, organisation: ugna}}
  - {label: "points: ours without UE", group: points, column: ours without UE, paradigm: ugna,
     synthesis: {renderer: points, organisation: ugna, selection: random}}
  - {label: "points: ours-regular", group: points, column: ours-regular, paradigm: ugna,
     synthesis: {renderer: points, organisation: regular}}
  - {label: "mesh: ours", group: mesh, column: ours, paradigm: ugna,
     synthesis: {renderer: mesh, organisation: ugna}}
  - {label: "mesh: ours without UE", group: mesh, column: ours without UE, paradigm: ugna,
     synthesis: {renderer: mesh, organisation: ugna, selection: random}}
  - {label: "mesh: ours-regular", group: mesh, column: ours-regular, paradigm: ugna,
     synthesis: {renderer: mesh, organisation: regular}}
comparisons:
  - ["oracle: ours", regular]
  - ["oracle: ours", "oracle: ours without UE"]
  - ["oracle: ours-regular", regular]
  - ["gaussians: ours", regular]
  - ["gaussians: ours", "gaussians: ours without UE"]
  - ["gaussians: ours-regular", regular]
  - ["nerf-h: ours", regular]
  - ["nerf-h: ours", "nerf-h: ours without UE"]
  - ["nerf-h: ours-regular", regular]
  - ["nerf-o: ours", regular]
  - ["nerf-o: ours", "nerf-o: ours without UE"]
  - ["nerf-o: ours-regular", regular]
  - ["points: ours", regular]
  - ["points: ours", "points: ours without UE"]
  - ["points: ours-regular", regular]
  - ["mesh: ours", regular]
  - ["mesh: ours", "mesh: ours without UE"]
  - ["mesh: ours-regular", regular]
correlation: {baseline: regular, column: ours}
