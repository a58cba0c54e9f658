"""The VPR training loop: triplets mined from a per-epoch descriptor cache, early stopping.

One epoch (paper section III-C): ask the paradigm for the training queries and database
(`EpochHooks.training_sets`), refresh the descriptor cache, mine one triplet per query
(`ugna.vpr.mining`), then step Adam (weight decay) on batches of ``batch_queries`` triplets
with the triplet margin loss (margin 0.1, L2 distances, mean over (query, positive, negative)
triples). After the epoch: validation Recall@1 (val split, `ugna.vpr.evaluate`), early
stopping with patience, ExponentialLR step, the paradigm's `after_epoch` hook, metrics
(JSONL + CSV) and an atomic checkpoint with every RNG state - so `resume_run` continues a
killed run to exactly the numbers of an uninterrupted one. Epoch 0 is the untrained network's
validation. At the end the best checkpoint is evaluated on the test split.

Determinism: seeds for torch / numpy / Python, a seeded torch generator for the shuffling
DataLoader (``num_workers=0``), ``torch.use_deterministic_algorithms(True)`` and fixed torch /
faiss thread counts. Same seed, same machine, same thread count -> the same metrics (only the
``time_s`` fields differ). That holds on the CPU; on CUDA (``train.device``, `ugna.devices`)
the network runs in mixed precision and some kernels have no deterministic version, so
numbers may differ from run to run.

Paradigms plug in as `EpochHooks` strategy objects (`ugna.synthesis.paradigms`); this module knows none.

Distributed (a `ugna.distributed.World` of several ranks, ``ugna train --nproc N`` or
torchrun): every rank runs this loop with the same seeds and the same data; the network is
wrapped in DistributedDataParallel for the training steps (`ugna.vpr.epoch`: the global-batch
rule); embedding, mining, validation and the test evaluation are shared out and gathered.
Rank 0 alone takes the run directory's lock and writes config.yaml, the metrics, the
checkpoints and (through the paradigm) the run's views; the others wait for it at a barrier
after every epoch. Each rank runs `ugna.distributed.rank_threads` torch / faiss threads.
``last.pt`` also keeps every rank's torch RNG state, so a killed run resumed with as many
processes continues as it would have. With one process none of this runs.
"""
from __future__ import annotations

import csv
import io
import json
import math
import random
import time
import warnings
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import faiss
import numpy as np
import torch

from ugna.data.imageio import atomic_write_bytes
from ugna.data.locking import LOCK_FILE, acquire
from ugna.data.positives import Thresholds
from ugna.data.store import FrameStore
from ugna.devices import grad_scaler, resolve_device
from ugna.distributed import World, rank_threads
from ugna.errors import UgnaError
from ugna.metrics import RECALL_NS
from ugna.vpr.checkpoint import (checkpoint_path, load_checkpoint, restore_rng, rng_state,
                                 save_checkpoint)
from ugna.run.config import CONFIG_FILE, RunConfig, with_data
from ugna.vpr.data import ImageCache
from ugna.vpr.epoch import train_epoch, validate
from ugna.vpr.evaluate import evaluate_split, write_result
from ugna.vpr.hooks import EpochHooks, TrainContext, TrainingSets, real_training_sets
from ugna.vpr.model import build_model

__all__ = ["EpochHooks", "TrainContext", "TrainingSets", "real_training_sets", "EarlyStopping",
           "Trainer", "run_dir_lock", "set_determinism"]

METRICS_JSONL = "metrics.jsonl"
METRICS_CSV = "metrics.csv"
COLUMNS = ("epoch", "loss", "triplets", "active_queries", "queries", "database", "lr",
           *(f"val_recall@{n}" for n in RECALL_NS), "best_val_recall@1", "time_s")
"""Column order of metrics.csv (fields a paradigm adds follow)."""


@dataclass
class EarlyStopping:
    """Stop after `patience` epochs without a strict gain of the monitored value."""

    patience: int
    best: float = -math.inf
    best_epoch: int = 0
    bad_epochs: int = 0

    def update(self, value: float, epoch: int) -> bool:
        """Record `value` of `epoch`; True when it is a new best."""
        if value > self.best:
            self.best, self.best_epoch, self.bad_epochs = value, epoch, 0
            return True
        self.bad_epochs += 1
        return False

    @property
    def stop(self) -> bool:
        return self.bad_epochs >= self.patience

    def state_dict(self) -> dict:
        return {"best": self.best, "best_epoch": self.best_epoch, "bad_epochs": self.bad_epochs}

    def load_state_dict(self, state: dict) -> None:
        self.best, self.best_epoch = float(state["best"]), int(state["best_epoch"])
        self.bad_epochs = int(state["bad_epochs"])


