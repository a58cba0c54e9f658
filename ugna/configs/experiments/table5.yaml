# The paper's Table V on the embedded world, for every synthesis backend: regular (no
# renderer, shared by every backend), and per renderer ours, ours without UE (random choice
# among the same M candidates) and ours-regular (UE-chosen views, the regular organisation).
#   ugna experiment table5 --out runs/table5 && ugna report runs/table5
# Each row names its renderer (its default preset), so `--renderer` would make every row the
# same backend: leave it out here. The convergence schedule of `claims` (MixVPR 48x64,
# patience 10, cap 60 epochs, one thread per run: `--jobs 2` on 2 cores). Each run's report
# scores its views against the oracle (views-quality.json); `ugna report` puts the PSNR and
# sharpness, fit seconds and render ms beside the recall and states the rank correlation of
# PSNR with the gain of ours over regular across the six backends.
title: "Table V: recognition with each synthesis backend (MixVPR)"
network: mixvpr
size: default
preset: default
seeds: [0, 1, 2]
base:
  model: {image_size: [48, 64]}
  train: {epochs: 60, patience: 10, num_threads: 1}
  synthesis: {renderer_preset: default, failures: 20, K: 3, M: 20}
  ue: {epochs: 5, threads: 1}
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
