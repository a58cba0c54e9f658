"""Recall@N evaluation, as the common VPR harness does it.

Database and queries of one split are embedded **separately** (batches of ``eval_batch``
frames in store order: CricaVPR's descriptors depend on it, so it is recorded in every
result); each query's database frames are ranked by exact L2 distance (faiss
``IndexFlatL2``); positives come from `ugna.data.positives` (radius search, inclusive, within
``pos_dist`` and, when set, ``pos_angle``); Recall@{1, 5, 10, 20} x 100 is reported with the
thresholds beside every number, for all queries and for each viewpoint group the store's meta
names (the embedded world: ``aligned`` vs ``shifted`` test sessions).
"""
from __future__ import annotations

import json
from pathlib import Path

import faiss
import numpy as np
import torch
from tqdm import tqdm

from ugna.data.frame import Frame
from ugna.data.positives import Thresholds, positives
from ugna.data.store import FrameStore
from ugna.devices import autocast
from ugna.distributed import World
from ugna.errors import UgnaError
from ugna.metrics import RECALL_NS, chance_recall_at_n, recall_at_n
from ugna.vpr.data import FrameImages, ImageCache
from ugna.vpr.model import VPRModel

CURVE_MAX_N = 20


class BatchMemo:
    """Descriptors of whole embedding batches, valid while the network's weights stay as they
    were: the training queries and database are embedded after an epoch to find its failures
    and again, with the same weights, to mine the next epoch's triplets; the batches both
    embeddings share (same images, same order) are computed once. Keyed by the images'
    digests (`ImageCache.digest`), so a reused batch is the one the network saw, and cleared
    as soon as any parameter or buffer of the network changed (an optimiser step, BatchNorm
    statistics, a loaded checkpoint): a descriptor it returns is bit for bit the one a fresh
    embedding would give, batch-dependent networks (CricaVPR) included."""

    def __init__(self) -> None:
        self._state: tuple | None = None
        self._batches: dict[tuple, np.ndarray] = {}
        self.hits = self.misses = 0

    @staticmethod
    def weights_state(model: torch.nn.Module) -> tuple:
        """Changes whenever a tensor of `model` is replaced or modified in place (the tensors'
        storage and autograd version counters)."""
        tensors = [*model.parameters(), *model.buffers()]
        return (id(model), tuple((t.data_ptr(), t._version) for t in tensors))

    def sync(self, model: torch.nn.Module) -> None:
        """Forget every batch if `model`'s state is not the one they were embedded with."""
        state = self.weights_state(model)
        if state != self._state:
            self._state, self._batches = state, {}

    def lookup(self, key: tuple) -> np.ndarray | None:
        """The batch's descriptors under the state of the last `sync`, or None."""
        found = self._batches.get(key)
        self.hits += found is not None
        self.misses += found is None
        return found

    def store(self, key: tuple, descriptors: np.ndarray) -> None:
        self._batches[key] = descriptors


def embed(model: VPRModel, images: FrameImages, batch_size: int, progress: bool = False,
          desc: str = "embed", memo: BatchMemo | None = None) -> np.ndarray:
    """Descriptors float32 [N, D] of `images` in order, in eval mode, `batch_size` at a time,
    on the model's device (mixed precision on CUDA: `ugna.devices.autocast`). `memo`: reuse
    the batches it holds for the current weights, and keep the new ones there."""
    model.eval()
    device = model.device
    out = [np.zeros((0, model.descriptor_dim), np.float32)]
    if memo is not None:
        memo.sync(model)  # embedding changes no weights: once per call
    starts = range(0, len(images), batch_size)
    with torch.inference_mode(), autocast(device):
        for lo in tqdm(starts, desc=desc, disable=not progress, leave=False):
            idx = range(lo, min(lo + batch_size, len(images)))
            key = None if memo is None else tuple(images.cache.digest(images.frames[i])
                                                  for i in idx)
            found = None if memo is None else memo.lookup(key)
            if found is None:
                batch = images.batch(idx)
                if device.type == "cuda":
                    batch = batch.pin_memory()
                found = model(batch.to(device, non_blocking=True)).float().cpu().numpy()
                if memo is not None:
                    memo.store(key, found)
            out.append(found)
    return np.concatenate(out)


def embed_shared(model: VPRModel, images: FrameImages, batch_size: int, world: World,
                 progress: bool = False, desc: str = "embed",
                 memo: BatchMemo | None = None) -> np.ndarray:
    """`embed` with the work shared by the ranks of `world`: each embeds a contiguous block of
    whole batches (the batches one process would make, so batch-dependent descriptors agree)
    and every rank gets all descriptors, in order. One process: `embed` itself. `memo`: as
    `embed`'s (each rank's own)."""
    if not world.distributed:
        return embed(model, images, batch_size, progress, desc, memo)
    lo, hi = world.block(len(images), batch_size)
    part = embed(model, FrameImages(images.frames[lo:hi], images.cache), batch_size,
                 progress and world.is_main, desc, memo)
    return np.concatenate(world.all_gather(part))


