"""The `mesh` and `points` backends on the tiny embedded world (tiny preset, seconds to fit).

Shapes, determinism and the generic save/load round trip are also covered by the conformance
suite; this file checks what is specific to reconstruction: quality above a constant image,
depth against the world's true depth, pixel-exact camera conventions in the render path, the
known poses kept by the sparse model, and `load` never reconstructing.
"""
import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import skip_unless_available
from ugna.errors import UgnaError
from ugna.metrics import psnr
from ugna.render import create_renderer

ROOT = Path(__file__).resolve().parents[1]
for _name in ("mesh", "points"):
    skip_unless_available(_name, module=True)


@pytest.fixture(scope="module")
def store(tiny_store):
    return tiny_store


@pytest.fixture(scope="module")
def world(tiny_scene):
    return tiny_scene


@pytest.fixture(scope="module", params=["mesh", "points"])
def fitted(request, store, tmp_path_factory):
    out = tmp_path_factory.mktemp(f"fit-{request.param}")
    r = create_renderer(request.param, preset="tiny")
    report = r.fit(None, store, out, progress=False)  # None: the store's real train frames
    return r, out, report


@pytest.fixture(scope="module")
def aligned(store):
    """Held-out forward-looking queries (the views a reconstruction from training can cover)."""
    return store.frames(split="test", session="test-aligned", synthetic=False)


def out_copy(r, out: Path) -> Path:
    """A saved copy of fitted renderer `r` (in a sibling folder of its fit directory)."""
    dst = out.parent / f"{out.name}-copy"
    if not dst.exists():
        r.save(dst)
    return dst


def _mean_colour_image(store, shape):
    train = [store.image(f) for f in store.frames(split="train", synthetic=False)]
    mean = np.round(np.mean([t.reshape(-1, 3).mean(0) for t in train], axis=0)).astype(np.uint8)
    return np.broadcast_to(mean, shape)


def test_fit_uses_the_train_frames_of_every_scene(fitted, store):
    r, _, report = fitted
    train = store.frames(split="train", synthetic=False)
    assert report.frames == len(train)
    assert set(r.info["scenes"]) == {f.scene for f in train}
    assert report.details["vertices"] == len(r.dense.vertices) > 100  # what it reports it has
    assert report.details["points"] == len(r.dense.points) > 100


def test_heldout_psnr_beats_a_constant_image(fitted, store, aligned):
    """Floor: clearly better than the best constant guess (the mean training colour)."""
    r, _, _ = fitted
    ours, constant = [], []
    for f in aligned:
        gt = store.image(f)
        ours.append(psnr(r.render([f.camera]).rgb[0], gt))
        constant.append(psnr(_mean_colour_image(store, gt.shape), gt))
    assert np.mean(ours) > np.mean(constant) + 0.5, (np.mean(ours), np.mean(constant))


def test_depth_is_positive_and_right_where_geometry_is(fitted, store, world):
    r, _, _ = fitted
    frame = store.frames(split="train", session="train-db", synthetic=False)[0]
    out = r.render([frame.camera])
    assert out.depth.dtype == np.float32 and np.all(out.depth >= 0)
    _, true = world.render([frame.camera])
    both = (out.depth[0] > 0) & (true[0] > 0)
    assert both.mean() > 0.2, "almost nothing of the training view was reconstructed"
    rel = np.abs(out.depth[0][both] - true[0][both]) / true[0][both]
    assert np.median(rel) < 0.1


def test_render_path_matches_camera_project(fitted, store):
    """Geometry projected by `Camera.project` lands where pyrender draws it: the rendered depth
    at the projected pixel equals the vertex's camera z more often there than one pixel off."""
    r, out, _ = fitted
    if r.spec.name == "points":  # one-pixel splats: each point covers exactly its own pixel
        r = type(r).load(out_copy(r, out))
        r.config = dataclasses.replace(r.config, point_size=1.0)
    cam = store.frames(split="train", synthetic=False)[0].camera
    depth = r.render([cam]).depth[0]
    pts = r.dense.points if r.spec.name == "points" else r.dense.vertices
    uv, z = cam.project(pts)
    u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    ok = (z > 0) & (u >= 2) & (u < cam.width - 2) & (v >= 2) & (v < cam.height - 2)
    u, v, z = u[ok], v[ok], z[ok]

    def agree(du, dv):
        return float(np.mean(np.abs(depth[v + dv, u + du] - z) < 0.01 * z))

    exact = agree(0, 0)
    assert ok.sum() > 100 and exact > 0.02, "projected geometry is not where it is drawn"
    for du, dv in ((1, 0), (-1, 0), (0, 1), (0, -1), (2, 0), (0, 2)):
        assert exact > agree(du, dv), f"drawn geometry is offset by ({du}, {dv}) px"


