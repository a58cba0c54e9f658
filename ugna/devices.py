"""Torch devices: the one place that reads a device option, and mixed precision on CUDA.

A device option is ``auto`` (CUDA when ``torch.cuda.is_available()``, else the CPU), ``cpu``,
``cuda`` (the current CUDA device) or ``cuda:N``. `check_device_text` checks only the spelling
(configs call it: a run saved on a GPU machine still loads on a laptop); `resolve_device`
also checks that the device exists here and is what the code that runs torch calls.

Mixed precision (`autocast`, `amp_dtype`, `grad_scaler`): on CUDA, forward passes may run
under ``torch.autocast("cuda")`` in bfloat16 where the GPU supports it, else float16 (with a
`torch.amp.GradScaler` for training); losses and optimiser steps stay float32. On the CPU
all three are no-ops, so CPU numbers are exactly what they were before devices existed.

CUDA runs are not bit-reproducible: torch's deterministic mode is asked for with
``warn_only`` there (some CUDA kernels, e.g. ``grid_sample``'s backward, have no deterministic
version), and resolving a CUDA device sets ``CUBLAS_WORKSPACE_CONFIG=:4096:8`` (unless set) so
that cuBLAS itself is deterministic.

Imports torch only inside the functions that need it.
"""
from __future__ import annotations

import os
import re
from contextlib import nullcontext
from typing import TYPE_CHECKING, ContextManager

from ugna.errors import UgnaError

if TYPE_CHECKING:
    import torch

DEFAULT_DEVICE = "auto"
"""The device of every command and library front door unless told otherwise."""
DEVICE_CHOICES = "auto | cpu | cuda | cuda:N"
_PATTERN = re.compile(r"(auto|cpu|cuda)(?::(\d+))?")


def add_device_argument(parser, what: str = "") -> None:
    """``--device`` on an argparse `parser` (a command or tool that runs torch outside a run's
    config); `what` says what runs there, e.g. "to fit and render on"."""
    parser.add_argument("--device", default=DEFAULT_DEVICE, metavar="DEVICE",
                        help=f"torch device{' ' + what if what else ''}: {DEVICE_CHOICES} (auto = "
                             "CUDA when available; mixed precision on CUDA; default: %(default)s)")


def check_device_text(text: str, option: str = "--device") -> tuple[str, int | None]:
    """(kind, index) of a device option's text (``cuda:1`` -> ("cuda", 1)); one `UgnaError`
    naming `option` when it is not ``auto``, ``cpu``, ``cuda`` or ``cuda:N``."""
    m = _PATTERN.fullmatch(str(text).strip().lower()) if isinstance(text, str) else None
    if m is None or (m.group(2) is not None and m.group(1) != "cuda"):
        raise UgnaError(f"{option} {text!r} is not a device; use {DEVICE_CHOICES} "
                        "(e.g. cuda:0)")
    return m.group(1), None if m.group(2) is None else int(m.group(2))


def resolve_device(text: str = DEFAULT_DEVICE, option: str = "--device") -> "torch.device":
    """The torch device a device option names, checked against this machine (one `UgnaError`
    naming `option` for a malformed text, CUDA asked for where there is none, or an index
    out of range)."""
    import torch

    kind, index = check_device_text(text, option)
    if kind == "cpu" or (kind == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise UgnaError(f"{option} {text}: this machine has no usable CUDA device (torch "
                        f"{torch.__version__}, CUDA build {torch.version.cuda or 'none'}); "
                        "use --device cpu or auto")
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")  # before the first cuBLAS call
    if index is None:
        return torch.device("cuda")
    count = torch.cuda.device_count()
    if index >= count:
        raise UgnaError(f"{option} {text}: CUDA device index out of range; this machine has "
                        f"{count} CUDA device{'s' if count != 1 else ''}"
                        f"{f' (cuda:0 .. cuda:{count - 1})' if count else ''}")
    return torch.device("cuda", index)


def amp_dtype(device: "torch.device") -> "torch.dtype | None":
    """The autocast dtype on `device`: bfloat16 on a CUDA device that supports it, else
    float16; None on the CPU (no autocast)."""
    import torch

    if device.type != "cuda":
        return None
    with torch.cuda.device(device):
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16


def autocast(device: "torch.device") -> ContextManager:
    """``torch.autocast("cuda", amp_dtype)`` on a CUDA device; a no-op context on the CPU."""
    import torch

    dtype = amp_dtype(device)
    return nullcontext() if dtype is None else torch.autocast("cuda", dtype=dtype)


def grad_scaler(device: "torch.device") -> "torch.amp.GradScaler":
    """A loss scaler for training under `autocast`: enabled only for float16 on CUDA (bf16
    has float32's range); disabled it passes losses and steps through unchanged."""
    import torch

    fp16 = amp_dtype(device) == torch.float16
    return torch.amp.GradScaler(device.type if fp16 else "cpu", enabled=fp16)


def optimiser_step(loss: "torch.Tensor", optimizer: "torch.optim.Optimizer",
                   scaler: "torch.amp.GradScaler | None" = None) -> None:
    """Backward pass and optimiser step of `loss`, through `scaler` (from `grad_scaler`) when
    one is given: float16 training on CUDA scales the loss and unscales the gradients."""
    if scaler is None:
        loss.backward()
        optimizer.step()
    else:
        scaler.scale(loss).backward()
        scaler.step(optimizer)
        scaler.update()


def synchronize(device: "torch.device") -> None:
    """Wait until `device` has finished its queued work (CUDA runs asynchronously: a timing
    must wait for it); a no-op on the CPU."""
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def generator(device: "torch.device", seed: int) -> "torch.Generator":
    """A `torch.Generator` on `device` seeded with `seed` (random draws on CUDA need one there)."""
    import torch

    return torch.Generator(device=device).manual_seed(seed)


def median_seconds(fn, repeats: int, device: "torch.device") -> float:
    """Median wall time of `fn()` (and its work on `device`) over `repeats` calls, after one
    warm-up call (the benchmark scripts' timer)."""
    import statistics
    import time

    fn()
    times = []
    for _ in range(repeats):
        synchronize(device)
        t0 = time.perf_counter()
        fn()
        synchronize(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)