@dataclass
class LoopState:
    """The mutable part of a run (all of it goes into ``last.pt``)."""

    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    early: EarlyStopping
    scaler: torch.amp.GradScaler | None = None
    """float16 loss scaling on CUDA (`ugna.devices.grad_scaler`); None elsewhere."""
    epoch: int = 0
    history: list[dict] = field(default_factory=list)
    average: dict | None = None
    """The network's weight average (`TrainConfig.average`; None when off or not begun)."""
    finished: bool = False
    stop_reason: str = ""
    """epochs | early_stop | time_limit, once finished."""


def set_determinism(seed: int, threads: int, device: torch.device | None = None) -> None:
    """Seed torch / numpy / Python, fix thread counts, ask torch for deterministic kernels
    (on a CUDA `device` only where torch has them: a warning, not an error, elsewhere)."""
    random.seed(seed)
    np.random.seed(seed % 2 ** 32)
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True, warn_only=device is not None and device.type == "cuda")
    faiss.omp_set_num_threads(threads)


def run_device(cfg: RunConfig, world: World | None = None) -> torch.device:
    """The torch device of a run (its ``train.device``, checked against this machine); a
    CUDA run of several ranks puts each on its own GPU, ``cuda:LOCAL_RANK``."""
    device = resolve_device(cfg.train.device, "--device (train.device)")
    if world is not None and world.distributed and device.type == "cuda":
        return resolve_device(f"cuda:{world.local_rank}", "--device (train.device), LOCAL_RANK")
    return device


def run_threads(cfg: RunConfig, world: World) -> int:
    """Torch / faiss threads of this process: ``train.num_threads`` for one process, each
    rank's share of the machine otherwise (`ugna.distributed.rank_threads`)."""
    if not world.distributed:
        return cfg.train.num_threads
    return rank_threads(world, cfg.train.rank_threads)


def make_context(cfg: RunConfig, run_dir: Path, store: FrameStore, progress: bool,
                 load_weights: bool = True, world: World | None = None) -> TrainContext:
    """Seeds everything, then builds the model (on the run's device) and the run's generators
    (same order every time; the same on every rank)."""
    world = world or World()
    device = run_device(cfg, world)
    set_determinism(cfg.seed, run_threads(cfg, world), device)
    model = build_model(cfg.model, load_weights, device)
    shuffle = torch.Generator().manual_seed(cfg.seed)
    return TrainContext(cfg, Path(run_dir), store, model, Thresholds.from_meta(store.meta),
                        ImageCache(store, tuple(cfg.model.image_size)),
                        np.random.default_rng(cfg.seed), shuffle, progress and world.is_main,
                        world)


def wrap_for_training(ctx: TrainContext) -> None:
    """Several ranks: DistributedDataParallel around the model for the training steps (it
    starts every rank from rank 0's parameters and buffers); one process: nothing."""
    if ctx.world.distributed:
        from torch.nn.parallel import DistributedDataParallel

        device = ctx.model.device
        ctx.trainer = DistributedDataParallel(
            ctx.model, device_ids=[device.index] if device.type == "cuda" else None)


def make_loop_state(ctx: TrainContext) -> LoopState:
    t = ctx.cfg.train
    params = [p for p in ctx.model.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(params, lr=t.lr, weight_decay=t.weight_decay)
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=t.lr_gamma)
    scaler = grad_scaler(ctx.model.device)
    return LoopState(optimizer, scheduler, EarlyStopping(t.patience),
                     scaler if scaler.is_enabled() else None)


# -- metrics files and checkpoints -------------------------------------------------------------

def write_metrics(run_dir: Path, history: list[dict]) -> None:
    """Rewrite ``metrics.jsonl`` and ``metrics.csv`` from the whole history (atomically)."""
    lines = "".join(json.dumps(r) + "\n" for r in history)
    atomic_write_bytes(run_dir / METRICS_JSONL, lines.encode())
    keys = list(dict.fromkeys([*COLUMNS, *(k for r in history for k in r)]))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=keys, restval="")
    writer.writeheader()
    writer.writerows(history)
    atomic_write_bytes(run_dir / METRICS_CSV, buf.getvalue().encode())


