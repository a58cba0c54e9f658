"""Which arithmetic the NeRF MLPs run in, float32 or bfloat16: chosen per machine by measuring.

Whether bf16 pays on a CPU depends on the chip (native bf16 units or an emulation of them),
on oneDNN's kernels, on the thread count and on the network's sizes, so it is measured, not
assumed: a short probe (`measure`) times a copy of the NeRF's own `SceneModel` in both
arithmetics, separately for the two uses that matter: **render** (no gradients, oneDNN's fused
bf16 kernels where `fields.cpu_bf16`, as renders run them) and **train** (forward and backward
of a slice of a train chunk, NeRF-H's transient head included). Each use takes the faster
arithmetic; bf16 only when it saves at least `BF16_MIN_GAIN` of fp32's time, since fp32 is
the reference arithmetic.

The answer is cached in ``CACHE_FILE`` under the ugna cache directory (``$UGNA_CACHE``, else
``~/.cache/ugna``), keyed by the CPU's model name and flags, the torch version, the torch
thread count and the network's shape (`network_signature`), so that another machine, build,
thread count or network measures again; and in the process, so that renders do not read the
file again. A lost update between two processes writing the file at once only costs a probe.

Precedence (`resolve`): the environment variable ``UGNA_PRECISION`` (fp32 | bf16 | auto),
then the config's `NerfConfig.precision`; ``auto`` probes on the CPU. On CUDA no probe runs:
auto and bf16 mean the device's autocast dtype (`ugna.devices.amp_dtype`: bf16, or float16
for renders only on GPUs without bf16), fp32 means fp32.

Importing this module imports no torch (``ugna renderers`` reads the cache through
`describe`); the probe imports torch when it runs.
"""
from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Callable, get_args

from backends.common.runtime import cpu_identity
from backends.nerf.config import Precision
from ugna.errors import UgnaError

ENV = "UGNA_PRECISION"
"""Environment variable forcing every NeRF's precision (fp32 | bf16 | auto)."""
CHOICES: tuple[str, ...] = get_args(Precision)
USES = ("render", "train")
ARITHMETICS = ("fp32", "bf16")
CACHE_FILE = "nerf-precision.json"
CACHE_SCHEMA = 1
PROBE_RAYS = 16
"""Rays in the probe's batch; each network sees the config's samples per ray of them."""
PROBE_REPEATS = 3
"""Timed runs of each workload after one warm-up run, at most; the fastest counts."""
DECISIVE_RATIO = 2.0
"""A use whose bf16 best time is this many times fp32's is not timed again (the emulated
bf16 of CPUs without native bf16 units); choosing bf16 takes all `PROBE_REPEATS` rounds."""
BF16_MIN_GAIN = 0.05
"""bf16 is chosen for a use only when its probe time is below (1 - this) x fp32's."""
SHAPE_FIELDS = ("depth", "width", "encoding", "pos_freqs", "plane_resolution", "plane_levels",
                "plane_features", "dir_freqs", "density_activation", "coarse_samples",
                "fine_samples", "render_samples", "grid_seed", "histogram_bins", "vocab",
                "app_per_bin", "transient_per_bin", "transient_depth", "transient_width")
"""Config fields that shape the probe's networks and batches (NeRF-H's only where present)."""


@dataclass(frozen=True)
class Choice:
    """The resolved arithmetic of one NeRF's MLPs.

    `render` / `train`: "fp32" or "bf16" (on CUDA renders may be "fp16"); `source`: "probe"
    (measured here, now or earlier: see `probe_s` and `cached`), "forced" (``UGNA_PRECISION``),
    "config" (`NerfConfig.precision`) or "device" (CUDA's autocast dtype); `cpu` and
    `threads`: what it was chosen for; `ms`: the probe's best times, ``{use: {arithmetic: ms}}``
    ({} when nothing was measured); `probe_s`: the probe's whole cost in seconds; `cached`:
    read from the cache file rather than measured by this process."""

    render: str
    train: str
    source: str
    cpu: str = ""
    threads: int = 0
    ms: dict = field(default_factory=dict)
    probe_s: float = 0.0
    cached: bool = False

    def for_use(self, training: bool) -> str:
        return self.train if training else self.render

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Workload:
    """One timed piece of the probe: `run` does `use` ("render" | "train") in `arithmetic`."""

    use: str
    arithmetic: str
    run: Callable[[], None]


# -- what is wanted, and for which machine ---------------------------------------------------
def env_precision() -> str | None:
    """``UGNA_PRECISION`` (None when unset or empty); any value but fp32, bf16 or auto is an
    error naming the variable."""
    raw = os.environ.get(ENV, "")
    value = raw.strip().lower()
    if not value:
        return None
    if value not in CHOICES:
        raise UgnaError(f"{ENV}={raw!r}: expected one of {', '.join(CHOICES)} (or leave it unset)")
    return value


def wanted(cfg) -> tuple[str, str]:
    """(the precision asked for, "forced" or "config"): ``UGNA_PRECISION`` over the config."""
    forced = env_precision()
    return (forced, "forced") if forced else (cfg.precision, "config")


