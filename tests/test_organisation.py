"""The paper's mechanism with known answers: positives and their exclusions, failure detection
from planted descriptors, the UE's top-K choice from planted uncertainties inside the paradigm,
and the data organisations' training signal on a tiny world with the oracle renderer."""
import json
from pathlib import Path

import numpy as np
import pytest

from ugna.cameras import Camera, intrinsics_matrix, look_at
from ugna.data.frame import Frame
from ugna.data.positives import PairRule, Thresholds, excluded, positives
from ugna.render import Renderer, RendererSpec
from ugna.synthesis.organisation import (ORGANISATIONS, UgnaOrganisation, create_organisation,
                                         nearest_other_session)
from ugna.vpr.mining import top1_failures

TH = Thresholds(pos_dist=6.0, neg_dist=15.0, pos_angle=45.0)


def frame(name, eye, yaw_deg=0.0, scene="a", session="s0", synthetic=False) -> Frame:
    """A camera at `eye` looking along +y turned by `yaw_deg` about z."""
    t = np.radians(yaw_deg)
    target = np.asarray(eye, float) + [np.sin(-t) * 10, np.cos(t) * 10, 0.0]
    cam = Camera(look_at(eye, target), intrinsics_matrix(60, 60, 31.5, 23.5), 64, 48)
    prov = None
    if synthetic:
        from ugna.data.frame import Provenance
        prov = Provenance("test")
    return Frame(name, cam, scene=scene, session=session, synthetic=synthetic, provenance=prov)


# -- positives() -------------------------------------------------------------------------------
def test_positives_radius_is_inclusive_angle_limited_and_per_scene():
    q = frame("q", (0, 0, 1.5))
    db = [frame("at-6m", (6, 0, 1.5)),                  # exactly pos_dist: a positive
          frame("at-6.01m", (6.01, 0, 1.5)),            # just beyond: not
          frame("turned-45", (1, 0, 1.5), yaw_deg=45),  # exactly pos_angle: a positive
          frame("turned-46", (1, 0, 1.5), yaw_deg=46),  # beyond: not
          frame("other-scene", (0, 0, 1.5), scene="b"),  # same place, other scene: never
          frame("near", (2, 0, 1.5))]
    (pos,) = positives([q], db, TH)
    assert [db[i].name for i in pos] == ["at-6m", "turned-45", "near"]
    no_angle = Thresholds(6.0, 15.0, None)
    (pos,) = positives([q], db, no_angle)
    assert [db[i].name for i in pos] == ["at-6m", "turned-45", "turned-46", "near"]


def test_pair_rule_drops_own_pose_views_and_own_session_frames():
    q = frame("q", (0, 0, 1.5), session="s0")
    db = [frame("own-pose-render", (0, 0, 1.5), session="s1", synthetic=True),
          frame("own-pose-turned", (0, 0, 1.5), yaw_deg=10, session="s1", synthetic=True),
          frame("same-session-near", (2, 0, 1.5), session="s0", synthetic=True),
          frame("other-session-near", (2, 0, 1.5), session="s1", synthetic=True),
          frame("same-session-far", (40, 0, 1.5), session="s0", synthetic=True)]
    names = lambda idx: [db[i].name for i in idx]  # noqa: E731
    assert names(positives([q], db, TH)[0]) == names(range(4))
    own = PairRule(exclude_own_pose=True)
    assert names(positives([q], db, TH, own)[0]) == ["own-pose-turned", "same-session-near",
                                                      "other-session-near"]
    both = PairRule(exclude_own_pose=True, cross_session=True)
    assert names(positives([q], db, TH, both)[0]) == ["own-pose-turned", "other-session-near"]
    # excluded frames all lie within neg_dist: the far same-session frame stays a negative
    assert names(excluded([q], db, TH, both)[0]) == ["own-pose-render", "same-session-near"]


# -- failure detection from planted descriptors ------------------------------------------------
def unit(v) -> np.ndarray:
    v = np.asarray(v, np.float32)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_top1_failures_are_exactly_the_queries_whose_nearest_frame_is_not_a_positive():
    db = unit(np.eye(4) + 0.01)
    queries = unit([[1, 0.1, 0, 0],    # nearest db 0: a positive -> succeeds
                    [0, 1, 0.1, 0],    # nearest db 1: not a positive -> fails
                    [0, 0, 1, 0.2],    # nearest db 2, excluded; next db 3 is a positive -> succeeds
                    [0, 0, 0.1, 1],    # nearest db 3, excluded; next db 2 not positive -> fails
                    [1, 0, 0, 0]])     # no positive at all -> cannot fail
    pos = [np.array([0]), np.array([0, 2]), np.array([3]), np.array([0]), np.array([], int)]
    skip = [np.array([], int), np.array([], int), np.array([2]), np.array([3]), np.array([], int)]
    assert top1_failures(queries, db, pos, skip) == [1, 3]
    assert top1_failures(queries, db, pos) == [1, 2, 3]  # unexcluded, 2 and 3 meet db 2 / db 3


