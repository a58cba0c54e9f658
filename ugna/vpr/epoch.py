"""One training epoch: mine triplets from a fresh descriptor cache, then step the optimiser.

Each image of a batch is embedded once: the batch holds the triplets' queries first, then the
sorted union of their positives and negatives (so CricaVPR's cross-image encoder attends across
exactly these images during training; evaluation batches are ``eval_batch`` frames in store
order). The loss is the mean triplet margin loss (L2 distances) over every (query, positive,
negative) of the batch.

Every epoch also records what its training signal was made of (so that a degenerate one shows):
``triplets``, ``failing_queries`` (queries whose top-1 at mining time is not a positive), and of
the mined positives the share from the query's own session (``positives_own_session``) and the
median viewpoint change from the query (``positive_shift_m``, ``positive_turn_deg``).

Distributed (``ctx.world`` with several ranks, `ugna.distributed`): the descriptor cache, the
mining and the failure count are shared out in query blocks and gathered, so every rank holds
the same triplets; every rank draws the same seeded shuffle, so all see the same sequence of
global batches. **The global-batch rule**: ``train.batch_queries`` is the batch of one
optimiser step over all ranks together (as in a 1-process run); each global batch is cut into
contiguous per-rank parts (sizes differ by at most one), each rank embeds its part's queries
and their positives / negatives, and its loss is its part's *sum* of triplet losses x
world size / the global batch's number of (query, positive, negative) triples, so that
DistributedDataParallel's gradient average is the gradient of the global batch's mean loss -
the 1-process step. What differs from one process: BatchNorm (and CricaVPR's cross-image
attention) see one rank's part, not the whole batch; a rank whose part is empty (a final
batch smaller than the world) steps with a zero-weighted loss so that its collectives match.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader
from tqdm import tqdm

from ugna.cameras import viewing_angle_deg
from ugna.data.frame import Frame
from ugna.data.positives import training_pairs
from ugna.devices import autocast, optimiser_step
from ugna.metrics import RECALL_NS
from ugna.vpr.data import FrameImages
from ugna.vpr.evaluate import evaluate_split
from ugna.vpr.hooks import EpochHooks, TrainContext, TrainingSets
from ugna.vpr.mining import DescriptorCache, Triplet, shared_failures, shared_triplets


def triplet_loss(desc: torch.Tensor, batch: list[Triplet], n_queries: int,
                 db_slot: dict[int, int], margin: float,
                 reduction: str = "mean") -> tuple[torch.Tensor, int]:
    """Mean (or, `reduction` "sum", summed) triplet margin loss over every (query, positive,
    negative) of `batch`.

    `desc`: [n_queries + n_db, D], the batch's queries first (in `batch` order), then its
    database frames at the rows `db_slot` maps database indices to.
    """
    anchor, pos, neg = [], [], []
    for row, t in enumerate(batch):
        for n in t.negatives:
            anchor.append(row)
            pos.append(n_queries + db_slot[t.positive])
            neg.append(n_queries + db_slot[int(n)])
    a, p, n = (torch.tensor(i, dtype=torch.long, device=desc.device) for i in (anchor, pos, neg))
    return (F.triplet_margin_loss(desc[a], desc[p], desc[n], margin=margin, reduction=reduction),
            len(anchor))


def train_step(ctx: TrainContext, optimizer: torch.optim.Optimizer, batch: list[Triplet],
               queries: FrameImages, database: FrameImages,
               scaler: torch.amp.GradScaler | None = None) -> tuple[float, int]:
    """One optimiser step on a batch of triplets; each image is embedded once, on the model's
    device (forward in mixed precision on CUDA, the loss in float32; `scaler`: the run's
    `ugna.devices.grad_scaler`, None = no loss scaling)."""
    desc, index = embed_triplets(ctx.model, ctx.model.device, batch, queries, database)
    loss, n = triplet_loss(desc, batch, len(batch), index, ctx.cfg.train.margin)
    optimizer.zero_grad(set_to_none=True)
    optimiser_step(loss, optimizer, scaler)
    return float(loss.detach()), n


def embed_triplets(net: torch.nn.Module, device: torch.device, batch: list[Triplet],
                   queries: FrameImages, database: FrameImages) -> tuple[torch.Tensor, dict]:
    """Descriptors (float32) of a batch's queries, then of the database frames it uses (each
    image once; forward in mixed precision on CUDA) and database id -> its slot among them."""
    db_ids = sorted({t.positive for t in batch} | {int(n) for t in batch for n in t.negatives})
    images = torch.cat([queries.batch([t.query for t in batch]), database.batch(db_ids)])
    net.train()
    with autocast(device):
        desc = net(images.to(device, non_blocking=True))
    return desc.float(), {d: i for i, d in enumerate(db_ids)}


def rank_part(batch: list[Triplet], ctx: TrainContext) -> list[Triplet]:
    """This rank's contiguous part of a global batch (the global-batch rule above)."""
    lo, hi = ctx.world.block(len(batch))
    return batch[lo:hi]


