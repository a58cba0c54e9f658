"""`SparseSettings`: the SfM knobs every backend that triangulates its training frames shares
(`mesh`, `points`, `gaussians`), each default once on its field. A backend's config inherits
them; `backends.common.sparse.sparse_from_frames` reads them. No numpy or pycolmap here: config
classes import it without loading a backend."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ugna.presets import Range


@dataclass(frozen=True)
class SparseSettings:
    """SIFT, matching and known-pose triangulation of the training frames (pycolmap)."""

    sparse_max_size: int = 640
    """Longest image side (pixels) for SIFT extraction; larger images are downscaled."""
    max_features: int = 4000
    """SIFT features kept per image."""
    exhaustive_max: int = 60
    """Match all pairs up to this many frames; beyond it, only known-pose neighbours."""
    match_neighbours: int = 12
    """Known-pose neighbours matched per image when matching is not exhaustive."""
    RANGES: ClassVar[dict[str, Range]] = {
        "sparse_max_size": Range(16),
        **{k: Range(1) for k in ("max_features", "exhaustive_max", "match_neighbours")}}
