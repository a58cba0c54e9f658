"""The `mesh` and `points` backends on real captures (`../shared/data`), and the two pieces that
make object captures work: points triangulated from the known poses when the COLMAP model has
none, and the background shown where nothing was reconstructed (only small holes inpainted).

The fits use the `small` presets on the captures imported at half resolution (seconds each).
"""
from pathlib import Path

import numpy as np
import pytest

from conftest import SHARED_DATA, skip_unless_available
from ugna.metrics import psnr
from ugna.render import create_renderer

for _name in ("mesh", "points"):
    skip_unless_available(_name, module=True)

CAPTURES = {"dino": ("colmap", SHARED_DATA / "dino"),
            "fox": ("nerfstudio", SHARED_DATA / "fox" / "transforms.json")}


def _imported(name: str, tmp_path_factory):
    from ugna.data.importers import import_dataset
    from ugna.data.importers.common import ImportOptions

    fmt, src = CAPTURES[name]
    if not src.exists():
        pytest.skip(f"shared/data/{name} not present")
    dst = tmp_path_factory.mktemp(f"real-{name}") / name
    import_dataset(fmt, src, dst, ImportOptions(split=("test=every:8",), downscale=2))
    return dst


@pytest.fixture(scope="module", params=sorted(CAPTURES))
def capture(request, tmp_path_factory):
    from ugna.data.store import FrameStore

    with FrameStore.open(_imported(request.param, tmp_path_factory)) as store:
        yield request.param, store


def _flat(store, shape):
    train = [store.image(f) for f in store.frames(split="train", synthetic=False)]
    mean = np.mean([t.reshape(-1, 3).mean(0) for t in train], axis=0)
    return np.broadcast_to(np.round(mean).astype(np.uint8), shape)


@pytest.mark.parametrize("renderer", ["mesh", "points"])
def test_real_capture_beats_a_constant_image(capture, renderer, tmp_path):
    name, store = capture
    r = create_renderer(renderer, preset="small")
    r.fit(None, store, tmp_path, progress=False)
    test = store.frames(split="test", synthetic=False)
    ours, flat = [], []
    for f in test:
        gt = store.image(f)
        ours.append(psnr(r.render([f.camera]).rgb[0], gt))
        flat.append(psnr(_flat(store, gt.shape), gt))
    print(f"{name} {renderer}: {np.mean(ours):.2f} dB, flat {np.mean(flat):.2f} dB")
    assert np.mean(ours) > np.mean(flat) + 2.0, (name, renderer, np.mean(ours), np.mean(flat))


# -- triangulation from the known poses (the dino model's points3D.txt is empty) ------------------
def _axes_focus(cameras) -> np.ndarray:
    """The point nearest to all optical axes (least squares), [3]."""
    A, b = np.zeros((3, 3)), np.zeros(3)
    for c in cameras:
        P = np.eye(3) - np.outer(c.forward, c.forward)
        A += P
        b += P @ c.center
    return np.linalg.solve(A, b)


def test_points_are_triangulated_when_the_model_has_none(tmp_path_factory, tmp_path):
    from ugna.data.store import FrameStore
    from backends.common.sparse import reconstruct_sparse
    from backends.common.views import depth_ranges, resize_view

    if not (SHARED_DATA / "dino" / "sparse" / "0" / "points3D.txt").is_file():
        pytest.skip("shared/data/dino not present")
    assert (SHARED_DATA / "dino" / "sparse" / "0" / "points3D.txt").read_text().count("\n") <= 3
    with FrameStore.open(_imported("dino", tmp_path_factory)) as store:
        frames = store.frames(split="train", synthetic=False)[:16]
        views = [resize_view(f.camera, store.image(f), 320) for f in frames]
    assert not np.load(store.root / "sparse_points.npz")["xyz"].size  # nothing came with it
    model = reconstruct_sparse(views, tmp_path / "model", 2000, 60, 8, tmp_path / "scratch")
    assert len(model.xyz) > 100 and np.median(model.error) < 2.0
    cams = [v.camera for v in views]
    focus = _axes_focus(cams)  # the ring looks at the dinosaur
    ranges = depth_ranges(cams, model.xyz)
    dist = np.array([c.w2c[:3, :3][2] @ (focus - c.center) for c in cams])  # camera z of it
    assert np.all(ranges[:, 0] < dist) and np.all(dist < ranges[:, 1])
    assert np.all(np.abs(ranges[:, 2] / dist - 1) < 0.15), (ranges[:, 2], dist)


