"""Importers: real captures (fern, fox), written fixtures per format, rules, thresholds, CLI."""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil

import cv2
import numpy as np
import pytest
from _importer_data import (CAMBRIDGE_HEADER, SHARED_DATA, cambridge_line,
                            colmap_reconstruction, ring_cameras, save_json, write_cambridge,
                            write_colmap, write_image, write_nerfstudio)
from PIL import Image
from scipy import ndimage

from ugna.cameras import Camera, intrinsics_matrix, llff_to_c2w
from ugna.data.importers import (IMPORTERS, ImportOptions, add_import_arguments, import_dataset,
                                 options_from_args)
from ugna.data.importers.assign import assign
from ugna.data.importers.common import SourceFrame
from ugna.data.store import FrameStore
from ugna.errors import DataError, UgnaError

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run

FERN, FOX = SHARED_DATA / "fern", SHARED_DATA / "fox"
needs_fern = pytest.mark.skipif(not FERN.is_dir(), reason=f"real capture missing: {FERN}")
needs_fox = pytest.mark.skipif(not FOX.is_dir(), reason=f"real capture missing: {FOX}")


def by_name(store: FrameStore) -> dict:
    return {f.name: f for f in store.frames()}


def assert_clean(dst):
    assert not list(dst.parent.glob("*.partial-*")) and not list(dst.parent.glob("*.old-*"))


# -- LLFF: fern ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fern(tmp_path_factory):
    dst = tmp_path_factory.mktemp("fern") / "store"
    report = import_dataset("llff", FERN, dst, ImportOptions(split=("test=every:8",)))
    return report, FrameStore.open(dst)


@needs_fern
def test_llff_fern_frames_poses_and_bounds(fern):
    report, store = fern
    rows = np.load(FERN / "poses_bounds.npy")
    frames = store.frames()
    assert report.frames == len(frames) == len(rows) == 20
    names = sorted(p.name for p in (FERN / "images_8").iterdir())
    assert [f.name for f in frames] == names
    for f, row in zip(frames, rows):
        c2w, (h, w, focal) = llff_to_c2w(row[:15].reshape(3, 5))
        assert (f.camera.width, f.camera.height) == (504, 378)
        np.testing.assert_allclose(f.camera.fx, focal * 504 / w)
        np.testing.assert_allclose(f.camera.fy, focal * 378 / h)
        np.testing.assert_allclose(f.camera.c2w, c2w, atol=1e-6)
        # stored bytes are the source file's, unchanged
        assert store.image_path(f).read_bytes() == (FERN / "images_8" / f.name).read_bytes()
    bounds = store.meta["bounds"]
    assert [b["name"] for b in bounds] == names
    np.testing.assert_allclose([[b["near"], b["far"]] for b in bounds], rows[:, 15:])


@needs_fern
def test_llff_fern_split_every_8_and_meta(fern):
    _, store = fern
    test = [f.name for f in store.frames(split="test")]
    assert test == [f.name for i, f in enumerate(store.frames()) if i % 8 == 0]  # 0, 8, 16
    assert len(store.frames(split="train", role="query")) == 8  # every 2nd train frame
    meta = store.meta
    assert meta["format"] == "llff" and meta["source"] == str(FERN) and meta["scene"] == "fern"
    assert "imported_at" in meta and meta["pos_angle"] is None
    centres = np.array([f.camera.center for f in store.frames()])
    diag = np.linalg.norm(centres.max(0) - centres.min(0))
    np.testing.assert_allclose(meta["pos_dist"], 0.1 * diag)
    np.testing.assert_allclose(meta["neg_dist"], 2.5 * meta["pos_dist"])


@needs_fern
def test_llff_downscale_and_explicit_thresholds(tmp_path):
    opts = ImportOptions(downscale=3, pos_dist=0.5, pos_angle=30.0)
    import_dataset("llff", FERN, tmp_path / "s", opts)
    store = FrameStore.open(tmp_path / "s")
    f = store.frames()[0]
    full = Camera.from_llff(np.load(FERN / "poses_bounds.npy")[0, :15].reshape(3, 5), 504, 378)
    expected = full.scaled(168, 126)
    assert (f.camera.width, f.camera.height) == (168, 126)
    np.testing.assert_allclose(f.camera.K, expected.K)
    assert store.image(f).shape == (126, 168, 3) and f.path.endswith(".png")
    meta = store.meta
    assert (meta["pos_dist"], meta["neg_dist"], meta["pos_angle"]) == (0.5, 1.25, 30.0)