def save_last(ctx: TrainContext, hooks: EpochHooks, state: LoopState) -> None:
    """``last.pt``, written by rank 0 (every rank takes part: their torch RNG states go in)."""
    ranks = ctx.world.all_gather(torch.get_rng_state()) if ctx.world.distributed else None
    if not ctx.world.is_main:
        return
    save_checkpoint(checkpoint_path(ctx.run_dir, "last"), epoch=state.epoch,
                    model=ctx.model.state_dict(), optimizer=state.optimizer.state_dict(),
                    scheduler=state.scheduler.state_dict(), early=state.early.state_dict(),
                    history=state.history, hooks=hooks.state_dict(), finished=state.finished,
                    stop_reason=state.stop_reason,
                    rng=rng_state(ctx.shuffle, ctx.rng),
                    **({"average": state.average} if state.average is not None else {}),
                    **({"scaler": state.scaler.state_dict()} if state.scaler else {}),
                    **({"rank_torch_rng": ranks} if ranks else {}))


def load_last(ctx: TrainContext, hooks: EpochHooks, state: LoopState) -> None:
    ckpt = load_checkpoint(checkpoint_path(ctx.run_dir, "last"))
    ctx.model.load_state_dict(ckpt["model"])
    state.optimizer.load_state_dict(ckpt["optimizer"])
    state.scheduler.load_state_dict(ckpt["scheduler"])
    state.early.load_state_dict(ckpt["early"])
    state.epoch, state.history = int(ckpt["epoch"]), list(ckpt["history"])
    state.finished, state.stop_reason = bool(ckpt["finished"]), str(ckpt["stop_reason"])
    state.average = ckpt.get("average")
    if state.scaler is not None and ckpt.get("scaler"):
        state.scaler.load_state_dict(ckpt["scaler"])
    hooks.load_state_dict(ckpt["hooks"])
    restore_rng(ckpt["rng"], ctx.shuffle, ctx.rng)
    ranks = ckpt.get("rank_torch_rng")
    if ctx.world.distributed and ranks and len(ranks) == ctx.world.size:
        torch.set_rng_state(ranks[ctx.world.rank])


def sync_generators(ctx: TrainContext) -> None:
    """Rank 0's run generators (shuffle, numpy) on every rank, so that hooks that drew from
    them on data which may differ in the last bit between ranks cannot leave them apart."""
    if ctx.world.distributed:
        shuffle, numpy_state = ctx.world.broadcast((ctx.shuffle.get_state(),
                                                    ctx.rng.bit_generator.state))
        ctx.shuffle.set_state(shuffle)
        ctx.rng.bit_generator.state = numpy_state


# -- the run -----------------------------------------------------------------------------------

def end_of_epoch(ctx: TrainContext, hooks: EpochHooks, state: LoopState, record: dict,
                 t0: float) -> None:
    """Validate, early-stop bookkeeping, best checkpoint, LR step, hook, metrics, last checkpoint.

    `t0`: ``time.perf_counter()`` at the start of the epoch (for the record's ``time_s``).
    """
    with evaluated_weights(ctx, state) as weights:
        record.update(validate(ctx))
        if state.early.update(record["val_recall@1"], state.epoch) and ctx.world.is_main:
            save_checkpoint(checkpoint_path(ctx.run_dir, "best"), epoch=state.epoch,
                            model=weights, val=record)
    record["best_val_recall@1"] = state.early.best
    if state.epoch > 0:
        with warnings.catch_warnings():  # an epoch without triplets made no optimiser step
            warnings.filterwarnings("ignore", message=r"Detected call of `lr_scheduler.step\(\)`")
            state.scheduler.step()
        hooks.after_epoch(ctx, state.epoch, record)
        sync_generators(ctx)
    record["time_s"] = time.perf_counter() - t0
    record = ctx.world.broadcast(record)  # rank 0's record (its time) is the run's
    state.history.append(record)
    if ctx.world.is_main:
        write_metrics(ctx.run_dir, state.history)
    save_last(ctx, hooks, state)
    ctx.world.barrier()  # nobody reads the next epoch's store before rank 0 has written it


@contextmanager
def evaluated_weights(ctx: TrainContext, state: LoopState) -> Iterator[dict]:
    """The block runs with the weights that are evaluated in the model - the trained ones, or
    with `TrainConfig.average` their average, updated here with this epoch's weights - and
    yields them (a state dict); the trained weights are back in the model afterwards."""
    decay = ctx.cfg.train.average
    if decay <= 0:
        yield ctx.model.state_dict()
        return
    trained = {k: v.detach().clone() for k, v in ctx.model.state_dict().items()}
    state.average = update_average(state.average, trained, decay)
    ctx.model.load_state_dict(state.average)
    try:
        yield state.average
    finally:
        ctx.model.load_state_dict(trained)


