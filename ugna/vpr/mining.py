"""Triplet mining from a descriptor cache (paper section III-C, as NetVLAD-style training does it).

Once per epoch the training queries and database are embedded with the current network
(`DescriptorCache.refresh`). For each query, from that cache:

- **positive** = the database frame nearest in descriptor space among its ground-truth
  positives (within ``pos_dist`` and, when set, ``pos_angle``: `ugna.data.positives`);
- **negatives** = database frames farther than ``neg_dist`` (or in another scene) whose
  descriptor distance violates the margin, ``d(q, n) < d(q, p) + margin``, the hardest
  (nearest) `n_negatives` of them, found with an exact faiss ``IndexFlatL2`` search.

A query without a positive, or without a violating negative, yields no triplet this epoch.
Database frames the epoch's `PairRule` excludes for a query (``ugna.data.positives.excluded``)
are never its positive, and, lying within ``neg_dist``, never its negative.

A query **fails** (`top1_failures`) when its nearest database frame, the excluded ones skipped,
is not one of its positives; a query without positives cannot fail.
pytorch-metric-learning is not used: its miners pick pairs inside a labelled batch, while this
mining is geometric and runs over the whole cached database.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ugna.distributed import World
from ugna.vpr.data import FrameImages
from ugna.vpr.evaluate import BatchMemo, embed_shared, knn
from ugna.vpr.model import VPRModel


@dataclass(frozen=True)
class Triplet:
    """One query with its positive and hard negatives (indices into queries / database)."""

    query: int
    positive: int
    negatives: np.ndarray  # int64 [n <= n_negatives], hardest first


@dataclass
class DescriptorCache:
    """Descriptors of the training queries and database, refreshed once per epoch."""

    queries: np.ndarray  # float32 [Q, D]
    database: np.ndarray  # float32 [N, D]

    @classmethod
    def refresh(cls, model: VPRModel, queries: FrameImages, database: FrameImages,
                batch_size: int, world: World | None = None,
                memo: BatchMemo | None = None) -> "DescriptorCache":
        """Embed both with the current network (shared by the ranks of `world`, whole on each;
        `memo`: batches already embedded with these weights are reused)."""
        world = world or World()
        return cls(embed_shared(model, queries, batch_size, world, memo=memo),
                   embed_shared(model, database, batch_size, world, memo=memo))


def nearest_positive(query: np.ndarray, database: np.ndarray,
                     pos: np.ndarray) -> tuple[int, float]:
    """(database index, L2 distance) of the positive nearest to `query` [D] in descriptor space."""
    d = np.linalg.norm(database[pos].astype(np.float64) - query.astype(np.float64), axis=1)
    best = int(np.argmin(d))
    return int(pos[best]), float(d[best])


def top1_failures(queries: np.ndarray, database: np.ndarray, positives: list[np.ndarray],
                  excluded: list[np.ndarray] | None = None) -> list[int]:
    """Indices of the queries [Q, D] whose top-1 database frame [N, D] (exact L2, the
    `excluded` indices of each query skipped) is not among its `positives`."""
    if len(database) == 0:
        return []
    excluded = excluded or [np.zeros(0, np.int64)] * len(queries)
    _, ranked = knn(database, queries, 1 + max((len(x) for x in excluded), default=0))
    out = []
    for i, (pos, skip) in enumerate(zip(positives, excluded)):
        if len(pos) == 0:
            continue
        allowed = ranked[i][~np.isin(ranked[i], skip) & (ranked[i] >= 0)]
        if not allowed.size or int(allowed[0]) not in set(pos.tolist()):
            out.append(i)
    return out


def mine_triplets(cache: DescriptorCache, positives: list[np.ndarray],
                  non_negatives: list[np.ndarray], n_negatives: int,
                  margin: float) -> list[Triplet]:
    """Triplets for every query that has a positive and at least one margin-violating negative."""
    if len(cache.database) == 0:
        return []
    widest = max((len(n) for n in non_negatives), default=0)
    dist2, ranked = knn(cache.database, cache.queries, n_negatives + widest)
    out = []
    for q, (pos, near) in enumerate(zip(positives, non_negatives)):
        if len(pos) == 0:
            continue
        p, d_pos = nearest_positive(cache.queries[q], cache.database, pos)
        is_negative = ~np.isin(ranked[q], near)
        d_neg = np.sqrt(np.maximum(dist2[q], 0.0))
        hard = ranked[q][is_negative & (d_neg < d_pos + margin)][:n_negatives]
        if hard.size:
            out.append(Triplet(q, p, hard.astype(np.int64)))
    return out


def shared_failures(queries: np.ndarray, database: np.ndarray, positives: list[np.ndarray],
                    excluded: list[np.ndarray], world: World) -> list[int]:
    """`top1_failures` with the queries split into one block per rank of `world`; every rank
    gets every failure, in query order."""
    def block(idx):
        lo, hi = (idx[0], idx[-1] + 1) if len(idx) else (0, 0)
        return [lo + i for i in top1_failures(queries[lo:hi], database, positives[lo:hi],
                                              excluded[lo:hi])]
    return world.map_blocks(range(len(queries)), block)


def shared_triplets(cache: DescriptorCache, positives: list[np.ndarray],
                    non_negatives: list[np.ndarray], n_negatives: int, margin: float,
                    world: World) -> list[Triplet]:
    """`mine_triplets` with the queries split into one block per rank of `world`; every rank
    gets every triplet, in query order."""
    def block(idx):
        lo, hi = (idx[0], idx[-1] + 1) if len(idx) else (0, 0)
        sub = DescriptorCache(cache.queries[lo:hi], cache.database)
        return [Triplet(lo + t.query, t.positive, t.negatives) for t in
                mine_triplets(sub, positives[lo:hi], non_negatives[lo:hi], n_negatives, margin)]
    return world.map_blocks(range(len(cache.queries)), block)
