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


def _coordinate_image(h=48, w=64) -> np.ndarray:
    """uint8 image whose red channel is 4 x column and green 5 x row (linear, so a bilinear
    warp keeps it readable: the pixel at (r, c) of a warped image names where it came from)."""
    rows, cols = np.mgrid[0:h, 0:w]
    return np.stack([cols * 4, rows * 5, np.full_like(rows, 128)], axis=2).astype(np.uint8)


def _recovered_warp(out: np.ndarray) -> tuple[bool, float, float, float]:
    """(flipped, rotation deg, shift x px, shift y px) read off a warped `_coordinate_image`
    at its centre: the source coordinates there give the shift, their gradient the rotation."""
    h, w = out.shape[:2]
    col, row = out[..., 0].astype(float) / 4, out[..., 1].astype(float) / 5
    r0, c0, k = h // 2, w // 2, 4
    patch = (slice(r0 - k, r0 + k + 1), slice(c0 - k, c0 + k + 1))
    dcol_dc = np.gradient(col, axis=1)[patch].mean()
    drow_dc = np.gradient(row, axis=1)[patch].mean()
    flipped = dcol_dc < 0
    angle = np.degrees(np.arctan2(drow_dc, abs(dcol_dc)))
    centre = ((w - 1) / 2, (h - 1) / 2)
    src_c, src_r = col[r0 - 1:r0 + 1, c0 - 1:c0 + 1].mean(), row[r0 - 1:r0 + 1, c0 - 1:c0 + 1].mean()
    if flipped:
        src_c = (w - 1) - src_c
    # the image centre maps from the source point (centre - R^-1 t): |t| = |source - centre|
    return flipped, angle, src_c - centre[0], src_r - centre[1]


def test_yu_augmentation_stays_within_its_flip_rotation_and_shift_bounds():
    """Yu's augmentation, read back from the warped pixels: flips about half the time, rotates
    within +-10 degrees and shifts within +-10 % of the size, and uses those ranges."""
    from ugna.synthesis.paradigms import Yu

    img = _coordinate_image()
    rng = np.random.default_rng(3)
    draws = [_recovered_warp(augment_image(img, rng, Yu.max_rotation_deg, Yu.max_shift))
             for _ in range(200)]
    flips = np.array([d[0] for d in draws])
    angles, shifts = np.array([d[1] for d in draws]), np.array([d[2:] for d in draws])
    assert 0.35 < flips.mean() < 0.65
    assert np.abs(angles).max() <= Yu.max_rotation_deg + 0.5 and np.abs(angles).max() > 8.0
    # |shift| is the translation's length, rotated: bounded by the bound's diagonal
    bound = np.hypot(Yu.max_shift * 64, Yu.max_shift * 48)
    length = np.hypot(shifts[:, 0], shifts[:, 1])
    assert length.max() <= bound + 1.0 and length.max() > 0.6 * bound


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


def test_random_render_baselines_draw_around_random_training_frames_not_failures(runs, tiny_world):
    """zhou, chen and feldmann render around random real training frames of either role
    (failures are training *queries* only), each view a candidate pose of its source frame."""
    from ugna.synthesis.config import CandidateConfig

    with FrameStore.open(tiny_world) as s:
        real = {f.name: f for f in s.frames(split="train", synthetic=False)}
        pos_dist = s.meta["pos_dist"]
    db_share = np.mean([f.role == "database" for f in real.values()])
    cfg = CandidateConfig()
    sources = []
    for name in ("zhou", "chen", "feldmann"):
        for v in views(runs[name]):
            src = real[v.provenance.extra["source"]]
            assert v.provenance.extra["kind"] == "random" and v.scene == src.scene, name
            offset = src.camera.c2w[:3, :3].T @ (v.camera.center - src.camera.center)
            assert np.all(np.abs(offset) <= np.array([cfg.lateral, cfg.vertical, cfg.forward])
                          * pos_dist + 1e-6), (name, offset)
            turn = np.degrees(np.arccos(np.clip(v.camera.forward @ src.camera.forward, -1, 1)))
            assert turn <= cfg.yaw_deg + cfg.pitch_deg + 1e-6, (name, turn)
            sources.append(src)
    n = len(sources)
    assert n == 6 + 12 + 12  # zhou once, chen and feldmann after epochs 1 and 2
    n_db = sum(f.role == "database" for f in sources)
    sd = np.sqrt(n * db_share * (1 - db_share))  # uniform draws: binomial(n, db_share)
    assert abs(n_db - n * db_share) <= 3 * sd, (n_db, n * db_share)
    assert len({f.name for f in sources}) >= 12  # spread over the frames, not a few


def test_synthetic_views_carry_the_pixels_of_their_assigned_session(runs, renderer_dir, tiny_world):
    """Every view of the ugna organisation run (its own-appearance views and the training-pose
    database drawn in the other session's appearance) is the oracle's render in the session
    it is labelled with, and measurably not the render in the other session."""
    from ugna.render import Appearance, load_fitted

    oracle = load_fitted(next(p.parent for p in Path(renderer_dir).rglob("renderer.json")))
    made = views(runs["ours"])
    sessions = {v.session for v in made}
    assert sessions == {"train-db", "train-query"}  # both appearances are exercised
    with FrameStore.open(runs["ours"] / VIEWS_DIR) as s:
        for v in made:
            stored = s.image(v).astype(float)
            other = ({"train-db", "train-query"} - {v.session}).pop()
            own = oracle.render([v.camera], Appearance(session=v.session)).rgb[0].astype(float)
            wrong = oracle.render([v.camera], Appearance(session=other)).rgb[0].astype(float)
            err_own, err_wrong = np.abs(stored - own).mean(), np.abs(stored - wrong).mean()
            assert err_own < 0.5 and err_wrong > 3.0, (v.name, err_own, err_wrong)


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


