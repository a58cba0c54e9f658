"""The seam between the VPR epoch loop and a training paradigm.

A paradigm (`ugna.synthesis.paradigms`) is an `EpochHooks` strategy object: the loop (`ugna.run.loop`)
asks it for each epoch's `TrainingSets` and calls it before training, after every optimiser
step and after every epoch, with the `TrainContext` that holds the store, the network, the
thresholds, the image cache and the run's seeded generators (draw randomness only from these,
so that resumed runs stay exact). In a distributed run (`TrainContext.world`) every rank calls
every hook with the same state; a hook writes the run's files only on rank 0
(``ctx.world.is_main``) and lets the loop's barrier order the others after it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from ugna.data.frame import Frame
from ugna.data.positives import PairRule, Thresholds
from ugna.data.store import FrameStore
from ugna.distributed import World
from ugna.vpr.config import ModelConfig, TrainConfig
from ugna.vpr.data import ImageCache
from ugna.vpr.evaluate import BatchMemo
from ugna.vpr.model import VPRModel


class LoopConfig(Protocol):
    """What the epoch loop reads of a run's configuration (`ugna.run.config.RunConfig` is
    one; a paradigm reads the rest of it, e.g. ``synthesis`` and ``ue``)."""

    seed: int
    model: ModelConfig
    train: TrainConfig


@dataclass
class TrainingSets:
    """The frames one epoch trains on: queries, the database they are matched against, and
    the rule that removes pairs a query must not be matched with (own-pose views, own-session
    frames: `ugna.data.positives.PairRule`) from its positives and from failure detection."""

    queries: list[Frame]
    database: list[Frame]
    rule: PairRule = PairRule()


def real_training_sets(store: FrameStore) -> TrainingSets:
    """The real train-split queries and database (the regular organisation, nothing synthetic)."""
    return TrainingSets(store.frames(split="train", role="query", synthetic=False),
                        store.frames(split="train", role="database", synthetic=False))


class EpochHooks:
    """What a training paradigm may change in the loop; every method has a no-op default.

    A paradigm (`ugna.synthesis.paradigms`) subclasses this; the loop calls `before_training` once (not
    again on resume), `training_sets` at the start of every epoch, `after_batch` after every
    optimiser step and `after_epoch` after validation. State a paradigm keeps between epochs
    goes through `state_dict` / `load_state_dict` (plain data and tensors) into checkpoints.
    """

    def before_training(self, ctx: "TrainContext") -> None:
        """Once, before epoch 1 (e.g. render augmentations into the store)."""

    def training_sets(self, ctx: "TrainContext") -> TrainingSets:
        """The queries and database of the coming epoch."""
        return real_training_sets(ctx.store)

    def after_batch(self, ctx: "TrainContext", epoch: int, step: int) -> None:
        """After each optimiser step."""

    def after_epoch(self, ctx: "TrainContext", epoch: int, record: dict) -> None:
        """After an epoch's validation, before its checkpoint (e.g. find failures, render)."""

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        """Restore what `state_dict` returned."""


@dataclass
class TrainContext:
    """Everything the loop and a paradigm's hooks share during one run."""

    cfg: LoopConfig
    run_dir: Path
    store: FrameStore
    model: VPRModel
    thresholds: Thresholds
    images: ImageCache
    rng: np.random.Generator
    shuffle: torch.Generator
    progress: bool = True
    world: World = field(default_factory=World)
    """The run's processes (`ugna.distributed`): one by default; with several, every rank
    holds the same context, embeds and mines its share, and only rank 0 writes."""
    trainer: torch.nn.Module | None = None
    """What training steps call: `model` wrapped in DistributedDataParallel when the world
    has several ranks; None = `model` itself."""
    descriptors: BatchMemo = field(default_factory=BatchMemo)
    """Embedding batches of the training sets under the current weights: what an epoch's
    failure search embedded, the next epoch's mining reuses (`ugna.vpr.evaluate.BatchMemo`)."""
