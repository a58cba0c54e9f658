"""Paradigms, data organisation and candidate poses, read against the paper (section III-C, IV-B).

Tiny runs on the tiny embedded world with the oracle renderer (fitted once per module, in
seconds), so every paradigm's bookkeeping is exercised end to end."""
import json
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from _killing import run_until_marker_then_kill

from ugna.synthesis.candidates import sample_candidates
from ugna.cameras import Camera, intrinsics_matrix, look_at
from ugna.data.store import FrameStore
from ugna.synthesis.paradigms import BASE_PREFIX, PARADIGMS, augment_image, choose_failures
from ugna.run.pipeline import resume, train
from ugna.synthesis.views import VIEWS_DIR
from ugna.run.config import resolve_config
from ugna.synthesis.config import CandidateConfig

REPO = Path(__file__).resolve().parents[1]


def config(world, renderer_dir, paradigm, epochs=2, **synthesis):
    syn = {"renderer": "oracle", "renderer_preset": "tiny", "renderer_dir": str(renderer_dir),
           "failures": 3, "M": 6, "K": 2, **synthesis}
    return resolve_config("mixvpr", "tiny", overrides={
        "data": str(world), "paradigm": paradigm, "train": {"epochs": epochs},
        "synthesis": syn})


@pytest.fixture(scope="module")
def renderer_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("oracle")


def metrics(run_dir: Path) -> list[dict]:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in ("time_s", "render_s")} for r in rows]


def views(run_dir: Path) -> list:
    with FrameStore.open(run_dir / VIEWS_DIR) as s:
        return s.frames()


# -- candidate poses ----------------------------------------------------------------------------
def _camera(eye=(0.0, 0.0, 1.5), target=(0.0, 10.0, 1.5)) -> Camera:
    return Camera(look_at(eye, target), intrinsics_matrix(60, 60, 31.5, 23.5), 64, 48)


def test_candidates_stay_in_the_valid_region_and_move_in_the_camera_frame():
    cam = _camera()
    cfg = CandidateConfig(lateral=0.5, forward=0.0, vertical=0.0, yaw_deg=0.0, pitch_deg=0.0,
                          roll_deg=0.0, max_from_train=0.5)
    centres = np.array([cam.center, cam.center + [0, 4.0, 0]])
    poses = sample_candidates(cam.c2w, 200, cfg, 6.0, centres, np.random.default_rng(0))
    offsets = np.array([p[:3, 3] for p in poses]) - cam.center
    # lateral only: along the camera's x axis (world x here), within +-0.5 x 6 m
    assert np.allclose(offsets[:, 1:], 0.0) and np.abs(offsets[:, 0]).max() <= 3.0 + 1e-9
    assert np.abs(offsets[:, 0]).max() > 2.0  # the range is used
    assert all(np.allclose(p[:3, :3], cam.c2w[:3, :3]) for p in poses)
    # a tight valid region: every centre within 1 m of a training camera
    tight = CandidateConfig(lateral=2.0, forward=2.0, max_from_train=1.0 / 6.0)
    poses = sample_candidates(cam.c2w, 100, tight, 6.0, centres, np.random.default_rng(1))
    d = np.min(np.linalg.norm(np.array([p[:3, 3] for p in poses])[:, None] - centres[None], axis=2), axis=1)
    assert d.max() <= 1.0 + 1e-9


def test_candidates_are_seeded_and_fresh_per_draw():
    cam, cfg = _camera(), CandidateConfig()
    centres = cam.center[None]
    a = sample_candidates(cam.c2w, 5, cfg, 6.0, centres, np.random.default_rng(7))
    b = sample_candidates(cam.c2w, 5, cfg, 6.0, centres, np.random.default_rng(7))
    rng = np.random.default_rng(7)
    first = sample_candidates(cam.c2w, 5, cfg, 6.0, centres, rng)
    second = sample_candidates(cam.c2w, 5, cfg, 6.0, centres, rng)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not any(np.allclose(x, y) for x, y in zip(first, second))  # the code re-seeds; we don't
    turn = [np.degrees(np.arccos(np.clip(p[:3, 2] @ cam.forward, -1, 1))) for p in first + second]
    assert max(turn) <= cfg.yaw_deg + cfg.pitch_deg + 1e-6 and max(turn) > 5.0