UE_OVERRIDES = {"ue": {"epochs": 2, "feat_width": 16, "image_feature_width": 32, "out_width": 32,
                       "threads": 1}}

STALL_UGNA = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import ugna.synthesis.paradigms as P
    from ugna.presets import apply_overrides
    from ugna.run.pipeline import train
    sys.path.insert(0, sys.argv[4])
    from test_paradigms import UE_OVERRIDES, config

    class StallAfterRendering(P.Ugna):
        def synthesise(self, ctx, epoch, record):
            out = super().synthesise(ctx, epoch, record)
            if epoch == 2:  # the UE is trained, half of epoch 2's views rendered: killed here
                self._add(ctx, out[: len(out) // 2])
                Path(sys.argv[3]).write_text("rendering")
                time.sleep(600)
            return out

    P.PARADIGMS["ugna"] = StallAfterRendering
    cfg = apply_overrides(config(sys.argv[1], sys.argv[5], "ugna", epochs=4), UE_OVERRIDES)
    train(cfg, sys.argv[2], progress=False)
""")


def test_killed_ugna_run_resumes_to_the_uninterrupted_numbers(tiny_world, renderer_dir, tmp_path):
    """The paper's loop killed in epoch 2's rendering (its UE network trained after epoch 1,
    the training-pose database drawn from the renderer's cache, the run's generators drawn
    from) resumes to the records, views and uncertainties of the run left alone."""
    from ugna.presets import apply_overrides

    reference = tmp_path / "reference"
    train(apply_overrides(config(tiny_world, renderer_dir, "ugna", epochs=4), UE_OVERRIDES),
          reference, progress=False)
    run_dir, marker = tmp_path / "killed", tmp_path / "marker"
    run_until_marker_then_kill(STALL_UGNA, [tiny_world, run_dir, marker, Path(__file__).parent,
                                            renderer_dir], marker, REPO,
                               what="epoch 2's rendering", timeout=600)
    assert [r["epoch"] for r in metrics(run_dir)] == [0, 1]
    resume(run_dir, progress=False)
    # `rendered` counts what a run paid: the first run on the module's renderer fills the
    # training-pose render cache (28 renders), later ones copy them (epoch 1: 6 + 28 or 6)
    paid = [r.get("rendered") for r in metrics(reference)]
    assert [{k: v for k, v in r.items() if k != "rendered"} for r in metrics(run_dir)] == \
        [{k: v for k, v in r.items() if k != "rendered"} for r in metrics(reference)]
    assert paid[1] in (6, 6 + 28) and metrics(run_dir)[1]["rendered"] == 6

    def chosen(run):
        return sorted((f.name, f.provenance.uncertainty, f.session) for f in views(run)
                      if not f.name.startswith(BASE_PREFIX))
    assert chosen(run_dir) == chosen(reference)
    assert len(chosen(run_dir)) == 6 * 2  # epochs 2 and 3 (not retained: epoch 1's are gone)


def test_ugna_loop_with_the_ue_network_end_to_end(tiny_world, renderer_dir, tmp_path):
    """Failures -> M candidates -> UE scores (no rendering) -> top K rendered (its time is
    `tools/bench_ue.py`'s, not asserted here)."""
    run = tmp_path / "ours-ue"
    cfg = config(tiny_world, renderer_dir, "ugna", epochs=2)
    from ugna.presets import apply_overrides
    cfg = apply_overrides(cfg, UE_OVERRIDES)
    result = train(cfg, run, progress=False)
    assert (run / "ue" / "ue.json").is_file() and (run / "report.md").is_file()
    made = [f for f in views(run) if not f.name.startswith(BASE_PREFIX)]
    assert [sum(f.provenance.epoch == e for f in made) for e in (1, 2)] == [6, 0]  # 2 = last
    assert all(f.provenance.uncertainty is not None for f in made)
    assert all(f.provenance.extra["kind"] == "ugna-ue" for f in made)
    rows = metrics(run)
    assert rows[1]["views_added"] == 6 and "mean_uncertainty" in rows[1]
    assert result["paradigm"] == "ugna" and "Test Recall@N" in (run / "report.md").read_text()


def test_a_new_run_reads_its_renderer_preset_once(tiny_world, tmp_path, monkeypatch):
    """The session resolves the renderer's config when it checks the run and hands it to the
    fit: the preset file is read once, not once per stage."""
    import ugna.presets as presets

    reads = []
    real = presets.load_yaml

    def counting(path):
        reads.append(Path(path).name)
        return real(path)

    monkeypatch.setattr(presets, "load_yaml", counting)
    cfg = config(tiny_world, tmp_path / "fit", "ugna", epochs=1, selection="random")
    train(cfg, tmp_path / "run", progress=False)
    assert (tmp_path / "fit" / "renderer.json").is_file()  # fitted in this run, not loaded
    assert reads.count("oracle.yaml") == 1