# -- nerfstudio: fox ----------------------------------------------------------------------------
@needs_fox
def test_nerfstudio_fox_poses_and_undistortion(tmp_path):
    report = import_dataset("nerfstudio", FOX / "transforms.json", tmp_path / "fox")
    doc = json.loads((FOX / "transforms.json").read_text())
    store = FrameStore.open(tmp_path / "fox")
    frames = by_name(store)
    assert report.frames == len(frames) == len(doc["frames"]) == 67
    assert report.undistorted == 67 and store.meta["undistorted"] is True
    K = intrinsics_matrix(doc["fl_x"], doc["fl_y"], doc["cx"] - 0.5, doc["cy"] - 0.5)
    dist = np.array([doc[k] for k in ("k1", "k2", "p1", "p2")])
    new_k, _ = cv2.getOptimalNewCameraMatrix(K, dist, (270, 480), 0, (270, 480))
    for fd in doc["frames"]:
        f = frames[fd["file_path"]]
        m = np.array(fd["transform_matrix"])
        np.testing.assert_allclose(f.camera.center, m[:3, 3], atol=1e-9)
        back = m[:3, 2] / np.linalg.norm(m[:3, 2])
        np.testing.assert_allclose(f.camera.forward, -back, atol=1e-6)
        assert (f.camera.width, f.camera.height) == (270, 480)
        np.testing.assert_allclose(f.camera.K, new_k)
    assert store.image(frames["images/0001.jpg"]).shape == (480, 270, 3)
    assert frames["images/0001.jpg"].path == "images/images/0001.png"


def _dots_image(size, centres, radius=2.5):
    """Black image with white discs at `centres` [N, 2] (pixel coordinates, integer centres)."""
    yy, xx = np.mgrid[0:size[1], 0:size[0]]
    img = np.zeros((size[1], size[0]), np.float64)
    for u, v in centres:
        img = np.maximum(img, np.clip(radius + 0.5 - np.hypot(xx - u, yy - v), 0, 1))
    return img


def _centroids(gray: np.ndarray) -> np.ndarray:
    labels, n = ndimage.label(gray > 0.3)
    return np.array(ndimage.center_of_mass(gray, labels, range(1, n + 1)))[:, ::-1]  # (u, v)


def test_nerfstudio_undistorts_known_radial_distortion(tmp_path):
    """A grid of dots seen through k1 = -0.25 comes back to its pinhole positions (< 1 px)."""
    w, h, k1 = 160, 120, -0.25
    K = intrinsics_matrix(110.0, 110.0, 79.5, 59.5)
    dist = np.array([k1, 0.0, 0.0, 0.0])
    # ideal (pinhole) dot positions on a grid, in normalised camera coordinates
    gx, gy = np.meshgrid(np.linspace(-0.55, 0.55, 7), np.linspace(-0.4, 0.4, 5))
    normalised = np.stack([gx.ravel(), gy.ravel()], 1)  # [35, 2]
    # render the distorted image: a pixel p_d shows the ideal image at undistort(p_d)
    pd = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 1, 2).astype(np.float64)
    und = cv2.undistortPoints(pd, K, dist, P=K).reshape(h, w, 2).astype(np.float32)
    ideal = _dots_image((w, h), normalised @ K[:2, :2].T + K[:2, 2])
    distorted = cv2.remap(ideal.astype(np.float32), und[..., 0], und[..., 1], cv2.INTER_LINEAR)
    (tmp_path / "src").mkdir()
    gray = (distorted * 255).astype(np.uint8)
    Image.fromarray(np.repeat(gray[..., None], 3, 2)).save(tmp_path / "src" / "grid.png")
    save_json(tmp_path / "src" / "transforms.json", {
        "fl_x": 110.0, "fl_y": 110.0, "cx": 80.0, "cy": 60.0, "w": w, "h": h, "k1": k1,
        "k2": 0.0, "p1": 0.0, "p2": 0.0, "camera_model": "OPENCV",
        "frames": [{"file_path": "grid", "transform_matrix": np.eye(4).tolist()}]})
    import_dataset("nerfstudio", tmp_path / "src", tmp_path / "dst")
    store = FrameStore.open(tmp_path / "dst")
    f = store.frames()[0]
    assert f.name == "grid.png" and f.path == "images/grid.png"
    expected = normalised @ f.camera.K[:2, :2].T + f.camera.K[:2, 2]  # where dots must be now
    found = _centroids(store.image(f)[..., 0] / 255.0)
    err = np.linalg.norm(found[:, None] - expected[None], axis=2).min(0)
    assert len(found) == len(expected) and err.max() < 1.0, err.max()
    before = _centroids(distorted)  # the source really was distorted by several pixels
    assert np.linalg.norm(before[:, None] - expected[None], axis=2).min(0).max() > 3.0