def test_choose_failures_keeps_the_budget_exact():
    rng = np.random.default_rng(0)
    assert len(choose_failures(list(range(50)), 60, 20, rng)) == 20
    few = choose_failures([3, 9], 60, 5, rng)
    assert len(few) == 5 and set(few) == {3, 9}
    none = choose_failures([], 8, 5, rng)
    assert len(none) == 5 and set(none) <= set(range(8))


def test_augment_image_keeps_size_and_changes_content():
    img = (np.random.default_rng(0).random((48, 64, 3)) * 255).astype(np.uint8)
    out = augment_image(img, np.random.default_rng(1), 10.0, 0.1)
    assert out.shape == img.shape and out.dtype == np.uint8 and not np.array_equal(out, img)


# -- organisation and budget --------------------------------------------------------------------
@pytest.fixture(scope="module")
def runs(tiny_world, renderer_dir, tmp_path_factory):
    """One 2-epoch run of every paradigm (regular organisation) plus ugna organisation runs."""
    root = tmp_path_factory.mktemp("paradigm-runs")
    out = {}
    for name in PARADIGMS:
        sel = {"selection": "random"} if name == "ugna" else {}
        out[name] = root / name
        epochs = 3 if name in ("chen", "feldmann", "ugna") else 2
        train(config(tiny_world, renderer_dir, name, epochs, organisation="regular", **sel),
              out[name], progress=False)
    out["ours"] = root / "ours"
    train(config(tiny_world, renderer_dir, "ugna", selection="random"), out["ours"], progress=False)
    out["chen-ours"] = root / "chen-ours"
    train(config(tiny_world, renderer_dir, "chen", organisation="ugna"), out["chen-ours"],
          progress=False)
    return out


def test_every_synthesis_event_adds_the_same_budget(runs):
    budget = 3 * 2  # failures x K
    for name in ("chen", "feldmann", "ugna"):
        added = [r.get("views_added") for r in metrics(runs[name])]
        assert added == [None, budget, budget, None], name  # from ue_epoch = 1, not after the last
    for name in ("yu", "zhou"):
        made = [f for f in views(runs[name])]
        assert len(made) == budget and all(f.provenance.epoch == 0 for f in made), name
    assert not views(runs["regular"])


def test_chen_discards_and_feldmann_retains(runs):
    assert [r.get("synthetic_views") for r in metrics(runs["chen"])][1:] == [0, 6, 6]
    assert [r.get("synthetic_views") for r in metrics(runs["feldmann"])][1:] == [0, 6, 12]


def test_views_carry_their_provenance(runs):
    made = views(runs["ugna"])
    assert made and all(f.synthetic and f.split == "train" and f.role == "database" for f in made)
    p = made[0].provenance
    assert p.renderer == "oracle" and p.epoch in (1, 2) and p.source_id is not None
    assert p.extra["paradigm"] == "ugna" and p.extra["kind"] == "ugna-random"
    yu = views(runs["yu"])[0].provenance
    assert yu.renderer == "augment" and yu.extra["kind"] == "augment"


def test_ugna_organisation_queries_are_real_and_database_synthetic(runs, tiny_world):
    from ugna.synthesis.paradigms import create_paradigm
    from ugna.synthesis.views import RunStore, SyntheticViews
    from ugna.run.config import load_run_config

    for name in ("ours", "chen-ours"):
        run = runs[name]
        cfg = load_run_config(run)
        assert cfg.organisation() == "ugna"
        base = FrameStore.open(tiny_world)
        store = RunStore(base, SyntheticViews(run, base.meta))
        try:
            paradigm = create_paradigm(cfg.paradigm)
            paradigm.load_state_dict({"epoch": 2})

            class Ctx:  # what training_sets reads
                pass
            ctx = Ctx()
            ctx.store, ctx.cfg = store, cfg
            sets = paradigm.training_sets(ctx)
            real_train = base.frames(split="train", synthetic=False)
            assert {f.name for f in sets.queries} == {f.name for f in real_train}
            assert all(not f.synthetic for f in sets.queries)
            assert sets.database and all(f.synthetic for f in sets.database)
            base_names = {f.name for f in sets.database if f.name.startswith(BASE_PREFIX)}
            assert base_names == {BASE_PREFIX + f.name for f in real_train}
        finally:
            store.close()


