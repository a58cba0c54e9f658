"""Recall@N and the evaluation pieces, checked against brute force."""
import json
import math

import numpy as np
import pytest

from ugna.data.store import FrameStore
from ugna.metrics import chance_recall_at_n, recall_at_n
from ugna.report.figures import plot_recall
from ugna.vpr.evaluate import format_recall, knn, query_groups, recall_report

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run


def brute_recall(db: np.ndarray, q: np.ndarray, pos: list[np.ndarray], n: int) -> float:
    """Recall@n x 100 the slow way: full distance matrix, full sort, a loop."""
    hits = 0
    for i in range(len(q)):
        d = ((db - q[i]) ** 2).sum(axis=1)
        top = np.argsort(d, kind="stable")[:n]
        hits += any(t in set(pos[i].tolist()) for t in top)
    return 100.0 * hits / len(q)


def test_recall_matches_brute_force_on_random_descriptors():
    rng = np.random.default_rng(0)
    db = rng.normal(size=(120, 16)).astype(np.float32)
    q = rng.normal(size=(70, 16)).astype(np.float32)
    pos = [rng.choice(120, size=rng.integers(0, 6), replace=False) for _ in range(70)]
    dist2, ranked = knn(db, q, 20)
    full = ((q[:, None, :].astype(np.float64) - db[None]) ** 2).sum(-1)
    assert np.array_equal(ranked, np.argsort(full, axis=1)[:, :20])
    assert np.allclose(dist2, np.sort(full, axis=1)[:, :20], rtol=1e-4)
    got = recall_at_n(ranked, pos, (1, 5, 10, 20))
    for n in (1, 5, 10, 20):
        assert got[n] == pytest.approx(brute_recall(db, q, pos, n))
    assert 0 < got[1] < got[20] < 100


def test_recall_edge_cases():
    ranked = np.array([[2, 0, 1], [0, 1, 2]])
    pos = [np.array([1]), np.array([], dtype=int)]  # the second query has no positive: a miss
    assert recall_at_n(ranked, pos, (1, 3, 5)) == {1: 0.0, 3: 50.0, 5: 50.0}
    with pytest.raises(ValueError):
        recall_at_n(ranked, pos[:1])


def test_chance_recall_matches_a_simulation():
    rng = np.random.default_rng(1)
    n_pos = np.array([1, 3, 5, 0])
    exact = chance_recall_at_n(n_pos, 40, (1, 5, 10))
    sims = {1: 0, 5: 0, 10: 0}
    trials = 4000
    for _ in range(trials):
        for p in n_pos:
            order = rng.permutation(40)
            for n in sims:
                sims[n] += bool(np.any(order[:n] < p))
    for n, v in sims.items():
        assert exact[n] == pytest.approx(100.0 * v / (trials * len(n_pos)), abs=1.5)
    assert exact[1] == pytest.approx(100.0 * np.mean(n_pos / 40))


def test_groups_follow_the_store_viewpoint_groups(tiny_world, tmp_path):
    with FrameStore.open(tiny_world) as store:
        queries = store.frames(split="test", role="query")
        groups = query_groups(store.meta, queries)
    assert set(groups) == {"all", "aligned", "shifted"}
    assert groups["aligned"].sum() + groups["shifted"].sum() == len(queries)
    assert not np.any(groups["aligned"] & groups["shifted"])
    assert set(query_groups({}, queries)) == {"all"}  # an imported store: no groups


def test_report_table_and_plot_carry_the_thresholds(tmp_path):
    ranked = np.tile(np.arange(20), (4, 1))
    pos = [np.array([0]), np.array([3]), np.array([19]), np.array([25])]
    groups = {"all": np.ones(4, bool), "aligned": np.array([1, 1, 0, 0], bool)}
    report = recall_report(ranked, pos, groups, n_database=30)
    assert report["all"]["recall"] == {"1": 25.0, "5": 50.0, "10": 50.0, "20": 75.0}
    assert report["aligned"]["curve"][:4] == [50.0, 50.0, 50.0, 100.0]
    th = {"pos_dist": 6.0, "pos_angle": 45.0, "neg_dist": 15.0, "text": "positive: <= 6 m"}
    result = {"split": "test", "thresholds": th, "eval_batch": 8, "batch_dependent": True,
              "database": 30, "groups": report}
    table = format_recall(result)
    assert "positive: <= 6 m" in table and "eval batch 8" in table
    assert all("<=6m,<=45deg" in line for line in table.splitlines()[2:])
    png = plot_recall(result, tmp_path / "r.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    json.dumps(result)  # plain data
    assert not any(math.isnan(v) for v in report["all"]["chance"].values())


def _embedding_setup(tiny_world, network="mixvpr"):
    import torch

    from ugna.run.config import resolve_config
    from ugna.vpr.data import ImageCache
    from ugna.vpr.model import build_model

    torch.manual_seed(0)
    cfg = resolve_config(network, "tiny").model
    store = FrameStore.open(tiny_world)
    return store, build_model(cfg), ImageCache(store, tuple(cfg.image_size))


@pytest.mark.parametrize("network", ["mixvpr", "cricavpr"])
def test_the_batch_memo_reuses_exactly_the_batches_a_fresh_embedding_would_make(tiny_world,
                                                                                network):
    import torch

    from ugna.vpr.data import FrameImages
    from ugna.vpr.evaluate import BatchMemo, embed

    store, model, cache = _embedding_setup(tiny_world, network)
    with store:
        frames = store.frames(split="train")[:11]
        memo = BatchMemo()
        first = embed(model, FrameImages(frames, cache), 4, memo=memo)
        assert (memo.hits, memo.misses) == (0, 3)
        # the failure search's batches again, then a set whose first two batches are the same
        again = embed(model, FrameImages(frames, cache), 4, memo=memo)
        grown = embed(model, FrameImages(frames[:8] + frames[:3], cache), 4, memo=memo)
        assert (memo.hits, memo.misses) == (5, 4)
        assert np.array_equal(again, first)  # bit for bit
        fresh = embed(model, FrameImages(frames[:8] + frames[:3], cache), 4)
        assert np.array_equal(grown, fresh)
        # an optimiser step: nothing of the old weights is served
        opt = torch.optim.SGD(model.parameters(), lr=0.1)
        model.train()
        model(FrameImages(frames[:4], cache).batch(range(4))).pow(2).sum().backward()
        opt.step()
        stepped = embed(model, FrameImages(frames, cache), 4, memo=memo)
        assert memo.hits == 5 and not np.allclose(stepped, first)
        assert np.array_equal(stepped, embed(model, FrameImages(frames, cache), 4))


def test_the_batch_memo_keys_on_the_pixels_not_the_frame_id(tiny_world):
    """A removed view's id is reused by the next view: its new image is embedded."""
    from dataclasses import replace

    from ugna.vpr.data import FrameImages
    from ugna.vpr.evaluate import BatchMemo, embed

    store, model, cache = _embedding_setup(tiny_world)
    with store:
        a, b = store.frames(split="train")[:2]
        memo = BatchMemo()
        before = embed(model, FrameImages([a], cache), 4, memo=memo)
        cache.forget([a])
        reused = replace(b, id=a.id, synthetic=a.synthetic)  # b's image under a's id
        after = embed(model, FrameImages([reused], cache), 4, memo=memo)
        assert memo.hits == 0
        assert np.array_equal(after, embed(model, FrameImages([b], cache), 4))
        assert not np.allclose(after, before)