def update_average(average: dict | None, weights: dict, decay: float) -> dict:
    """avg <- decay x avg + (1 - decay) x weights for floating tensors (integer ones, such as
    BatchNorm's batch counts, take the latest value); the first call copies `weights`."""
    if average is None:
        return {k: v.clone() for k, v in weights.items()}
    return {k: (decay * average[k] + (1 - decay) * v) if v.is_floating_point() else v.clone()
            for k, v in weights.items()}


def stop_reason(cfg: RunConfig, state: LoopState) -> str:
    """Why training must stop now ('' = go on): epoch limit, early stopping or time limit."""
    if state.epoch >= cfg.train.epochs:
        return "epochs"
    if state.early.stop:
        return "early_stop"
    minutes = sum(r.get("time_s") or 0.0 for r in state.history) / 60
    if cfg.train.time_limit_min > 0 and minutes >= cfg.train.time_limit_min:
        return "time_limit"
    return ""


def train_loop(ctx: TrainContext, hooks: EpochHooks, state: LoopState) -> None:
    """Epochs from ``state.epoch + 1`` until the epoch limit, early stopping or the time limit."""
    if not state.history:  # epoch 0: the untrained network
        t0 = time.perf_counter()
        hooks.before_training(ctx)
        ctx.world.barrier()
        record = {"epoch": 0, "lr": state.optimizer.param_groups[0]["lr"]}
        end_of_epoch(ctx, hooks, state, record, t0)
    while not (reason := stop_reason(ctx.cfg, state)):
        t0 = time.perf_counter()
        state.epoch += 1
        record = {"epoch": state.epoch, "lr": state.optimizer.param_groups[0]["lr"]}
        record.update(train_epoch(ctx, hooks, state.optimizer, state.epoch, state.scaler))
        end_of_epoch(ctx, hooks, state, record, t0)
        if ctx.progress:
            print(f"epoch {state.epoch}: loss {record['loss']:.4f}, val R@1 "
                  f"{record['val_recall@1']:.1f} (best {state.early.best:.1f} at epoch "
                  f"{state.early.best_epoch})", flush=True)
    state.finished, state.stop_reason = True, reason
    save_last(ctx, hooks, state)


def final_evaluation(ctx: TrainContext, state: LoopState, split: str = "test") -> dict:
    """Evaluate the best checkpoint on `split`; writes ``eval-<split>.json`` and its plot."""
    best = load_checkpoint(checkpoint_path(ctx.run_dir, "best"))
    ctx.model.load_state_dict(best["model"])
    result = evaluate_split(ctx.model, ctx.store, split, ctx.cfg.train.eval_batch, ctx.images,
                            world=ctx.world)
    result.update(run_summary(ctx.cfg, state.history, int(best["epoch"]), "best"))
    result["stop_reason"] = state.stop_reason
    if ctx.world.is_main:
        write_result(result, ctx.run_dir)
    return result


def run_summary(cfg: RunConfig, history: list[dict], epoch: int, checkpoint: str) -> dict:
    """Run fields stored beside every evaluation result."""
    seconds = sum(r.get("time_s") or 0.0 for r in history)
    return {"title": f"{cfg.model.network} ({cfg.paradigm}), {checkpoint} = epoch {epoch}",
            "network": cfg.model.network, "paradigm": cfg.paradigm, "seed": cfg.seed,
            "checkpoint": checkpoint, "epoch": epoch, "epochs_run": len(history) - 1,
            "train_seconds": seconds, "data": cfg.data}