def shared_train_step(ctx: TrainContext, optimizer: torch.optim.Optimizer, batch: list[Triplet],
                      queries: FrameImages, database: FrameImages,
                      scaler: torch.amp.GradScaler | None = None) -> tuple[float, int]:
    """This rank's half of one distributed optimiser step on the global `batch` (the
    global-batch rule above); returns this rank's (sum of triplet losses, triples)."""
    part = rank_part(batch, ctx)
    used = part or batch[:1]  # an empty part still runs forward / backward: DDP's all-reduce
    desc, index = embed_triplets(ctx.trainer, ctx.model.device, used, queries, database)
    total, n = triplet_loss(desc, used, len(used), index, ctx.cfg.train.margin, reduction="sum")
    triples = sum(len(t.negatives) for t in batch)
    weight = ctx.world.size / triples if part else 0.0
    optimizer.zero_grad(set_to_none=True)
    optimiser_step(total * weight, optimizer, scaler)
    return (float(total.detach()), n) if part else (0.0, 0)


def epoch_queries(ctx: TrainContext, n_queries: int) -> np.ndarray:
    """Indices of the queries this epoch trains on (a seeded subset if queries_per_epoch)."""
    k = ctx.cfg.train.queries_per_epoch
    if 0 < k < n_queries:
        return np.sort(ctx.rng.choice(n_queries, size=k, replace=False))
    return np.arange(n_queries)


def mine_epoch(ctx: TrainContext, sets: TrainingSets,
               database: FrameImages) -> tuple[list[Triplet], int, int]:
    """(triplets of this epoch, number of queries considered, how many of them fail), from a
    fresh descriptor cache (embedding batches the last failure search already embedded with
    these weights are reused: ``ctx.descriptors``); the epoch's `PairRule` (``sets.rule``)
    applies to both."""
    chosen = epoch_queries(ctx, len(sets.queries))
    q_frames = [sets.queries[i] for i in chosen]
    cache = DescriptorCache.refresh(ctx.model, FrameImages(q_frames, ctx.images), database,
                                    ctx.cfg.train.eval_batch, ctx.world, ctx.descriptors)
    t = ctx.cfg.train
    pos, near, excl = training_pairs(q_frames, sets.database, ctx.thresholds, sets.rule)
    triplets = shared_triplets(cache, pos, near, t.negatives, t.margin, ctx.world)
    failing = shared_failures(cache.queries, cache.database, pos, excl, ctx.world)
    remap = [Triplet(int(chosen[tr.query]), tr.positive, tr.negatives) for tr in triplets]
    return remap, len(chosen), len(failing)