def test_regular_organisation_adds_views_to_the_real_database(runs, tiny_world):
    cfg_names = [f.name for f in views(runs["feldmann"])]
    assert cfg_names and not any(n.startswith(BASE_PREFIX) for n in cfg_names)


def test_dataset_store_is_never_written(runs, tiny_world):
    with FrameStore.open(tiny_world) as s:
        assert not s.frames(synthetic=True)


# -- resume with synthetic views ----------------------------------------------------------------
STALL = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import ugna.synthesis.paradigms as P
    from ugna.run.pipeline import train
    sys.path.insert(0, sys.argv[4])
    from test_paradigms import config

    class StallAfterRendering(P.Feldmann):
        def synthesise(self, ctx, epoch, record):
            out = super().synthesise(ctx, epoch, record)
            if epoch == 2:  # half of epoch 2's views get rendered, then the process dies
                self._add(ctx, out[: len(out) // 2])
                Path(sys.argv[3]).write_text("rendering")
                time.sleep(600)
            return out

    P.PARADIGMS["feldmann"] = StallAfterRendering
    train(config(sys.argv[1], sys.argv[5], "feldmann", epochs=3), sys.argv[2], progress=False)
""")


def test_killed_while_rendering_resumes_to_the_uninterrupted_numbers(tiny_world, renderer_dir,
                                                                    tmp_path):
    reference = tmp_path / "reference"
    train(config(tiny_world, renderer_dir, "feldmann", epochs=3), reference, progress=False)
    run_dir, marker = tmp_path / "killed", tmp_path / "marker"
    run_until_marker_then_kill(STALL, [tiny_world, run_dir, marker, Path(__file__).parent,
                                       renderer_dir], marker, REPO, what="epoch 2's rendering")
    assert [r["epoch"] for r in metrics(run_dir)] == [0, 1]
    assert len(views(run_dir)) == 6 + 3  # epoch 1's views and half of epoch 2's
    resume(run_dir, progress=False)
    assert metrics(run_dir) == metrics(reference)
    assert sorted(f.name for f in views(run_dir)) == sorted(f.name for f in views(reference))


def test_ugna_loop_with_the_ue_network_end_to_end(tiny_world, renderer_dir, tmp_path):
    """Failures -> M candidates -> UE scores (no rendering) -> top K rendered (its time is
    `tools/bench_ue.py`'s, not asserted here)."""
    run = tmp_path / "ours-ue"
    cfg = config(tiny_world, renderer_dir, "ugna", epochs=2)
    from ugna.presets import apply_overrides
    cfg = apply_overrides(cfg, {"ue": {"epochs": 2, "feat_width": 16, "image_feature_width": 32,
                                       "out_width": 32, "threads": 1}})
    result = train(cfg, run, progress=False)
    assert (run / "ue" / "ue.json").is_file() and (run / "report.md").is_file()
    made = [f for f in views(run) if not f.name.startswith(BASE_PREFIX)]
    assert [sum(f.provenance.epoch == e for f in made) for e in (1, 2)] == [6, 0]  # 2 = last
    assert all(f.provenance.uncertainty is not None for f in made)
    assert all(f.provenance.extra["kind"] == "ugna-ue" for f in made)
    rows = metrics(run)
    assert rows[1]["views_added"] == 6 and "mean_uncertainty" in rows[1]
    assert result["paradigm"] == "ugna" and "Test Recall@N" in (run / "report.md").read_text()
