"""The embedded world: organisation, positives, determinism, appearance, oracle, depth, axes."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ugna.cameras import Camera, look_at
from ugna.data.positives import Thresholds, positives
from ugna.data.store import FrameStore
from ugna.errors import UgnaError

if importlib.util.find_spec("pyrender") is None:  # never import it here: it would bind GLX
    pytest.skip("pyrender is not installed", allow_module_level=True)

from ugna.data.synth import generate_world, load_world_config, viewpoint_kind  # noqa: E402
from ugna.data.synth.generate import check_positives, default_world, plan_world  # noqa: E402
from ugna.data.synth.trajectories import stations  # noqa: E402
from ugna.gl import gl_available  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny(tiny_world) -> Path:
    ok, why = gl_available("egl")
    if not ok:
        pytest.skip(f"EGL off-screen rendering unavailable: {why}")
    return tiny_world


@pytest.fixture(scope="module")
def store(tiny, tiny_store):
    return tiny_store


@pytest.fixture(scope="module")
def world(tiny, tiny_scene):
    return tiny_scene


@pytest.fixture(scope="module")
def cfg():
    return load_world_config("tiny")


def street_yaw(world, frame) -> float:
    """Viewing direction in the street frame, degrees from +x (the training direction)."""
    return world.street_pose(frame.camera, frame.scene)[2]


# -- organisation ---------------------------------------------------------------------------
def test_counts_per_session_split_role_are_as_configured(store, cfg):
    per_scene = {"forward": len(stations(cfg, cfg.frame_spacing)),
                 "aligned": len(stations(cfg, cfg.frame_spacing)),
                 "shifted": len(stations(cfg, cfg.frame_spacing)),
                 "omni": len(stations(cfg, cfg.test_db_spacing)) * len(cfg.test_db_yaws_deg)}
    scenes = store.meta["scenes"]
    assert len(scenes) == cfg.n_scenes
    for spec in cfg.sessions:
        frames = store.frames(session=spec.name)
        assert {(f.split, f.role) for f in frames} == {(spec.split, spec.role)}
        for scene in scenes:
            assert sum(f.scene == scene for f in frames) == per_scene[spec.trajectory], spec.name
    assert len(store) == cfg.n_scenes * sum(per_scene[s.trajectory] for s in cfg.sessions)
    assert 100 <= len(store) <= 200
    names = [f.name for f in store.frames()]
    assert len(set(names)) == len(names)


def test_meta_records_thresholds_config_and_groups(store, cfg):
    meta = store.meta
    assert meta["format"] == "synth" and meta["preset"] == "tiny" and meta["seed"] == 0
    assert (meta["pos_dist"], meta["neg_dist"], meta["pos_angle"]) == (cfg.pos_dist, cfg.neg_dist, cfg.pos_angle)
    assert meta["config"]["n_scenes"] == cfg.n_scenes
    assert meta["viewpoint_groups"] == {"aligned": ["test-aligned"], "shifted": ["test-shifted"]}
    assert (store.root / meta["world"]).is_file()


def test_every_query_has_a_positive_in_its_splits_database(store):
    th = Thresholds.from_meta(store.meta)
    for split in ("train", "val", "test"):
        q, db = store.frames(split=split, role="query"), store.frames(split=split, role="database")
        assert q and db
        counts = [len(p) for p in positives(q, db, th)]
        assert min(counts) >= 1, split


def test_positives_never_cross_scenes(store, world):
    centres = {s: np.array([f.camera.center for f in store.frames(scene=s)]) for s in world.scenes}
    a, b = centres[world.scenes[0]], centres[world.scenes[1]]
    assert np.linalg.norm(a[:, None] - b[None], axis=-1).min() > 10 * store.meta["neg_dist"]


def test_generator_refuses_a_database_that_misses_query_directions(cfg):
    bad = load_world_config("tiny", {"test_db_yaws_deg": [0.0], "n_scenes": 1})
    with pytest.raises(UgnaError, match="test queries have no positive"):
        check_positives(plan_world(bad, 0).frames, bad)


def test_training_looks_one_way_and_test_queries_do_not(store, world, cfg):
    for split in ("train", "val"):
        yaws = np.array([street_yaw(world, f) for f in store.frames(split=split)])
        assert np.abs(yaws).max() < 20.0, split
    shifted = store.frames(session="test-shifted")
    kinds = {viewpoint_kind(f) for f in shifted}
    assert kinds == {"reversed", "yawed", "offset"}
    for f in shifted:
        yaw = abs(street_yaw(world, f))
        if viewpoint_kind(f) == "reversed":
            assert yaw > 150
        elif viewpoint_kind(f) == "yawed":
            assert 20 < yaw < 70
        else:
            lateral = world.street_pose(f.camera)[1] + cfg.lane_offset
            assert lateral >= cfg.test_offset_range[0] - 1.5
    db_yaws = np.array([street_yaw(world, f) for f in store.frames(session="test-db")])
    for target in cfg.test_db_yaws_deg:
        diff = np.abs((db_yaws - target + 180) % 360 - 180)
        assert (diff < 15).sum() >= len(db_yaws) // len(cfg.test_db_yaws_deg) - 1
    assert all(viewpoint_kind(f) == "forward" for f in store.frames(session="test-aligned"))


def test_cameras_stay_in_the_valid_region(store, world):
    for scene in world.scenes:
        c = np.array([f.camera.center for f in store.frames(scene=scene)])
        assert world.in_valid_region(scene, c).all()


# -- images and appearance --------------------------------------------------------------------
def test_images_are_textured_not_blank(store):
    for f in store.frames():
        img = store.image(f).astype(np.float32)
        grad = np.abs(np.diff(img.mean(-1), axis=1)).mean()
        assert img.std() > 15 and grad > 1.0, f.name


def test_sessions_differ_in_appearance_at_the_same_pose(store, world):
    cam = store.frames(session="train-db")[2].camera
    means = {k: world.render([cam], session=k, depth=False)[0][0].reshape(-1, 3).mean(0)
             for k in world.doc["appearances"]}
    keys = list(means)
    for i, a in enumerate(keys):
        for b in keys[i + 1:]:
            assert np.abs(means[a] - means[b]).max() > 3.0, (a, b)


def _edges(img: np.ndarray) -> np.ndarray:
    """A crude appearance-invariant descriptor: normalised gradient magnitudes of a thumbnail."""
    from PIL import Image

    g = np.asarray(Image.fromarray(img).convert("L").resize((64, 48), Image.BILINEAR), np.float32)
    d = np.concatenate([np.abs(np.diff(g, axis=1)).ravel(), np.abs(np.diff(g, axis=0)).ravel()])
    return (d - d.mean()) / (d.std() + 1e-6)


def test_places_are_distinguishable_across_sessions(store):
    """Even a hand-made edge descriptor retrieves the right place far above chance."""
    th = Thresholds.from_meta(store.meta)
    hits = chance = n = 0
    for split in ("train", "val", "test"):
        q, db = store.frames(split=split, role="query"), store.frames(split=split, role="database")
        dq = np.array([_edges(store.image(f)) for f in q])
        dd = np.array([_edges(store.image(f)) for f in db])
        nearest = np.argmin(((dq[:, None] - dd[None]) ** 2).sum(-1), axis=1)
        pos = positives(q, db, th)
        hits += sum(nearest[i] in pos[i] for i in range(len(q)))
        chance += sum(len(p) / len(db) for p in pos)
        n += len(q)
    assert hits / n > 2 * chance / n


# -- oracle -------------------------------------------------------------------------------------
def test_oracle_reproduces_stored_frames(store, world):
    frames = store.frames()
    for f in (frames[0], frames[len(frames) // 2], frames[-1]):
        rgb, depth = world.render([f.camera], session=f.session)
        assert rgb.dtype == np.uint8 and rgb.shape == (1, f.camera.height, f.camera.width, 3)
        assert depth.dtype == np.float32 and depth.shape == rgb.shape[:3]
        np.testing.assert_array_equal(rgb[0], store.image(f))


def test_depth_is_the_distance_to_a_known_facade_plane(store, world, cfg):
    scene = world.scenes[0]
    end = world.doc["scenes"][scene]["facades"][-2]  # the front closing the street at x = L
    normal, origin = np.array(end["normal"]), np.array(end["origin"])
    t = np.asarray(world.doc["scenes"][scene]["transform"])
    eye = t[:3, :3] @ np.array([cfg.street_length / 2, 0.0, 1.6]) + t[:3, 3]
    ref = store.frames(scene=scene)[0].camera
    cam = Camera(look_at(eye, eye - normal), ref.K, ref.width, ref.height)
    _, depth = world.render([cam], session=None)
    expected = float((origin - eye) @ -normal)
    centre = depth[0, ref.height // 2 - 2:ref.height // 2 + 2, ref.width // 2 - 2:ref.width // 2 + 2]
    np.testing.assert_allclose(centre, expected, rtol=0, atol=2e-3)


def _ray_hit(mesh, origin: np.ndarray, direction: np.ndarray) -> float:
    """Nearest ray-triangle hit distance (Moller-Trumbore, vectorised over triangles)."""
    tri = mesh.triangles  # [T, 3, 3]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - tri[:, 0]
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ direction) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6)
    return float(t[hit].min()) if hit.any() else np.inf


def test_depth_at_stored_frames_matches_the_geometry_in_front(store, world):
    checked = 0
    for f in store.frames()[::17]:
        cam = f.camera
        _, depth = world.render([cam], session=f.session)
        v, u = cam.height // 2, cam.width // 2
        patch = depth[0, v - 1:v + 2, u - 1:u + 2]
        if patch.min() <= 0 or patch.max() - patch.min() > 0.3:
            continue  # sky or a depth edge at the centre: no single surface to compare
        ray = cam.c2w[:3, :3] @ np.linalg.solve(cam.K, [u, v, 1.0])
        hit = _ray_hit(world.geometry(f.scene, f.session), cam.center, ray / np.linalg.norm(ray))
        expected = hit * (ray / np.linalg.norm(ray)) @ cam.forward  # z-depth along the optical axis
        assert abs(depth[0, v, u] - expected) < 5e-3 + 1e-4 * expected, f.name
        checked += 1
    assert checked >= 4


def test_camera_axes_unprojected_road_pixels_lie_on_the_road(store, world):
    """Pixel (u, v) + depth -> world via Camera (OpenCV axes, K) lands on the plane z = 0."""
    f = store.frames()[0]
    t = np.asarray(world.doc["scenes"][f.scene]["transform"])
    eye = t[:3, :3] @ np.array([10.0, -1.0, 1.6]) + t[:3, 3]
    target = t[:3, :3] @ np.array([16.0, 0.5, 0.0]) + t[:3, 3]
    cam = Camera(look_at(eye, target), f.camera.K, f.camera.width, f.camera.height)
    _, depth = world.render([cam], session=None)
    v, u = np.mgrid[0:cam.height, 0:cam.width]
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(cam.K).T  # z = 1
    pts = cam.center + (rays * depth[0][..., None]) @ cam.c2w[:3, :3].T
    local = world.to_street(f.scene, pts.reshape(-1, 3)).reshape(pts.shape)
    road = (depth[0] > 0) & (np.abs(local[..., 1]) < 5.0) & (np.abs(local[..., 2]) < 0.1)
    assert road.sum() > 0.2 * road.size
    err = np.abs(local[..., 2][road])
    assert np.median(err) < 1e-3 and np.percentile(err, 90) < 5e-3
    # a road point lies, in the render, where Camera.project puts it (depth interpolated there)
    uv, z = cam.project(t[:3, :3] @ np.array([14.0, 0.0, 0.0]) + t[:3, 3])
    (x, y), (x0, y0) = uv[0], np.floor(uv[0]).astype(int)
    fx, fy = x - x0, y - y0
    d = depth[0, y0:y0 + 2, x0:x0 + 2]
    at = (d[0, 0] * (1 - fx) + d[0, 1] * fx) * (1 - fy) + (d[1, 0] * (1 - fx) + d[1, 1] * fx) * fy
    assert z[0] > 0 and at == pytest.approx(z[0], abs=5e-3)


def test_world_renders_the_same_under_osmesa(tiny, store):
    ok, why = gl_available("osmesa")
    if not ok:
        pytest.skip(f"OSMesa unavailable: {why}")
    code = (
        "import sys, numpy as np\n"
        "from ugna.data.store import FrameStore\nfrom ugna.data.synth import load_world\n"
        f"s = FrameStore.open({str(tiny)!r}); f = s.frames()[5]\n"
        "with load_world(s.root) as w: rgb, d = w.render([f.camera], session=f.session)\n"
        "mse = ((rgb[0].astype(float) - s.image(f)) ** 2).mean()\n"
        "print(10 * np.log10(255 ** 2 / max(mse, 1e-9)))\n")
    env = {"UGNA_GL_PLATFORM": "osmesa", "PYOPENGL_PLATFORM": "osmesa", "PATH": "/usr/bin:/bin"}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         cwd=ROOT, timeout=120)
    assert res.returncode == 0, res.stderr
    assert float(res.stdout.strip().splitlines()[-1]) > 28.0  # same scene; OSMesa has no MSAA


# -- determinism, writing, cache --------------------------------------------------------------
def _snapshot(root: Path) -> tuple[list, list]:
    with FrameStore.open(root) as s:
        frames = s.frames()
        return ([(f.name, f.camera.c2w.round(12).tolist()) for f in frames],
                [s.image_path(f).read_bytes() for f in frames])


def test_same_seed_same_world_other_seed_other_world(tiny, tmp_path):
    again = tmp_path / "again"
    generate_world(again, "tiny", seed=0, progress=False).close()
    poses, images = _snapshot(tiny)
    poses2, images2 = _snapshot(again)
    assert poses == poses2 and images == images2
    other = tmp_path / "other"
    generate_world(other, "tiny", seed=1, progress=False).close()
    poses3, images3 = _snapshot(other)
    assert [p for _, p in poses3] != [p for _, p in poses]
    assert sum(a != b for a, b in zip(images3, images)) > 0.9 * len(images)


def test_existing_output_is_refused_and_nothing_is_left_behind(tiny, tmp_path):
    with pytest.raises(UgnaError, match="already exists"):
        generate_world(tiny, "tiny", progress=False)
    with pytest.raises(UgnaError, match="unknown WorldConfig key 'n_scene'"):
        generate_world(tmp_path / "x", "tiny", overrides={"n_scene": 3}, progress=False)
    assert list(tmp_path.iterdir()) == [] and not any(".partial-" in p.name for p in tiny.parent.iterdir())


def test_default_world_is_generated_once_then_reused(tmp_path, monkeypatch):
    import ugna.data.synth.generate as gen

    calls = []
    real = gen.generate_world

    def small(out, preset, **kw):
        calls.append(preset)
        return real(out, "tiny", **{**kw, "overrides": {"n_scenes": 1}})

    monkeypatch.setattr(gen, "generate_world", small)
    monkeypatch.setenv("UGNA_CACHE", str(tmp_path))
    first = default_world(progress=False)
    assert first == tmp_path / "world-default-seed0" and (first / "manifest.sqlite").is_file()
    assert default_world(progress=False) == first and calls == ["default"]