def positive_diagnostics(triplets: list[Triplet], queries: list[Frame],
                         database: list[Frame]) -> dict:
    """Of the mined positives: the share from the query's own session and the median camera
    shift (world units) and turn (degrees) from the query; None without triplets."""
    if not triplets:
        return {"positives_own_session": None, "positive_shift_m": None,
                "positive_turn_deg": None}
    q = [queries[t.query] for t in triplets]
    p = [database[t.positive] for t in triplets]
    shift = [float(np.linalg.norm(a.camera.center - b.camera.center)) for a, b in zip(q, p)]
    turn = [float(viewing_angle_deg(a.camera.forward, b.camera.forward)) for a, b in zip(q, p)]
    return {"positives_own_session": float(np.mean([a.session == b.session for a, b in zip(q, p)])),
            "positive_shift_m": float(np.median(shift)), "positive_turn_deg": float(np.median(turn))}


def shuffled_batches(n: int, batch_size: int, generator: torch.Generator) -> list[torch.Tensor]:
    """Index batches of a seeded shuffle of range(n); none when n = 0 (every query already
    satisfies the margin: nothing to train on this epoch)."""
    if n == 0:
        return []
    return list(DataLoader(range(n), batch_size=batch_size, shuffle=True, generator=generator,
                           num_workers=0))


def train_epoch(ctx: TrainContext, hooks: EpochHooks, optimizer: torch.optim.Optimizer,
                epoch: int, scaler: torch.amp.GradScaler | None = None) -> dict:
    """Mine, then train one epoch; returns the epoch's training statistics (`scaler`: as
    `train_step`'s)."""
    sets = hooks.training_sets(ctx)
    queries = FrameImages(sets.queries, ctx.images)
    database = FrameImages(sets.database, ctx.images)
    triplets, considered, failing = mine_epoch(ctx, sets, database)
    batches = shuffled_batches(len(triplets), ctx.cfg.train.batch_queries, ctx.shuffle)
    bar = tqdm(total=len(batches), desc=f"epoch {epoch}/{ctx.cfg.train.epochs}", unit="batch",
               disable=not ctx.progress)
    step_fn = shared_train_step if ctx.world.distributed else train_step
    losses, weights = [], []
    for step, idx in enumerate(batches):
        batch = [triplets[int(i)] for i in idx]
        loss, n = step_fn(ctx, optimizer, batch, queries, database, scaler)
        losses.append(loss)
        weights.append(n)
        bar.update(1)
        bar.set_postfix(loss=f"{loss / max(n, 1) if ctx.world.distributed else loss:.4f}")
        hooks.after_batch(ctx, epoch, step)
    bar.close()
    ctx.world.broadcast_buffers(ctx.model)  # ranks saw different batches: rank 0's BN statistics
    mean, n_triples = epoch_loss(ctx, losses, weights)
    return {"loss": mean, "triplets": n_triples, "active_queries": len(triplets),
            "queries": considered, "database": len(sets.database), "failing_queries": failing,
            **positive_diagnostics(triplets, sets.queries, sets.database)}


def epoch_loss(ctx: TrainContext, losses: list[float], weights: list[int]) -> tuple[float, int]:
    """(mean triplet loss over the epoch's triples, number of triples). One process: the
    triple-weighted mean of its batch means; several: every rank's loss sums and triple
    counts added up (`shared_train_step` returns sums), which is the same quantity."""
    if not ctx.world.distributed:
        mean = float(np.average(losses, weights=weights)) if losses else 0.0
        return mean, int(sum(weights))
    total, n = ctx.world.all_sum([sum(losses), sum(weights)])
    return (total / n if n else 0.0), int(n)


def validate(ctx: TrainContext) -> dict:
    """Validation Recall@N (val split) as flat ``val_recall@N`` fields."""
    result = evaluate_split(ctx.model, ctx.store, "val", ctx.cfg.train.eval_batch, ctx.images,
                            world=ctx.world)
    return {f"val_recall@{n}": result["groups"]["all"]["recall"][str(n)] for n in RECALL_NS}
