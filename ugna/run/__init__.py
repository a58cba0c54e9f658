"""The run layer: one training run and grids of runs (see the layer map in `ugna`).

Owns: `config` (RunConfig, presets, the saved config.yaml), `loop` (run directory and its lock,
the default world, the epoch loop with early stopping, checkpoints and exact resume),
`pipeline` (``ugna train``), `evaluate` (``ugna eval``), `experiment` (``ugna experiment``).
Importing this package imports nothing heavy; the sub-modules import torch.
"""