# -- organisations ------------------------------------------------------------------------------
def test_the_cli_choices_and_the_config_checks_read_the_registries(monkeypatch, capsys):
    """A name is written once, in its registry: a paradigm added there is offered by `ugna
    train --help`, accepted by the config and by the option; an unknown one is refused by
    both, listing the registry's names."""
    import ugna.synthesis.paradigms as P
    from ugna.cli import build_parser
    from ugna.run.config import resolve_config
    from ugna.errors import UgnaError

    monkeypatch.setitem(P.PARADIGMS, "planted", P.Regular)
    assert resolve_config("mixvpr", "tiny", overrides={"paradigm": "planted"}).paradigm == "planted"
    args = build_parser().parse_args(["train", "--paradigm", "planted", "--out", "x"])
    assert args.paradigm == "planted"
    with pytest.raises(UgnaError, match="paradigm must be one of regular, yu, zhou, chen, "
                                        "feldmann, ugna, planted, got 'nope'"):
        resolve_config("mixvpr", "tiny", overrides={"paradigm": "nope"})
    with pytest.raises(UgnaError, match="synthesis.organisation must be one of auto, regular, "
                                        "ugna, ugna-literal"):
        resolve_config("mixvpr", "tiny", overrides={"synthesis": {"organisation": "x"}})
    with pytest.raises(UgnaError, match="synthesis.selection must be one of ue, random"):
        resolve_config("mixvpr", "tiny", overrides={"synthesis": {"selection": "x"}})
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--selection", "x", "--out", "x"])
    assert "invalid choice: 'x' (choose from 'ue', 'random', 'ue-confidence', 'confidence')" \
        in capsys.readouterr().err


def test_ugna_organisation_draws_views_in_the_nearest_other_session():
    frames = [frame("a0", (0, 0, 1.5), session="db"), frame("a1", (0, 3, 1.5), session="db"),
              frame("b0", (1, 0.5, 1.5), session="query"), frame("b1", (1, 2.9, 1.5), session="query"),
              frame("c0", (0, 0, 1.5), scene="c", session="db"),
              frame("c1", (0, 1, 1.5), scene="c", session="query")]
    org = create_organisation("ugna", frames)
    assert isinstance(org, UgnaOrganisation) and org.cross_session
    assert [org.appearance_for(f).name for f in frames] == ["b0", "b1", "a0", "a1", "c1", "c0"]
    single = create_organisation("ugna", [f for f in frames if f.session == "db"])
    assert not single.cross_session and single.appearance_for(frames[0]) is frames[0]
    assert nearest_other_session(frames[0], frames[:2]) is frames[0]
    literal = create_organisation("ugna-literal", frames)
    assert all(literal.appearance_for(f) is f for f in frames)


# -- the UE's top-K inside the paradigm ---------------------------------------------------------
class PlantedUncertainty:
    """Stands in for the UE's output: a candidate's uncertainty is a known function of its pose
    (its camera centre's x), and every candidate list it was asked about is recorded."""

    def __init__(self):
        self.seen, self.scenes = [], []

    def score(self, cameras, scene):
        self.seen.append(list(cameras))
        self.scenes.append(scene)
        return [float(c.center[0]) for c in cameras]


class PlantedConfidence(Renderer):
    """Stands in for a backend's confidence: a known function of the candidate's pose (of its
    camera centre, in [0, 1], varying over a metre); it renders nothing (synthesise never
    renders)."""

    spec = RendererSpec(name="planted", description="known confidences", config=dict,
                        confidence=True)

    def confidence(self, cameras):
        return np.array([0.5 + 0.5 * np.sin(1.7 * c.center[0] + 2.3 * c.center[1])
                         for c in cameras])

    def fit(self, frames, store, workdir, progress=True):
        raise NotImplementedError

    def render(self, cameras, appearance=None):
        raise NotImplementedError

    def save(self, path):
        raise NotImplementedError

    @classmethod
    def load(cls, path):
        raise NotImplementedError


def ugna_context(tiny_world, tmp_path, selection, renderer=None):
    from ugna.synthesis.paradigms import Synthesis, Ugna
    from ugna.synthesis.views import RunStore, SyntheticViews
    from ugna.run.config import resolve_config
    from ugna.run.loop import make_context
    from ugna.data.store import FrameStore

    cfg = resolve_config("mixvpr", "tiny", overrides={
        "data": str(tiny_world), "paradigm": "ugna",
        "synthesis": {"renderer": "oracle", "failures": 4, "M": 7, "K": 3,
                      "selection": selection}})
    base = FrameStore.open(tiny_world)
    store = RunStore(base, SyntheticViews(tmp_path, base.meta))
    ctx = make_context(cfg, tmp_path, store, progress=False)
    return Ugna(Synthesis(renderer=renderer)), ctx


