"""Reproducible torch settings for the duration of a fit or a render, restored afterwards."""
from __future__ import annotations

import zlib
from contextlib import contextmanager
from typing import Iterator

import torch


@contextmanager
def torch_runtime(threads: int) -> Iterator[None]:
    """Fixed CPU thread count and deterministic algorithms (warn-only where torch has none)."""
    prev_threads = torch.get_num_threads()
    prev_det = torch.are_deterministic_algorithms_enabled()
    prev_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(prev_det, warn_only=prev_warn)
        torch.set_num_threads(prev_threads)


def scene_seed(seed: int, scene: str) -> int:
    """A stable per-scene seed: the run's seed and the scene's name (CRC32), mixed."""
    return (int(seed) * 1_000_003 + zlib.crc32(scene.encode())) % (2 ** 63)