class Trainer:
    """The epoch loop of one run directory: builds the context (seeds, model, generators) and
    the loop state (optimiser, scheduler, early stopping), continues from ``last.pt`` when
    resuming, trains to the end (`train_loop`: epochs, the hooks' ``after_epoch``, metrics and
    checkpoints) and evaluates the best checkpoint on the test split. It neither checks inputs
    nor locks: `ugna.run.session.RunSession` does that, once, before it makes a trainer.

    `open_store(data, run_dir)`: how it opens its store (default: the dataset's frame store);
    `world`: the run's processes (rank 0 writes)."""

    def __init__(self, cfg: RunConfig, run_dir: Path, hooks: EpochHooks, progress: bool = True,
                 open_store=None, world: World | None = None):
        self.cfg, self.run_dir, self.hooks, self.progress = cfg, Path(run_dir), hooks, progress
        self.open_store = open_store or (lambda data, run: FrameStore.open(data))
        self.world = world or World()

    def run(self, resume: bool) -> dict:
        """Train (from ``last.pt`` when `resume`) and return the test result."""
        world, hooks = self.world, self.hooks
        # rank 0 opens first: it becomes the writer of the stores; the others open them read-only
        with world.rank0_first(lambda: self.open_store(self.cfg.data, self.run_dir)) as store:
            ctx = make_context(self.cfg, self.run_dir, store, self.progress,
                               load_weights=not resume, world=world)
            state = make_loop_state(ctx)
            if resume:
                load_last(ctx, hooks, state)
            wrap_for_training(ctx)
            if not state.finished:
                train_loop(ctx, hooks, state)
            result = final_evaluation(ctx, state)
            world.barrier()  # rank 0 has written the result before anyone closes the stores
            if world.distributed and not world.is_main:
                store.close()  # the readers first: the writer, closing last, folds the WAL away
            world.barrier()
            return result


def check_new_run_dir(run_dir: Path, locked: bool = False) -> None:
    """A new run needs a new or empty directory (one clear error otherwise; a directory that
    another process is running a run in is refused as such, naming its PID). `locked`: this
    process holds its lock (the lock file is ours)."""
    if not locked and (run_dir / LOCK_FILE).exists():
        acquire(run_dir, "run directory").release()
    if run_dir.exists() and any(p.name != LOCK_FILE for p in run_dir.iterdir()):
        hint = " (resume it with --resume)" if (run_dir / CONFIG_FILE).is_file() else ""
        raise UgnaError(f"run directory {run_dir} is not empty{hint}; choose another --out")


def resolve_data(cfg: RunConfig, progress: bool = True) -> RunConfig:
    """`cfg` with its dataset as an absolute path; empty = the embedded default world
    (generated and cached on first use)."""
    if not cfg.data:
        from ugna.data.synth import default_world

        cfg = with_data(cfg, str(default_world(progress=progress)))
    return with_data(cfg, str(Path(cfg.data).resolve()))


def check_run_inputs(cfg: RunConfig) -> None:
    """What a run reads before it writes anything: its device is here, the dataset is a frame
    store that can be trained and evaluated (`ugna.data.info.layout_problem`) and the trunk
    weights file (if any) loads into the trunk (each failure one error naming the option or
    file), so that nothing is fitted or rendered for a run that cannot finish."""
    from ugna.vpr.backbones import build_backbone

    from ugna.data.info import LAYOUT_HINT, POSITIONS_ONLY, layout_problem
    from ugna.synthesis.paradigms import paradigm_class

    run_device(cfg)
    with FrameStore.open(cfg.data) as store:
        problem = layout_problem(store)
        positions_only = store.meta.get("poses") == POSITIONS_ONLY
    if problem:
        raise UgnaError(f"{cfg.data}: cannot train on this dataset: {problem}; {LAYOUT_HINT}")
    if positions_only and paradigm_class(cfg.paradigm).renders:
        raise UgnaError(f"{cfg.data}: the {cfg.paradigm} paradigm renders novel views and needs "
                        "6-DoF camera poses, but this store has positions only (a VPR folder "
                        "import); train it with --paradigm regular or yu, or pose the images "
                        "with SfM (`ugna data import images SRC DST`)")
    if cfg.model.trunk.weights:
        build_backbone(cfg.model.trunk, load=True)


@contextmanager
def run_dir_lock(run_dir: Path, new: bool) -> Iterator[None]:
    """Hold the run directory's lock for the block: one writer per run directory, a second one
    refused at once naming the holder's PID (`ugna.data.locking`; a killed holder's lock goes
    with it). A `new` run's directory must be empty; it is made here, and removed again if the
    block fails before the run's config is saved, so nothing half-made blocks a rerun."""
    run_dir = Path(run_dir)
    if not new and not (run_dir / CONFIG_FILE).is_file():
        raise UgnaError(f"{run_dir} is not a VPR run directory (no {CONFIG_FILE})")
    made = new and not run_dir.exists()
    lock = acquire(run_dir, "run directory", create=new)
    try:
        if new:
            check_new_run_dir(run_dir, locked=True)
        yield
    except BaseException:
        if made and not (run_dir / CONFIG_FILE).exists():
            (run_dir / LOCK_FILE).unlink(missing_ok=True)  # we hold it: nobody takes it meanwhile
            with suppress(OSError):
                run_dir.rmdir()
        raise
    finally:
        lock.release()