@pytest.mark.parametrize("selection", ["ue", "random", "ue-confidence", "confidence"])
def test_ugna_renders_exactly_the_top_k_planted_uncertainties_in_order(tiny_world, tmp_path,
                                                                       selection):
    from ugna.synthesis.selection import confidence_weighted, pose_confidence

    planted_conf = PlantedConfidence()
    paradigm, ctx = ugna_context(tiny_world, tmp_path, selection, planted_conf)
    planted = PlantedUncertainty()
    paradigm._ue = planted  # the trained UE is replaced by known uncertainties
    try:
        record = {}
        requests = paradigm.synthesise(ctx, 1, record)
        train = ctx.store.frames(split="train", synthetic=False)
    finally:
        ctx.store.close()
    assert len(requests) == 4 * 3 and "failures" in record
    groups = [requests[i:i + 3] for i in range(0, len(requests), 3)]
    if selection in ("ue", "ue-confidence"):
        assert len(planted.seen) == 4 and all(len(c) == 7 for c in planted.seen)
        for cands, scene, got in zip(planted.seen, planted.scenes, groups):
            x = np.array([c.center[0] for c in cands])
            # the backend's own confidence times the pose prior (`candidate_confidence`)
            conf = planted_conf.confidence(cands) * pose_confidence(
                cands, [f.camera for f in train if f.scene == scene])
            score = x if selection == "ue" else confidence_weighted(x, conf, 1.0)
            top = np.argsort(-score, kind="stable")[:3]
            assert [r.camera.center.tolist() for r in got] == [cands[i].center.tolist() for i in top]
            assert [r.provenance.uncertainty for r in got] == [x[i] for i in top]
            assert [r.provenance.extra["confidence"] for r in got] == [round(conf[i], 4) for i in top]
        if selection == "ue-confidence":  # the rule changed the UE's choice somewhere
            picked = [[next(i for i, c in enumerate(cands)
                            if c.center.tolist() == r.camera.center.tolist()) for r in got]
                      for cands, got in zip(planted.seen, groups)]
            ue_top = [np.argsort(-np.array([c.center[0] for c in cands]), kind="stable")[:3].tolist()
                      for cands in planted.seen]
            assert picked != ue_top
    elif selection == "confidence":  # the planted confidence's top K, no UE asked
        assert planted.seen == [] and all(r.provenance.uncertainty is None for r in requests)
        conf = [r.provenance.extra["confidence"] for r in requests]
        assert all(conf[i] >= conf[i + 1] for g in range(4) for i in range(3 * g, 3 * g + 2))
        assert "mean_confidence" in record and "mean_uncertainty" not in record
    else:
        assert planted.seen == [] and all(r.provenance.uncertainty is None for r in requests)
        # K of M at random: not the planted top 3 of each failure's candidates
        assert any(r.provenance.extra["kind"] == "ugna-random" for r in requests)


def test_random_selection_differs_from_the_top_k():
    from ugna.synthesis.selection import select_candidates

    u = np.array([0.1, 0.9, 0.3, 0.8, 0.2, 0.7, 0.05])
    assert select_candidates("ue", u, None, 3, np.random.default_rng(0), 7).tolist() == [1, 3, 5]
    draws = [tuple(select_candidates("random", None, None, 3, np.random.default_rng(s), 7))
             for s in range(20)]
    assert len(set(draws)) > 5 and draws.count((1, 3, 5)) < 3  # K of M at random, not the top K
    assert all(list(d) == sorted(d) and len(set(d)) == 3 for d in draws)


# -- the training signal with a perfect renderer ------------------------------------------------
def _metrics(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def oracle_runs(tiny_world, tmp_path_factory):
    """3-epoch runs of the ugna paradigm with the oracle: ugna and ugna-literal organisations."""
    from ugna.run.pipeline import train
    from ugna.run.config import resolve_config

    root = tmp_path_factory.mktemp("organisation-runs")
    out = {}
    for org in ("ugna", "ugna-literal"):
        cfg = resolve_config("mixvpr", "tiny", overrides={
            "data": str(tiny_world), "paradigm": "ugna", "train": {"epochs": 3},
            "synthesis": {"renderer": "oracle", "renderer_preset": "tiny",
                          "renderer_dir": str(root / "oracle"), "organisation": org,
                          "failures": 3, "M": 6, "K": 2, "selection": "random"}})
        out[org] = root / org
        train(cfg, out[org], progress=False)
    return out


def test_ugna_organisation_trains_and_fails_with_a_perfect_renderer(oracle_runs):
    rows = _metrics(oracle_runs["ugna"])[1:]
    assert all(r["triplets"] > 0 and r["loss"] > 0 for r in rows), rows
    assert all(r["failing_queries"] > 0 for r in rows)
    assert rows[0]["failures"] > 0  # found after epoch 1, before its views are rendered
    assert all(r["positives_own_session"] == 0.0 for r in rows)  # cross-session positives only
    assert all(r["positive_shift_m"] > 0 for r in rows)  # never the query's own pose


def test_paper_literal_organisation_pairs_each_query_with_a_copy_of_itself(oracle_runs):
    """The degenerate signal the ugna organisation fixes: with an exact renderer the top-1 of
    every query is the render of its own pose, so nothing fails."""
    rows = _metrics(oracle_runs["ugna-literal"])[1:]
    assert all(r["failing_queries"] == 0 for r in rows), rows
    assert rows[0]["failures"] == 0
    mined = [r for r in rows if r["triplets"]]
    assert all(r["positive_shift_m"] == 0.0 for r in mined)  # the positive is its own pose