def test_known_world_points_land_at_their_pixels(fitted, store, world):
    """True world points seen by a held-out camera, where the reconstruction has them: the
    reconstructed geometry nearest each projects within a pixel or two of `Camera.project`."""
    r, _, _ = fitted
    cam = store.frames(split="test", session="test-aligned", synthetic=False)[0].camera
    _, true = world.render([cam])
    rendered = r.render([cam]).depth[0]
    good = (true[0] > 0) & (rendered > 0) & (np.abs(rendered - true[0]) < 0.03 * true[0])
    vs, us = np.nonzero(good)
    pick = np.linspace(0, len(us) - 1, min(50, len(us))).astype(int)
    assert len(pick) >= 10, "too little correct geometry to check"
    u, v = us[pick], vs[pick]
    z = true[0][v, u].astype(np.float64)
    local = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], -1)
    world_pts = local @ cam.c2w[:3, :3].T + cam.c2w[:3, 3]  # [K, 3] known points
    assert np.allclose(cam.project(world_pts)[0], np.stack([u, v], -1), atol=1e-6)
    geo = r.dense.points if r.spec.name == "points" else r.dense.vertices
    from scipy.spatial import cKDTree

    nearest = geo[cKDTree(geo).query(world_pts)[1]]
    err = np.linalg.norm(cam.project(nearest)[0] - np.stack([u, v], -1), axis=1)
    assert np.median(err) < 2.0, np.median(err)


def test_sparse_model_keeps_the_known_poses(fitted, store):
    import pycolmap

    r, out, _ = fitted
    first = next(iter(r.info["scenes"]))
    frames = [f for f in store.frames(split="train", synthetic=False) if f.scene == first]
    rec = pycolmap.Reconstruction(out / "sparse" / "00")
    assert rec.num_reg_images() == len(frames) and rec.num_points3D() > 20
    by_name = sorted(rec.images.values(), key=lambda im: im.name)
    for frame, im in zip(frames, by_name):  # images are written as 00000.png, 00001.png, ...
        R, t = frame.camera.to_colmap()
        pose = im.cam_from_world()
        assert np.allclose(pose.rotation.matrix(), R, atol=1e-9)
        assert np.allclose(pose.translation, t, atol=1e-9)


def test_save_load_renders_identically_without_reconstructing(fitted, store, tmp_path, monkeypatch):
    import backends.mesh.dense as dense
    import backends.common.sparse as sparse

    r, _, _ = fitted
    r.save(tmp_path)
    for f in ("mesh.ply", "points.ply", "reconstruction.json", "sparse/00/points3D.bin"):
        assert (tmp_path / f).is_file(), f
    def refuse(*a, **k):
        raise AssertionError("load reconstructed")
    monkeypatch.setattr(sparse, "reconstruct_sparse", refuse)
    monkeypatch.setattr(dense, "reconstruct_dense", refuse)
    loaded = type(r).load(tmp_path)
    assert loaded.config == r.config
    cams = [f.camera for f in store.frames(split="test", synthetic=False)[:3]]
    a, b = r.render(cams), loaded.render(cams)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)


def test_ply_round_trip_is_exact(tmp_path):
    from backends.common.plyio import read_mesh_ply, read_points_ply, write_mesh_ply, write_points_ply

    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3)).astype(np.float32)
    f = rng.integers(0, 50, (30, 3)).astype(np.int32)
    c = rng.integers(0, 256, (50, 3)).astype(np.uint8)
    write_mesh_ply(tmp_path / "m.ply", v, f, c)
    write_points_ply(tmp_path / "p.ply", v, c)
    v2, f2, c2 = read_mesh_ply(tmp_path / "m.ply")
    p2, pc2 = read_points_ply(tmp_path / "p.ply")
    assert np.array_equal(v, v2) and np.array_equal(f, f2) and np.array_equal(c, c2)
    assert np.array_equal(v, p2) and np.array_equal(c, pc2)
    import trimesh  # other tools read the files too

    assert len(trimesh.load(tmp_path / "m.ply", process=False).faces) == 30