def knn(database: np.ndarray, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact L2 kNN: (squared distances float32 [Q, k], database indices int64 [Q, k])."""
    index = faiss.IndexFlatL2(database.shape[1])
    index.add(np.ascontiguousarray(database, dtype=np.float32))
    return index.search(np.ascontiguousarray(queries, dtype=np.float32), min(k, len(database)))


def query_groups(meta: dict, queries: list[Frame]) -> dict[str, np.ndarray]:
    """Boolean masks over `queries`: ``all`` plus each group of the meta's ``viewpoint_groups``."""
    groups = {"all": np.ones(len(queries), bool)}
    sessions = np.array([q.session for q in queries])
    for name, members in (meta.get("viewpoint_groups") or {}).items():
        mask = np.isin(sessions, list(members))
        if mask.any():
            groups[name] = mask
    return groups


def recall_report(ranked: np.ndarray, pos: list[np.ndarray], groups: dict[str, np.ndarray],
                  n_database: int) -> dict:
    """Per group: query count, Recall@N, the Recall@1..20 curve and a random ranking's recall."""
    curve_ns = tuple(range(1, CURVE_MAX_N + 1))
    out = {}
    for name, mask in groups.items():
        idx = np.flatnonzero(mask)
        sub_pos = [pos[i] for i in idx]
        n_pos = np.array([len(p) for p in sub_pos])
        curve = recall_at_n(ranked[idx], sub_pos, curve_ns)
        out[name] = {"queries": int(len(idx)), "without_positive": int(np.sum(n_pos == 0)),
                     "recall": {str(n): curve[n] for n in RECALL_NS},
                     "chance": {str(n): v for n, v in
                                chance_recall_at_n(n_pos, n_database).items()},
                     "curve": [curve[n] for n in curve_ns]}
    return out


def evaluate_split(model: VPRModel, store: FrameStore, split: str, eval_batch: int,
                   cache: ImageCache | None = None, progress: bool = False,
                   world: World | None = None) -> dict:
    """Recall@N of `model` on the real frames of `split` (see the module docstring); the
    ranks of `world` share the embedding and all get the result."""
    world = world or World()
    th = Thresholds.from_meta(store.meta)
    database = store.frames(split=split, role="database", synthetic=False)
    queries = store.frames(split=split, role="query", synthetic=False)
    if not database or not queries:
        raise UgnaError(f"{store.root}: split {split!r} has {len(database)} database and "
                        f"{len(queries)} query frames; both are needed to evaluate")
    cache = cache or ImageCache(store, tuple(model.cfg.image_size))
    db_desc = embed_shared(model, FrameImages(database, cache), eval_batch, world, progress,
                           f"{split} database")
    q_desc = embed_shared(model, FrameImages(queries, cache), eval_batch, world, progress,
                          f"{split} queries")
    _, ranked = knn(db_desc, q_desc, CURVE_MAX_N)
    pos = positives(queries, database, th)
    report = recall_report(ranked, pos, query_groups(store.meta, queries), len(database))
    return {"split": split, "thresholds": thresholds_dict(th), "eval_batch": eval_batch,
            "batch_dependent": model.batch_dependent, "database": len(database),
            "groups": report, "per_query": per_query(queries, ranked, pos, database)}


def per_query(queries: list[Frame], ranked: np.ndarray, pos: list[np.ndarray],
              database: list[Frame]) -> dict:
    """Each query's name, the rank (1-based) of its first positive among the top
    `CURVE_MAX_N` (0 = none there) and the name of its top-1 database frame: what paired
    comparisons of two runs and the qualitative retrieval sheet need."""
    ranks = []
    for row, p in zip(ranked, pos):
        hit = np.flatnonzero(np.isin(row, p))
        ranks.append(int(hit[0]) + 1 if hit.size else 0)
    return {"names": [q.name for q in queries], "first_positive_rank": ranks,
            "top1": [database[int(row[0])].name for row in ranked]}


def thresholds_dict(th: Thresholds) -> dict:
    return {"pos_dist": th.pos_dist, "pos_angle": th.pos_angle, "neg_dist": th.neg_dist,
            "units": th.units, "text": th.describe()}


def short_thresholds(th: dict) -> str:
    """'<=6m,<=45deg' style thresholds for a table cell ('<=1.004 units,any' in capture
    units)."""
    ang = "any" if th["pos_angle"] is None else f"<={th['pos_angle']:g}deg"
    unit = "m" if th.get("units", "m") == "m" else " units"
    return f"<={th['pos_dist']:g}{unit},{ang}"


def format_recall(result: dict) -> str:
    """A plain-text table of a result: one row per query group, thresholds on every row."""
    th = short_thresholds(result["thresholds"])
    head = (f"{result['split']} split: {result['database']} database frames; "
            f"{result['thresholds']['text']}; eval batch {result['eval_batch']}"
            f"{' (descriptors depend on it)' if result['batch_dependent'] else ''}")
    cols = "".join(f"{'R@' + str(n):>8}" for n in RECALL_NS)
    lines = [head, f"{'group':<10}{'queries':>8}{cols}{'chance R@1':>12}  positives"]
    for name, g in result["groups"].items():
        vals = "".join(f"{g['recall'][str(n)]:>8.1f}" for n in RECALL_NS)
        lines.append(f"{name:<10}{g['queries']:>8}{vals}{g['chance']['1']:>12.1f}  {th}")
    return "\n".join(lines)


def write_result(result: dict, run_dir: Path) -> tuple[Path, Path]:
    """``eval-<split>.json`` and ``recall-<split>.png`` in `run_dir`."""
    from ugna.data.imageio import atomic_write_bytes

    split = result["split"]
    json_path = Path(run_dir) / f"eval-{split}.json"
    atomic_write_bytes(json_path, (json.dumps(result, indent=2) + "\n").encode())
    from ugna.report.figures import plot_recall

    return json_path, plot_recall(result, Path(run_dir) / f"recall-{split}.png")