# -- background where nothing was reconstructed ---------------------------------------------------
def test_a_large_hole_shows_the_background_and_a_small_one_is_inpainted():
    from backends.mesh.raster import fill_empty

    h, w = 60, 80
    bg = np.array([10, 20, 30], np.uint8)
    rgb = np.broadcast_to(bg, (h, w, 3)).copy()
    depth = np.zeros((h, w), np.float32)
    rgb[:, 40:], depth[:, 40:] = (200, 180, 160), 1.0  # drawn surface on the right half
    depth[28:31, 58:61] = 0  # a 3x3 hole in the surface (the renderer drew background there)
    rgb[28:31, 58:61] = bg
    out = fill_empty(rgb, depth, max_fraction=0.01)
    assert np.array_equal(out[:, :38], rgb[:, :38])  # the left half (50 %) keeps the background
    assert np.all(np.abs(out[28:31, 58:61].astype(int) - (200, 180, 160)) <= 2)  # inpainted
    everything = fill_empty(rgb, depth, max_fraction=1.0)  # >= 1: every hole inpainted
    assert np.all(np.abs(everything[:, :30].astype(int) - (200, 180, 160)) <= 30)


def test_border_colour_is_the_backdrop_not_the_subject():
    from backends.mesh.renderer import border_colour, mean_colour

    ims = []
    for k in range(3):
        im = np.full((48, 64, 3), (5, 6, 7), np.uint8)  # dark backdrop
        im[8:44, 10 + k:60] = 240  # a bright subject, touching the right border
        ims.append(im)
    assert np.allclose(border_colour(ims), (5, 6, 7))
    assert mean_colour(ims)[0] > 100


def test_backdrop_share_tells_an_object_capture_from_a_scene():
    from backends.mesh.renderer import backdrop_share

    rng = np.random.default_rng(0)
    scene = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(3)]
    obj = [np.full((48, 64, 3), 8, np.uint8) for _ in range(3)]
    for im in obj:
        im[10:40, 15:50] = 230
    assert backdrop_share(obj) > 0.95 and backdrop_share(scene) < 0.3


# -- a capture of mixed image sizes and exposures ---------------------------------------------------
@pytest.fixture(scope="module")
def mixed_fox(tmp_path_factory):
    """fox with every other frame at 3/4 size (its own intrinsics) and every third one
    under-exposed to 60 %: what a capture from several cameras and auto-exposure looks like."""
    import json

    import cv2

    from ugna.data.importers import import_dataset
    from ugna.data.importers.common import ImportOptions
    from ugna.data.store import FrameStore

    src = SHARED_DATA / "fox" / "transforms.json"
    if not src.exists():
        pytest.skip("shared/data/fox not present")
    root = tmp_path_factory.mktemp("mixed-fox") / "capture"
    (root / "images").mkdir(parents=True)
    doc = json.loads(src.read_text())
    for i, fr in enumerate(doc["frames"]):
        img = cv2.imread(str(src.parent / fr["file_path"]))
        if i % 3 == 0:
            img = np.clip(img.astype(np.float32) * 0.6, 0, 255).astype(np.uint8)
        if i % 2 == 1:
            s = 0.75
            h, w = img.shape[:2]
            img = cv2.resize(img, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
            sx, sy = img.shape[1] / w, img.shape[0] / h
            fr.update(w=img.shape[1], h=img.shape[0], fl_x=doc["fl_x"] * sx, fl_y=doc["fl_y"] * sy,
                      cx=doc["cx"] * sx, cy=doc["cy"] * sy)
        name = f"images/{Path(fr['file_path']).stem}.png"
        cv2.imwrite(str(root / name), img)
        fr["file_path"] = name
    (root / "transforms.json").write_text(json.dumps(doc))
    dst = root.parent / "store"
    import_dataset("nerfstudio", root / "transforms.json", dst,
                   ImportOptions(split=("test=every:8",), downscale=2))
    with FrameStore.open(dst) as store:
        yield store


@pytest.mark.parametrize("renderer", ["mesh", "points"])
def test_mixed_sizes_and_exposures_still_beat_a_constant_image(mixed_fox, renderer, tmp_path):
    store = mixed_fox
    sizes = {(f.camera.width, f.camera.height) for f in store.frames(synthetic=False)}
    assert len(sizes) == 2, sizes
    r = create_renderer(renderer, preset="small")
    r.fit(None, store, tmp_path, progress=False)
    ours, flat = [], []
    for f in store.frames(split="test", synthetic=False):
        gt = store.image(f)
        out = r.render([f.camera]).rgb[0]
        assert out.shape == gt.shape
        ours.append(psnr(out, gt))
        flat.append(psnr(_flat(store, gt.shape), gt))
    print(f"mixed fox {renderer}: {np.mean(ours):.2f} dB, flat {np.mean(flat):.2f} dB")
    assert np.mean(ours) > np.mean(flat) + 2.0, (renderer, np.mean(ours), np.mean(flat))