def test_load_of_a_wrong_directory_is_a_clear_error(tmp_path):
    from backends.mesh import MeshRenderer

    with pytest.raises(UgnaError, match="reconstruction.json"):
        MeshRenderer.load(tmp_path)


def test_config_rejects_bad_values_naming_the_field():
    from ugna.render import renderer_config

    for bad in ({"fusion": "marching"}, {"depth_method": "sift"}, {"ncc_window": 4},
                {"voxel_rel": 0.0}, {"sweep_planes": "all"}, {"background": "white"}):
        with pytest.raises(UgnaError, match=f"overrides for mesh: {next(iter(bad))} must be"):
            renderer_config("mesh", overrides=bad)


def test_importing_the_backend_is_light():
    code = ("import sys, importlib.metadata as m\n"
            "for ep in m.entry_points(group='ugna.renderers'):\n"
            "    if ep.name in ('mesh', 'points'): ep.load()\n"
            "heavy = ('pycolmap', 'open3d', 'pyrender', 'cv2', 'OpenGL')\n"
            "print(sorted(k for k in heavy if k in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


def test_a_view_that_sees_nothing_shows_the_environment_not_one_colour(fitted, store):
    """A camera far outside the reconstruction, looking away from it, draws nothing: it shows
    the training frames' colour by elevation (sky above the horizon, road below), not the flat
    mean colour of an image with nothing to inpaint from."""
    from backends.mesh.environment import environment_image
    from ugna.cameras import Camera, look_at

    r, _, _ = fitted
    ref = store.frames(split="train", synthetic=False)[0].camera
    pos = r.dense.points if len(r.dense.points) else r.dense.vertices
    centre = pos.mean(0)
    away = centre + np.array([5000.0, 0.0, 0.0])  # far beyond the scene, looking further away
    eye = away.copy()
    eye[2] = ref.center[2]
    cam = Camera(look_at(eye, eye + np.array([1.0, 0.0, 0.0])), ref.K, ref.width, ref.height)
    out = r.render([cam])
    assert not (out.depth[0] > 0).any()
    env = np.asarray(r.info["environment"], np.uint8)
    np.testing.assert_array_equal(out.rgb[0], environment_image(env, cam, np.asarray(r.info["up"])))
    top, bottom = out.rgb[0, 0].astype(float).mean(0), out.rgb[0, -1].astype(float).mean(0)
    assert np.abs(top - bottom).max() > 20, (top, bottom)  # not one colour


def test_environment_is_the_training_colour_at_each_elevation():
    """Planted images: everything above the horizon blue, below grey. A camera turned the other
    way and pitched down sees blue exactly where its rays point above the horizon."""
    from backends.mesh.environment import (elevation_sums, environment, environment_image,
                                           ray_elevation)
    from ugna.cameras import Camera, intrinsics_matrix, look_at

    up = np.array([0.0, 0.0, 1.0])
    K = intrinsics_matrix(60.0, 60.0, 39.5, 29.5)
    cams, imgs = [], []
    for yaw in np.radians([0, 40, 80]):
        c = Camera(look_at([0, 0, 1.6], [np.cos(yaw), np.sin(yaw), 1.6]), K, 80, 60)
        sky = ray_elevation(c, up) > 0
        img = np.where(sky[..., None], np.array([40, 90, 220], np.uint8), np.uint8(100))
        cams.append(c)
        imgs.append(img.astype(np.uint8))
    env = environment(*elevation_sums(cams, imgs, up, stride=1))
    other = Camera(look_at([0, 0, 1.6], [-1.0, -0.2, 1.3]), K, 80, 60)  # backwards, pitched down
    seen = environment_image(env, other, up)
    elev = ray_elevation(other, up)
    clear = np.abs(elev) > 2.0  # away from the horizon's bin
    np.testing.assert_array_equal(seen[clear & (elev > 0)], [[40, 90, 220]] * int((clear & (elev > 0)).sum()))
    assert np.all(seen[clear & (elev < 0)] == 100)
    assert (elev > 2).any() and (elev < -2).any()