def test_nerfstudio_ngp_camera_angle_and_missing_extension(tmp_path):
    cams = ring_cameras(2)
    for i in range(2):
        write_image(tmp_path / "src" / "train" / f"r_{i}.png", i)
    save_json(tmp_path / "src" / "transforms.json", {"camera_angle_x": 1.0, "frames": [
        {"file_path": f"./train/r_{i}", "transform_matrix": c.to_nerfstudio().tolist()}
        for i, c in enumerate(cams)]})
    import_dataset("nerfstudio", tmp_path / "src", tmp_path / "dst")
    frames = FrameStore.open(tmp_path / "dst").frames()
    assert [f.name for f in frames] == ["train/r_0.png", "train/r_1.png"]
    np.testing.assert_allclose(frames[0].camera.fx, 16 / np.tan(0.5))
    np.testing.assert_allclose([frames[0].camera.cx, frames[0].camera.cy], [15.5, 11.5])
    np.testing.assert_allclose(frames[1].camera.c2w, cams[1].c2w, atol=1e-9)


# -- cambridge ----------------------------------------------------------------------------------
def test_cambridge_splits_sessions_roles_focal_and_poses(tmp_path):
    cams = write_cambridge(tmp_path / "KingsCollege")
    report = import_dataset("cambridge", tmp_path / "KingsCollege", tmp_path / "dst")
    store = FrameStore.open(tmp_path / "dst")
    frames = by_name(store)
    assert report.frames == 6 and set(frames) == set(cams)
    for i, (name, cam) in enumerate(sorted(cams.items())):
        f = frames[name]
        np.testing.assert_allclose(f.camera.c2w, cam.c2w, atol=1e-8)
        np.testing.assert_allclose(f.camera.K, intrinsics_matrix(28.0 + i, 28.0 + i, 15.5, 11.5))
        assert f.scene == "KingsCollege" and f.session == name.split("/")[0]
        assert f.split == ("train" if name.startswith("seq1") else "test")
    roles = [frames[n].role for n in sorted(cams)]
    assert roles == ["database", "query", "database", "query", "database", "query"]
    meta = store.meta
    assert (meta["pos_dist"], meta["neg_dist"], meta["pos_angle"]) == (10.0, 25.0, None)