@functools.cache
def torch_version() -> str:
    """The installed torch's version, read without importing torch."""
    try:
        return metadata.version("torch")
    except metadata.PackageNotFoundError:
        return "unknown"


def network_signature(cfg) -> dict:
    """The `SHAPE_FIELDS` of a NeRF config that it has: what shapes the probe's networks."""
    return {name: getattr(cfg, name) for name in SHAPE_FIELDS if hasattr(cfg, name)}


def probe_key(cfg, threads: int) -> dict:
    """What a probe's answer holds for: CPU model and flags, torch version, thread count and
    the network's shape."""
    model, flags = cpu_identity()
    return {"cpu": model, "flags": flags, "torch": torch_version(), "threads": int(threads),
            "network": network_signature(cfg)}


def _digest(key: dict) -> str:
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:24]


# -- the cache file --------------------------------------------------------------------------
def cache_path() -> Path:
    """The probe cache: ``CACHE_FILE`` in ``$UGNA_CACHE``, else in ``~/.cache/ugna``."""
    return Path(os.environ.get("UGNA_CACHE") or Path.home() / ".cache" / "ugna") / CACHE_FILE


def read_cache(path: Path) -> dict[str, dict]:
    """The cache file's entries by key digest; {} when it is missing, unreadable or of another
    schema (it is only a cache: the next probe writes it again)."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(doc, dict) or doc.get("schema") != CACHE_SCHEMA:
        return {}
    entries = doc.get("entries")
    return entries if isinstance(entries, dict) else {}


def _write_entry(path: Path, digest: str, entry: dict) -> None:
    from ugna.data.imageio import atomic_write_bytes

    entries = {**read_cache(path), digest: entry}
    atomic_write_bytes(path, json.dumps({"schema": CACHE_SCHEMA, "entries": entries},
                                        indent=1, sort_keys=True).encode())


def cached_choice(cfg, threads: int) -> Choice | None:
    """The cached probe answer for `cfg`'s network at `threads` threads on this machine, or
    None (not measured yet, or a damaged entry)."""
    entry = read_cache(cache_path()).get(_digest(probe_key(cfg, threads)))
    if not isinstance(entry, dict) or any(entry.get(u) not in ARITHMETICS for u in USES):
        return None
    return Choice(entry["render"], entry["train"], "probe", str(entry.get("cpu", "")),
                  int(entry.get("threads", threads)), entry.get("ms") or {},
                  float(entry.get("probe_s", 0.0)), cached=True)


# -- resolving -------------------------------------------------------------------------------
_CHOICES: dict[str, Choice] = {}
"""This process's probe answers by key digest."""


def resolve(cfg, model, nerfw: bool) -> Choice:
    """The arithmetic of `model`'s MLPs (a `SceneModel` built from `cfg`; `nerfw`: training
    composites NeRF-W's transient head) on the model's device at the current torch thread
    count, by the precedence of the module docstring; probes (once per machine and network)
    where the answer is ``auto`` on the CPU."""
    import torch

    asked, source = wanted(cfg)
    device = next(model.parameters()).device
    if device.type == "cuda":
        return _cuda_choice(device, asked, source)
    if asked != "auto":
        return Choice(asked, asked, source, cpu_identity()[0], torch.get_num_threads())
    threads = torch.get_num_threads()
    digest = _digest(probe_key(cfg, threads))
    if digest not in _CHOICES:
        _CHOICES[digest] = cached_choice(cfg, threads) or _probe(cfg, model, nerfw, digest)
    return _CHOICES[digest]


def _cuda_choice(device, asked: str, source: str) -> Choice:
    import torch

    from ugna.devices import amp_dtype

    if asked == "fp32":
        return Choice("fp32", "fp32", source)
    bf16 = amp_dtype(device) == torch.bfloat16  # else float16: renders only (no loss scaling)
    return Choice("bf16" if bf16 else "fp16", "bf16" if bf16 else "fp32",
                  "device" if asked == "auto" else source)


def faster(times: dict[str, float]) -> str:
    """The arithmetic to use given the probe's {"fp32": ms, "bf16": ms} for one use."""
    return "bf16" if times["bf16"] < (1.0 - BF16_MIN_GAIN) * times["fp32"] else "fp32"


def _probe(cfg, model, nerfw: bool, digest: str) -> Choice:
    """Measure, choose per use, and write the answer to the cache file."""
    import torch

    t0 = time.perf_counter()
    ms = measure(cfg, model, nerfw)
    seconds = round(time.perf_counter() - t0, 3)
    threads = torch.get_num_threads()
    choice = Choice(faster(ms["render"]), faster(ms["train"]), "probe", cpu_identity()[0],
                    threads, ms, seconds)
    entry = {k: v for k, v in choice.to_dict().items() if k not in ("source", "cached")}
    _write_entry(cache_path(), digest, {**entry, "torch": torch_version(),
                                        "network": network_signature(cfg)})
    return choice


