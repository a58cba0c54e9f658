"""What the backends share at run time: reproducible torch settings for the duration of a fit or
a render (restored afterwards), the per-scene seed, and the CPU's identity."""
from __future__ import annotations

import functools
import platform
import zlib
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


@contextmanager
def torch_runtime(threads: int) -> Iterator[None]:
    """Fixed CPU thread count and deterministic algorithms (warn-only where torch has none)."""
    import torch  # here, not at import: importing a backend loads no torch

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


def scene_seed(seed: int, scene: str, bits: int = 63) -> int:
    """A stable per-scene seed: the run's seed and the scene's name (CRC32), mixed, modulo
    2**bits (the Gaussian fit seeds numpy and torch generators with 31 bits, the NeRFs use 63)."""
    return (int(seed) * 1_000_003 + zlib.crc32(scene.encode())) % (2 ** bits)


@functools.cache
def cpu_identity() -> tuple[str, str]:
    """(model name, feature flags) of this machine's CPU: /proc/cpuinfo where it has them,
    else what `platform` says."""
    names = {"model name": "model", "flags": "flags", "features": "flags"}
    found: dict[str, str] = {}
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        text = ""
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = names.get(key.strip().lower())
        if key and key not in found:
            found[key] = value.strip()
    model = found.get("model") or platform.processor() or platform.machine() or "unknown CPU"
    return model, found.get("flags") or platform.machine()