def test_cambridge_validation_is_the_last_training_sequence_and_test_its_own_file(tmp_path):
    """Several training sequences: the default layout makes the last one (natural order)
    validation, keeps dataset_test.txt as test, and pairs sequences for roles: the largest
    training sequence is the database, the other training sequence the queries."""
    root = tmp_path / "Shop"
    seqs = {"seq1": 4, "seq3": 3, "seq10": 3}
    train = [f"{q}/frame{i:05d}.png" for q, n in seqs.items() for i in range(1, n + 1)]
    test = ["seq2/frame00001.png", "seq2/frame00002.png"]
    cams = ring_cameras(len(train) + len(test))
    for i, name in enumerate(train + test):
        write_image(root / name, i)
    (root / "dataset_train.txt").write_text(
        CAMBRIDGE_HEADER + "\n".join(cambridge_line(n, c) for n, c in zip(train, cams)) + "\n")
    (root / "dataset_test.txt").write_text(
        CAMBRIDGE_HEADER + "\n".join(cambridge_line(n, c) for n, c in zip(test, cams[len(train):])))
    report = import_dataset("cambridge", root, tmp_path / "dst", ImportOptions(focal=30.0))
    frames = by_name(FrameStore.open(tmp_path / "dst"))
    split = {n: f.split for n, f in frames.items()}
    assert {n for n, s in split.items() if s == "val"} == {n for n in train if n.startswith("seq10/")}
    assert {n for n, s in split.items() if s == "test"} == set(test)
    assert {n for n, f in frames.items() if f.split == "train" and f.role == "database"} == \
        {n for n in train if n.startswith("seq1/")}
    assert {n for n, f in frames.items() if f.split == "train" and f.role == "query"} == \
        {n for n in train if n.startswith("seq3/")}
    assert any("carved" in n and "whole sessions" in n for n in report.notes)
    assert "thresholds: pos_dist 10 m, neg_dist 25 m" in report.summary()


def test_cambridge_focal_option_overrides_nvm_and_replaces_with_force(tmp_path):
    write_cambridge(tmp_path / "scene", nvm=False)
    import_dataset("cambridge", tmp_path / "scene", tmp_path / "dst", ImportOptions(focal=50.0))
    opts = ImportOptions(focal=40.0, force=True, pos_dist=5.0, role=("query=glob:seq2/*",))
    import_dataset("cambridge", tmp_path / "scene", tmp_path / "dst", opts)
    store = FrameStore.open(tmp_path / "dst")
    assert {f.camera.fx for f in store.frames()} == {40.0}
    assert (store.meta["pos_dist"], store.meta["neg_dist"]) == (5.0, 12.5)
    assert [f.role for f in store.frames(split="test")] == ["query", "query"]
    assert_clean(tmp_path / "dst")


# -- colmap -------------------------------------------------------------------------------------
@pytest.mark.parametrize("binary", [False, True], ids=["text", "binary"])
def test_colmap_text_and_binary_models(tmp_path, binary):
    cams = ring_cameras(5)
    rec = colmap_reconstruction(cams)
    model = write_colmap(tmp_path / "proj", rec, binary=binary)
    write_image(tmp_path / "proj" / "images" / "extra.png", 9)  # not in the model
    report = import_dataset("colmap", tmp_path / "proj", tmp_path / "dst")
    assert (model / ("images.bin" if binary else "images.txt")).is_file()
    store = FrameStore.open(tmp_path / "dst")
    frames = store.frames()
    assert [f.name for f in frames] == [f"im{i:02d}.png" for i in range(1, 6)]
    for f, cam in zip(frames, cams):
        np.testing.assert_allclose(f.camera.c2w, cam.c2w, atol=1e-9)
        np.testing.assert_allclose(f.camera.K, cam.K)
    assert report.skipped == [("extra.png", "image not in the COLMAP model")]
    pts = np.load(tmp_path / "dst" / "sparse_points.npz")
    assert pts["xyz"].shape == (5, 3) and pts["rgb"].dtype == np.uint8
    np.testing.assert_allclose(pts["xyz"][2], [0.2, -0.4, 0.3])
    assert pts["rgb"][2].tolist() == [20, 20, 248]


def test_colmap_opencv_model_is_undistorted(tmp_path):
    cams = ring_cameras(3)
    params = [30.0, 31.0, 16.0, 12.0, -0.1, 0.01, 0.001, 0.0]
    rec = colmap_reconstruction(cams, "OPENCV", params)
    write_colmap(tmp_path / "proj", rec, model_dir="sparse")
    report = import_dataset("colmap", tmp_path / "proj", tmp_path / "dst")
    f = FrameStore.open(tmp_path / "dst").frames()[0]
    K = intrinsics_matrix(30.0, 31.0, 15.5, 11.5)
    new_k, _ = cv2.getOptimalNewCameraMatrix(K, np.array(params[4:]), (32, 24), 0, (32, 24))
    np.testing.assert_allclose(f.camera.K, new_k)
    assert report.undistorted == 3 and f.path == "images/im01.png"