# -- the probe -------------------------------------------------------------------------------
def measure(cfg, model, nerfw: bool) -> dict[str, dict[str, float]]:
    """Best times in ms of the probe's workloads, ``{use: {arithmetic: ms}}``: each run once
    to warm up, then up to `PROBE_REPEATS` times (fewer for a use where bf16 takes
    `DECISIVE_RATIO` times fp32's), interleaved in alternating order so that a slow spell of
    a shared machine does not fall on one arithmetic only."""
    loads = workloads(cfg, model, nerfw)
    for w in loads:
        w.run()
    best = {u: {a: math.inf for a in ARITHMETICS} for u in USES}
    pending = set(USES)
    for round_ in range(PROBE_REPEATS):
        for w in loads if round_ % 2 == 0 else loads[::-1]:
            if w.use in pending:
                best[w.use][w.arithmetic] = min(best[w.use][w.arithmetic], _elapsed_ms(w))
        pending = {u for u in pending if best[u]["bf16"] < DECISIVE_RATIO * best[u]["fp32"]}
        if not pending:
            break
    return {u: {a: round(ms, 3) for a, ms in times.items()} for u, times in best.items()}


def _elapsed_ms(w: Workload) -> float:
    """Wall-clock milliseconds of one run of `w`."""
    t0 = time.perf_counter()
    w.run()
    return (time.perf_counter() - t0) * 1e3


def workloads(cfg, model, nerfw: bool) -> list[Workload]:
    """The probe's workloads on a copy of `model` (CPU): `PROBE_RAYS` rays of random points in
    the scene's content box, with the config's samples per ray. Render: the coarse network
    on the coarse samples and the fine one on coarse + fine (or, for a seeded grid that
    renders by marching, the fine one on `render_samples`), static outputs only, without
    gradients. Train: coarse and fine (with the transient head when `nerfw`) and the backward
    pass of their mean, the histogram codes included."""
    import copy

    import numpy as np
    import torch

    from backends.nerf.fields import mlp_dtype
    from backends.nerf.pipeline import run_network

    net = copy.deepcopy(model).cpu()
    g = torch.Generator().manual_seed(0)
    lo = torch.as_tensor(net.frame.box_min, dtype=torch.float32)
    hi = torch.as_tensor(net.frame.box_max, dtype=torch.float32)
    dirs = torch.nn.functional.normalize(torch.randn(PROBE_RAYS, 3, generator=g), dim=-1)
    d_enc = net.encode_dirs(dirs)
    idx = (net.codes.indices(np.full((PROBE_RAYS, net.codes.bins), 10)) if net.codes is not None
           else None)

    def batch(samples: int):
        pts = lo + torch.rand(PROBE_RAYS * samples, 3, generator=g) * (hi - lo)
        return pts, torch.arange(PROBE_RAYS).repeat_interleave(samples)

    both = cfg.coarse_samples + cfg.fine_samples
    train = [("coarse", batch(cfg.coarse_samples)), ("fine", batch(both))]
    marching = cfg.render_samples > 0 and cfg.grid_seed != "off"
    render = [("fine", batch(cfg.render_samples))] if marching else train

    def do_render(low) -> None:
        with torch.no_grad():
            app = net.codes(idx)[0] if idx is not None else None
            for which, (pts, rows) in render:
                run_network(net, which, pts, rows, d_enc, app, None, low)

    def do_train(low) -> None:
        app, transient = net.codes(idx) if idx is not None else (None, None)
        loss = sum(run_network(net, which, pts, rows, d_enc, app, transient, low,
                               with_transient=nerfw).mean() for which, (pts, rows) in train)
        loss.backward()
        net.zero_grad(set_to_none=True)

    uses = {"render": do_render, "train": do_train}
    return [Workload(u, a, functools.partial(uses[u], mlp_dtype(a))) for u in USES
            for a in ARITHMETICS]


# -- reading it out --------------------------------------------------------------------------
def describe(cfg) -> str:
    """One line on the precision a fit with `cfg` gets on this machine, from the environment,
    the config or the cache file only (no torch, no probe)."""
    asked, source = wanted(cfg)
    if asked != "auto":
        why = f"forced by {ENV}" if source == "forced" else "set in the config"
        return f"precision: {asked} ({why})"
    found = cached_choice(cfg, cfg.threads)
    if found is None:
        return (f"precision: auto, measured at the first fit on this CPU ({cpu_identity()[0]}, "
                f"threads {cfg.threads}) and cached in {cache_path()}")
    return f"precision on this CPU: {summary(found.to_dict())}"


def summary(choice: dict) -> str:
    """A `Choice.to_dict()` as one line: arithmetic per use, where it came from, probe times."""
    text = f"render {choice['render']}, train {choice['train']} ({choice['source']}"
    if choice.get("cpu"):
        text += f", {choice['cpu']}, threads {choice.get('threads')}"
    ms = choice.get("ms") or {}
    times = [f"{u} {' / '.join(f'{a} {ms[u][a]:.1f} ms' for a in ARITHMETICS)}"
             for u in USES if u in ms]
    if times:
        text += f"; probe: {'; '.join(times)}, {choice.get('probe_s', 0.0):.2f} s"
    return text + ")"
