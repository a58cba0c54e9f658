"""Checkpoints of a VPR run: written atomically, read with ``torch.load(weights_only=True)``.

``RUN_DIR/checkpoints/last.pt`` is rewritten after every epoch with everything a resumed run
needs to continue exactly (model, optimiser, scheduler, early-stopping state, metrics history,
the paradigm's state, and the torch / shuffle-generator / numpy / Python RNG states);
``best.pt`` holds the weights of the best validation Recall@1 so far. Each file is written to
a temporary name in the same folder, fsynced and ``os.replace``d: a kill leaves the previous
complete file. Everything stored is tensors and plain Python data, so ``weights_only`` loading
works and no code is executed on load.
"""
from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import torch

from ugna.data.files import load_torch
from ugna.data.imageio import atomic_write_bytes
from ugna.errors import UgnaError

FORMAT = "ugna-vpr-checkpoint"
VERSION = 1
CHECKPOINT_DIR = "checkpoints"


def checkpoint_path(run_dir: Path, name: str) -> Path:
    """``run_dir/checkpoints/<name>.pt`` (name: last | best)."""
    return Path(run_dir) / CHECKPOINT_DIR / f"{name}.pt"


def atomic_save(obj: dict, path: Path) -> None:
    """torch.save to `path` atomically (`ugna.data.imageio.atomic_write_bytes`). Serialised in
    memory first: torch's own writer turns a full disk into an opaque RuntimeError, a plain
    write into the one-line error naming the file."""
    import io

    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


def save_checkpoint(path: Path, **content) -> None:
    """Write a checkpoint dict (format tag and version added)."""
    atomic_save({"format": FORMAT, "version": VERSION, **content}, path)


def load_checkpoint(path: Path) -> dict:
    """Read a checkpoint written by `save_checkpoint` (weights_only; refuses other formats)."""
    if not path.is_file():
        raise UgnaError(f"no checkpoint at {path}")
    ckpt = load_torch(path, "checkpoint")
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise UgnaError(f"{path}: not a ugna VPR checkpoint")
    if ckpt.get("version") != VERSION:
        raise UgnaError(f"{path}: checkpoint version {ckpt.get('version')}, expected {VERSION}")
    return ckpt


def rng_state(shuffle: torch.Generator, rng: np.random.Generator) -> dict:
    """Every random state a run draws from: torch global, the shuffle generator, numpy, Python,
    and, once CUDA is in use, the CUDA generators (dropout on the GPU draws from them)."""
    state = {"torch": torch.get_rng_state(), "shuffle": shuffle.get_state(),
             "numpy": rng.bit_generator.state, "python": random.getstate()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: dict, shuffle: torch.Generator, rng: np.random.Generator) -> None:
    """Inverse of `rng_state` (CUDA states only where they were saved and CUDA is here with
    as many devices)."""
    torch.set_rng_state(state["torch"])
    cuda = state.get("cuda")
    if cuda and torch.cuda.is_available() and len(cuda) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(cuda)
    shuffle.set_state(state["shuffle"])
    rng.bit_generator.state = state["numpy"]
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