# -- images: SfM --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fern_sfm(tmp_path_factory):
    """SfM on a copy of fern's 20 images plus one noise image that cannot register."""
    root = tmp_path_factory.mktemp("sfm")
    (root / "photos").mkdir()
    for image in (FERN / "images_8").iterdir():  # copyfile: the shared data is read-only
        shutil.copyfile(image, root / "photos" / image.name)
    write_image(root / "photos" / "zz_noise.png", 0, size=(504, 378))
    report = import_dataset("images", root / "photos", root / "store",
                            ImportOptions(sfm_max_features=2048))
    return report, FrameStore.open(root / "store")


def _umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity (s, R, t) minimising |s R src + t - dst|; src, dst [N, 3]."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    u, sig, vt = np.linalg.svd(b.T @ a / len(src))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    R = u @ d @ vt
    s = np.trace(np.diag(sig) @ d) / a.var(0).sum()
    return s, R, mu_d - s * R @ mu_s


@needs_fern
def test_images_sfm_registers_fern_consistently_with_llff(fern_sfm):
    report, store = fern_sfm
    assert report.frames >= 16 and report.frames + len(report.skipped) == 21
    assert ("zz_noise.png", "not registered by SfM") in report.skipped
    rows = np.load(FERN / "poses_bounds.npy")
    names = sorted(p.name for p in (FERN / "images_8").iterdir())
    truth = {n: llff_to_c2w(r[:15].reshape(3, 5))[0] for n, r in zip(names, rows)}
    frames = store.frames()
    sfm_c = np.array([f.camera.center for f in frames])
    ref_c = np.array([truth[f.name][:3, 3] for f in frames])
    s, R, t = _umeyama(sfm_c, ref_c)
    residual = np.linalg.norm(sfm_c @ (s * R).T + t - ref_c, axis=1)
    extent = np.linalg.norm(ref_c.max(0) - ref_c.min(0))
    assert residual.max() < 0.05 * extent, (residual.max(), extent)
    for f in frames:  # viewing directions agree after the same rotation
        cos = (R @ f.camera.forward) @ truth[f.name][:3, 2]
        assert np.degrees(np.arccos(min(cos, 1.0))) < 3.0
    assert report.undistorted == report.frames and "registered" in report.summary()
    assert np.load(store.root / "sparse_points.npz")["xyz"].shape[0] > 100


# -- assignment rules ---------------------------------------------------------------------------
def _frames(names, split="train"):
    cam = ring_cameras(1)[0]
    return [SourceFrame(n, None, cam, None, i, split=split) for i, n in enumerate(names)]


NAMES = [f"seq{s}/f{i}.png" for s in (1, 2, 3) for i in range(4)]


def _assigned(tmp_path=None, **rules):
    return {f.name: f for f in assign(_frames(NAMES), ImportOptions(**rules))[0]}


