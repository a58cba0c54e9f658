"""Datasets: frames, the frame store, importers for each capture format, the embedded world.

Owns: `Frame`, `FrameStore` (SQLite manifest + atomically written images), the importers behind
`ugna data import`, dataset summaries (`ugna data info`) and the procedurally generated world
(`ugna data synth`). Does not own: rendering backends or training.
"""
from ugna.data.frame import Frame, Provenance
from ugna.data.store import FrameStore

__all__ = ["Frame", "Provenance", "FrameStore"]
