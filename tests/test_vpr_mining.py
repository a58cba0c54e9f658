"""Triplet mining from the descriptor cache: planted descriptors, known answers."""
import numpy as np
import pytest

from ugna.vpr.mining import DescriptorCache, mine_triplets

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run


def unit(v) -> np.ndarray:
    v = np.asarray(v, np.float32)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def planted():
    """One query; database 0-2 are geographic positives, 3 is near (neither), 4-9 are negatives."""
    q = unit([[1, 0, 0, 0]])
    db = unit([[0.2, 1, 0, 0],      # 0 positive, far in descriptor space
               [0.9, 0.2, 0, 0],    # 1 positive, nearest positive
               [0.5, 0.5, 0, 0],    # 2 positive
               [1, 0.01, 0, 0],     # 3 within neg_dist, not a positive: never a negative
               [1, 0.05, 0, 0],     # 4 negative, hardest
               [1, 0.3, 0, 0],      # 5 negative, violates the margin
               [1, 0.1, 0.1, 0],    # 6 negative, violates
               [0, 0, 1, 0],        # 7 negative, easy
               [0, 0, 0, 1],        # 8 negative, easy
               [-1, 0, 0, 0]])      # 9 negative, easy
    return DescriptorCache(q, db), [np.array([0, 1, 2])], [np.array([0, 1, 2, 3])]


def test_positive_is_nearest_in_descriptor_space_and_negatives_violate_the_margin():
    cache, pos, near = planted()
    (t,) = mine_triplets(cache, pos, near, n_negatives=10, margin=0.1)
    assert t.query == 0 and t.positive == 1
    d = np.linalg.norm(cache.database - cache.queries[0], axis=1)
    assert set(t.negatives.tolist()) == {i for i in range(4, 10) if d[i] < d[1] + 0.1}
    assert 3 not in t.negatives and 7 not in t.negatives
    assert list(t.negatives) == sorted(t.negatives, key=lambda i: d[i])  # hardest first


def test_at_most_n_negatives_and_queries_without_triplets_are_skipped():
    cache, pos, near = planted()
    (t,) = mine_triplets(cache, pos, near, n_negatives=2, margin=0.1)
    assert t.negatives.tolist() == [4, 6]
    assert mine_triplets(cache, pos, near, n_negatives=10, margin=-1.0) == []  # nothing violates
    assert mine_triplets(cache, [np.array([], dtype=int)], near, 10, 0.1) == []  # no positive


def test_negatives_are_found_beyond_many_non_negatives():
    rng = np.random.default_rng(0)
    q = unit(rng.normal(size=(3, 8)))
    db = unit(np.concatenate([q[0] + 0.01 * rng.normal(size=(40, 8)), rng.normal(size=(20, 8))]))
    near = [np.arange(40)] * 3  # the 40 nearest are all within neg_dist of query 0
    pos = [np.array([0])] * 3
    triplets = mine_triplets(DescriptorCache(q, db), pos, near, n_negatives=5, margin=10.0)
    assert len(triplets) == 3
    assert all(len(t.negatives) == 5 and t.negatives.min() >= 40 for t in triplets)