def test_default_layout_carves_contiguous_val_and_test_blocks_from_one_session():
    names = [f"images/{i:04d}.jpg" for i in range(40)]
    frames, notes = assign(_frames(names), ImportOptions())
    split = {f.name: f.split for f in frames}
    assert [split[n] for n in names] == ["train"] * 28 + ["val"] * 6 + ["test"] * 6
    assert notes == ["val 6 frames, test 6 frames carved from the 40 training frames "
                     "(contiguous blocks in name order; give --split rules to choose them "
                     "yourself)"]
    for s in ("train", "val", "test"):  # one session: roles alternate in name order
        roles = [f.role for f in sorted(frames, key=lambda f: f.name) if f.split == s]
        assert roles == ["database", "query"] * (len(roles) // 2), s


def test_default_layout_carves_whole_sessions_and_pairs_sessions_for_roles():
    """Three or more sessions: val (then test) take the last whole sessions in natural order;
    a split's largest session is its database and the other sessions its queries."""
    names = [f"seq{s}/f{i}.png" for s, n in ((1, 8), (2, 3), (9, 3), (10, 3)) for i in range(n)]
    rules = tuple(f"seq{s}=glob:seq{s}/*" for s in (1, 2, 9, 10))
    out = {f.name: f for f in assign(_frames(names), ImportOptions(session=rules))[0]}
    by = lambda s: {n for n in names if n.startswith(f"seq{s}/")}  # noqa: E731
    assert {n for n, f in out.items() if f.split == "val"} == by(10)  # seq10 after seq9
    assert {n for n, f in out.items() if f.split == "test"} == by(9)
    assert {n for n, f in out.items() if f.split == "train"} == by(1) | by(2)
    assert {n for n, f in out.items() if f.split == "train" and f.role == "database"} == by(1)
    assert {n for n, f in out.items() if f.split == "train" and f.role == "query"} == by(2)


def test_split_rules_replace_the_default_layout_and_a_format_split_is_kept():
    names = [f"images/{i:04d}.jpg" for i in range(40)]
    frames, notes = assign(_frames(names), ImportOptions(split=("train=glob:*",)))
    assert {f.split for f in frames} == {"train"} and notes == []
    given = _frames(names[:30]) + _frames(names[30:], split="test")  # e.g. Cambridge's test
    frames, _ = assign(given, ImportOptions())
    split = {f.name: f.split for f in frames}
    assert [split[n] for n in names] == ["train"] * 26 + ["val"] * 4 + ["test"] * 10


def test_layout_warnings_state_how_far_one_query_moves_recall():
    from ugna.data.importers.layout import layout_warnings

    per = {"train": {"queries": 3, "without_positive": 0},
           "val": {"queries": 12, "without_positive": 2},
           "test": {"queries": 40, "without_positive": 0}}
    assert layout_warnings(per) == ["split 'val' has 10 queries with a positive (fewer than 20): "
                                    "its Recall@1 moves 10.0 points per query"]
    none = layout_warnings({"val": {"queries": 2, "without_positive": 2}})
    assert len(none) == 2 and all("cannot be measured" in w for w in none)


def test_rules_every_with_offset_and_later_rules_override():
    out = _assigned(split=("test=every:4:1", "val=glob:seq3/*"))
    assert [n for n in NAMES if out[n].split == "test"] == ["seq1/f1.png", "seq2/f1.png"]
    assert {n for n in NAMES if out[n].split == "val"} == set(NAMES[8:])
    assert sum(out[n].split == "train" for n in NAMES) == 6


def test_rules_regex_session_and_roles():
    out = _assigned(session=("night=regex:f[23]\\.png$",), role=("query=every:3",))
    assert {n for n in NAMES if out[n].session == "night"} == {n for n in NAMES if n[-5] in "23"}
    assert all(f.session == "session0" for n, f in out.items() if n[-5] not in "23")
    assert [out[n].role for n in NAMES[:4]] == ["query", "query", "database", "query"]


def test_default_role_rule_alternates_within_each_split():
    out = _assigned(split=("test=glob:seq1/*",))
    test = [out[n].role for n in NAMES if out[n].split == "test"]
    train = [out[n].role for n in NAMES if out[n].split == "train"]
    assert test == ["database", "query"] * 2 and train == ["database", "query"] * 4


def test_rules_list_file_with_and_without_extension(tmp_path):
    listing = tmp_path / "val.txt"
    listing.write_text("# held out\nseq2/f0.png\n\nseq3/f1   # no need for the extension\n")
    out = _assigned(split=(f"val=list:{listing}",))
    assert {n for n in NAMES if out[n].split == "val"} == {"seq2/f0.png", "seq3/f1.png"}


@pytest.mark.parametrize("flag, rule, needle", [
    ("split", "test", "VALUE=SELECTOR"),
    ("split", "holdout=every:8", "split must be one of"),
    ("role", "query=every:0", "every:N"),
    ("split", "test=every:4:4", "0 <= K < N"),
    ("split", "test=regex:(", "bad regular expression"),
    ("split", "test=glob:seq9/*", "selects no frame"),
    ("role", "both=glob:*", "role must be one of"),
])
def test_bad_rules_are_clear_errors(flag, rule, needle):
    with pytest.raises(UgnaError, match=needle.replace("(", r"\(").replace("*", r"\*")):
        assign(_frames(NAMES), ImportOptions(**{flag: (rule,)}))


def test_list_rule_errors_name_the_file_and_line(tmp_path):
    with pytest.raises(DataError, match="nope.txt"):
        assign(_frames(NAMES), ImportOptions(split=(f"val=list:{tmp_path / 'nope.txt'}",)))
    listing = tmp_path / "l.txt"
    listing.write_text("seq1/f0.png\nseq7/f0.png\n")
    with pytest.raises(DataError, match=r"l\.txt:2: 'seq7/f0.png'"):
        assign(_frames(NAMES), ImportOptions(split=(f"val=list:{listing}",)))


# -- options and the command line ----------------------------------------------------------------
def test_cli_arguments_cover_every_option_with_help_and_defaults():
    parser = argparse.ArgumentParser()
    add_import_arguments(parser, positionals=True)
    help_text = " ".join(parser.format_help().split())
    for f in dataclasses.fields(ImportOptions):
        assert f"--{f.name.replace('_', '-')}" in help_text
    assert "(default: 1)" in help_text and "10% of the camera-centre" in help_text
    args = parser.parse_args(["llff", "a", "b", "--split", "test=every:8", "--split",
                              "val=glob:x*", "--pos-dist", "2", "--force"])
    opts = options_from_args(args)
    assert (args.format, args.src, args.dst) == ("llff", "a", "b")
    assert opts == ImportOptions(split=("test=every:8", "val=glob:x*"), pos_dist=2.0, force=True)
    assert options_from_args(parser.parse_args(["colmap", "a", "b"])) == ImportOptions()


def test_cli_arguments_leave_an_existing_seed_flag_alone():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seed", type=int, default=7)
    add_import_arguments(parser, positionals=False)
    assert options_from_args(parser.parse_args([])).seed == 7


def test_unknown_format_lists_known_ones(tmp_path):
    with pytest.raises(UgnaError, match="known: " + ", ".join(IMPORTERS)):
        import_dataset("blender", tmp_path, tmp_path / "dst")


def test_summary_reports_counts_and_thresholds(tmp_path):
    write_nerfstudio(tmp_path / "src", n=5)
    text = import_dataset("nerfstudio", tmp_path / "src", tmp_path / "dst").summary()
    assert "imported 5 frames (nerfstudio)" in text and "train: 3 database, 2 query" in text
    assert "pos_dist" in text and "session0 (5)" in text


def test_stale_partial_folder_of_a_dead_process_is_removed(tmp_path):
    write_nerfstudio(tmp_path / "src", n=2)
    dead_pid = int(open("/proc/sys/kernel/pid_max").read()) + 1 if os.path.exists(
        "/proc/sys/kernel/pid_max") else 2 ** 22 + 1
    stale = tmp_path / f"dst.partial-{dead_pid}"
    stale.mkdir()
    (stale / "junk").write_text("x")
    import_dataset("nerfstudio", tmp_path / "src", tmp_path / "dst")
    assert not stale.exists() and len(FrameStore.open(tmp_path / "dst")) == 2


def test_nerfstudio_intrinsics_follow_the_actual_image_size_and_scene_option(tmp_path):
    write_nerfstudio(tmp_path / "src", n=2, w=64, h=48, fl_x=60.0, fl_y=60.0, cx=32.0, cy=24.0)
    import_dataset("nerfstudio", tmp_path / "src", tmp_path / "dst", ImportOptions(scene="lab"))
    f = FrameStore.open(tmp_path / "dst").frames()[0]
    assert (f.camera.width, f.camera.height, f.scene) == (32, 24, "lab")  # images are 32x24
    stated = Camera(f.camera.c2w, intrinsics_matrix(60.0, 60.0, 31.5, 23.5), 64, 48)
    expected = stated.scaled(32, 24)
    np.testing.assert_allclose(f.camera.K, expected.K)
