"""Bad input: each case fails with the file (and line or frame) named, and leaves nothing behind."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
from _importer_data import (cambridge_line, colmap_reconstruction, ring_cameras,
                            save_json, write_cambridge, write_colmap, write_image, write_llff,
                            write_nerfstudio)

from ugna.data.importers import ImportOptions, import_dataset
from ugna.data.store import FrameStore
from ugna.errors import DataError, UgnaError

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run


@pytest.fixture
def dst(tmp_path):
    return tmp_path / "out" / "store"


def fails(fmt, src, dst, *needles, options=None, exc=DataError):
    """Import must raise `exc` whose message holds every needle; nothing may be left at DST."""
    with pytest.raises(exc) as info:
        import_dataset(fmt, src, dst, options)
    message = str(info.value)
    for needle in needles:
        assert str(needle) in message, message
    assert not dst.exists()
    if dst.parent.exists():
        assert not [p.name for p in dst.parent.iterdir()], "staging left behind"
    return message


def edit_frame(json_path, index, **changes):
    doc = json.loads(json_path.read_text())
    doc["frames"][index].update(changes)
    save_json(json_path, doc)


# -- images -------------------------------------------------------------------------------------
def test_missing_image_names_the_image_and_frame(tmp_path, dst):
    src, _ = write_nerfstudio(tmp_path / "src", n=4)
    (tmp_path / "src" / "images" / "f02.png").unlink()
    fails("nerfstudio", src, dst, "f02.png", "image file is missing", "frames[2]")


def test_missing_image_without_extension_lists_the_tried_ones(tmp_path, dst):
    src, _ = write_nerfstudio(tmp_path / "src", n=2)
    edit_frame(src, 1, file_path="images/nothere")
    fails("nerfstudio", src, dst, "transforms.json", "frames[1]", "'images/nothere'", ".jpg")


def test_unreadable_image_a_folder_in_its_place(tmp_path, dst):
    # tests run as root, so chmod 000 would not deny reading: a directory is truly unreadable
    write_cambridge(tmp_path / "scene")
    img = tmp_path / "scene" / "seq1" / "frame00002.png"
    img.unlink()
    img.mkdir()
    fails("cambridge", tmp_path / "scene", dst, str(img), "unreadable", "dataset_train.txt:5")


@pytest.mark.skipif(os.geteuid() == 0, reason="running as root: file permissions do not deny reads")
def test_unreadable_image_without_permission(tmp_path, dst):
    src, _ = write_nerfstudio(tmp_path / "src", n=2)
    (tmp_path / "src" / "images" / "f01.png").chmod(0)
    fails("nerfstudio", src, dst, "f01.png", "unreadable")


def test_garbage_image_bytes(tmp_path, dst):
    src, _ = write_nerfstudio(tmp_path / "src", n=3)
    (tmp_path / "src" / "images" / "f01.png").write_bytes(b"definitely not a png")
    fails("nerfstudio", src, dst, "f01.png", "cannot be decoded", "frames[1]")


def test_truncated_image_found_while_writing_removes_the_staged_store(tmp_path, dst):
    src, _ = write_nerfstudio(tmp_path / "src", n=20)  # > one write batch is committed first
    last = tmp_path / "src" / "images" / "f19.png"
    last.write_bytes(last.read_bytes()[:60])  # header intact, pixel data cut
    fails("nerfstudio", src, dst, "f19.png", "cannot be decoded")


def test_image_size_with_another_aspect_ratio(tmp_path, dst):
    src, _ = write_nerfstudio(tmp_path / "src", n=2)
    write_image(tmp_path / "src" / "images" / "f01.png", 1, size=(20, 20))
    fails("nerfstudio", src, dst, "f01.png", "20x20", "32x24", "frames[1]")


# -- poses and intrinsics -----------------------------------------------------------------------
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_pose_in_transforms(tmp_path, dst, value):
    src, _ = write_nerfstudio(tmp_path / "src", n=3)
    m = ring_cameras(1)[0].to_nerfstudio()
    m[0, 3] = value
    edit_frame(src, 1, transform_matrix=m.tolist())
    fails("nerfstudio", src, dst, "transforms.json", "frames[1]", "NaN or inf")


def test_non_finite_pose_in_llff(tmp_path, dst):
    rows = write_llff(tmp_path / "src", 3)
    rows[2, 3] = np.nan
    np.save(tmp_path / "src" / "poses_bounds.npy", rows)
    fails("llff", tmp_path / "src", dst, "poses_bounds.npy", "row 2, img002.png", "NaN or inf")


def test_non_orthonormal_rotation_in_transforms(tmp_path, dst):
    src, _ = write_nerfstudio(tmp_path / "src", n=2)
    m = ring_cameras(1)[0].to_nerfstudio()
    m[:3, 0] *= 1.05  # the x axis is no longer a unit vector
    edit_frame(src, 0, transform_matrix=m.tolist())
    fails("nerfstudio", src, dst, "transforms.json", "frames[0]", "not orthonormal")


def test_reflection_in_llff(tmp_path, dst):
    rows = write_llff(tmp_path / "src", 3)
    rows[0, 0:3] *= -1  # negate the rotation's x row: det -1
    np.save(tmp_path / "src" / "poses_bounds.npy", rows)
    fails("llff", tmp_path / "src", dst, "poses_bounds.npy", "row 0", "determinant -1")


@pytest.mark.parametrize("focal", [0.0, -30.0])
def test_zero_or_negative_focal_in_transforms(tmp_path, dst, focal):
    src, _ = write_nerfstudio(tmp_path / "src", n=2, fl_y=30.0)
    edit_frame(src, 1, fl_x=focal)
    fails("nerfstudio", src, dst, "transforms.json", "frames[1]", "focal length must be positive")


def test_negative_focal_in_llff(tmp_path, dst):
    write_llff(tmp_path / "src", 3, focal=-5.0)
    fails("llff", tmp_path / "src", dst, "poses_bounds.npy", "row 0",
          "focal length must be positive")


def test_zero_focal_in_colmap_cameras(tmp_path, dst):
    rec = colmap_reconstruction(ring_cameras(2), params=[0.0, 30.0, 16.0, 12.0])
    write_colmap(tmp_path / "proj", rec)
    fails("colmap", tmp_path / "proj", dst, "cameras.txt", "camera 1", "positive focal")


def test_zero_focal_option(tmp_path, dst):
    write_cambridge(tmp_path / "scene")
    with pytest.raises(UgnaError, match="--focal must be a positive number"):
        import_dataset("cambridge", tmp_path / "scene", dst, ImportOptions(focal=0.0))
    assert not dst.parent.exists()


def test_nan_translation_in_colmap_images_bin(tmp_path, dst):
    import pycolmap

    rec = colmap_reconstruction(ring_cameras(2))
    image = rec.images[2]
    pose = image.cam_from_world()
    rec.frames[image.frame_id].rig_from_world = pycolmap.Rigid3d(pose.rotation,
                                                                 np.array([np.nan, 0.0, 0.0]))
    write_colmap(tmp_path / "proj", rec, binary=True)
    fails("colmap", tmp_path / "proj", dst, "images.bin", "im02.png", "NaN or inf")


def test_unsupported_camera_models(tmp_path, dst):
    src, _ = write_nerfstudio(tmp_path / "src", n=2, camera_model="OPENCV_FISHEYE")
    fails("nerfstudio", src, dst, "transforms.json", "frames[0]", "OPENCV_FISHEYE", "not supported")
    rec = colmap_reconstruction(ring_cameras(2), "OPENCV_FISHEYE", [30, 30, 16, 12, 0.1, 0, 0, 0])
    write_colmap(tmp_path / "proj", rec)
    fails("colmap", tmp_path / "proj", dst, "cameras.txt", "OPENCV_FISHEYE", "not supported")


# -- counts, names, paths -----------------------------------------------------------------------
def test_llff_pose_and_image_counts_differ(tmp_path, dst):
    write_llff(tmp_path / "src", n_poses=3, n_images=4)
    fails("llff", tmp_path / "src", dst, "poses_bounds.npy", "3 poses", "images_4 has 4")
    fails("llff", tmp_path / "src", dst, "3 poses but 4 images",
          options=ImportOptions(images="images_4"))


def test_duplicate_names_across_cambridge_files(tmp_path, dst):
    cams = write_cambridge(tmp_path / "scene")
    name = "seq1/frame00001.png"
    with open(tmp_path / "scene" / "dataset_test.txt", "a") as f:
        f.write("\n" + cambridge_line(name, cams[name]) + "\n")
    fails("cambridge", tmp_path / "scene", dst, "duplicate image name", name,
          "dataset_test.txt:6", "dataset_train.txt:4")


def test_duplicate_names_after_normalisation_in_transforms(tmp_path, dst):
    src, doc = write_nerfstudio(tmp_path / "src", n=3)
    edit_frame(src, 2, file_path="./images/../images/f00.png")
    fails("nerfstudio", src, dst, "duplicate image name", "frames[2]", "frames[0]")


@pytest.mark.parametrize("path", ["../outside.png", "images/../../outside.png"])
def test_relative_path_escaping_the_root(tmp_path, dst, path):
    write_image(tmp_path / "outside.png", 0)
    src, _ = write_nerfstudio(tmp_path / "src", n=2)
    edit_frame(src, 1, file_path=path)
    fails("nerfstudio", src, dst, "transforms.json", "frames[1]", "escapes the dataset root")


def test_absolute_path_in_transforms(tmp_path, dst):
    outside = write_image(tmp_path / "outside.png", 0)
    src, _ = write_nerfstudio(tmp_path / "src", n=2)
    edit_frame(src, 0, file_path=str(outside))
    fails("nerfstudio", src, dst, "transforms.json", "frames[0]", "absolute")


def test_symlink_resolving_outside_the_root(tmp_path, dst):
    outside = write_image(tmp_path / "elsewhere" / "x.png", 0)
    src, _ = write_nerfstudio(tmp_path / "src", n=2)
    (tmp_path / "src" / "images" / "link.png").symlink_to(outside)
    edit_frame(src, 1, file_path="images/link.png")
    fails("nerfstudio", src, dst, "frames[1]", "resolves outside the dataset root")


def test_symlink_in_an_image_folder(tmp_path, dst):
    outside = write_image(tmp_path / "elsewhere" / "x.png", 0)
    write_llff(tmp_path / "src", 3, n_images=2)
    (tmp_path / "src" / "images_4" / "img002.png").symlink_to(outside)
    fails("llff", tmp_path / "src", dst, "poses_bounds.npy", "row 2", "resolves outside")


# -- empty datasets -----------------------------------------------------------------------------
def test_empty_transforms(tmp_path, dst):
    save_json(tmp_path / "src" / "transforms.json", {"fl_x": 30, "frames": []})
    fails("nerfstudio", tmp_path / "src", dst, "transforms.json", "no frames")


def test_empty_cambridge_files(tmp_path, dst):
    (tmp_path / "scene").mkdir()
    (tmp_path / "scene" / "dataset_train.txt").write_text("a\nb\nc\n")
    fails("cambridge", tmp_path / "scene", dst, "scene", "no frames",
          options=ImportOptions(focal=1.0))


def test_empty_image_folder(tmp_path, dst):
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "notes.txt").write_text("no images here")
    fails("images", tmp_path / "photos", dst, "photos", "no images")


def test_no_cambridge_files(tmp_path, dst):
    (tmp_path / "scene").mkdir()
    fails("cambridge", tmp_path / "scene", dst, "dataset_train.txt or dataset_test.txt")


# -- destination ---------------------------------------------------------------------------------
def test_destination_already_exists(tmp_path, dst):
    src, _ = write_nerfstudio(tmp_path / "src", n=2)
    dst.mkdir(parents=True)
    (dst / "keep.txt").write_text("mine")
    with pytest.raises(DataError, match="already exists; pass --force"):
        import_dataset("nerfstudio", src, dst)
    with pytest.raises(DataError, match="not a frame store"):
        import_dataset("nerfstudio", src, dst, ImportOptions(force=True))
    assert (dst / "keep.txt").read_text() == "mine"
    assert sorted(p.name for p in dst.parent.iterdir()) == ["store"]


def test_force_keeps_the_old_store_when_the_new_import_fails(tmp_path, dst):
    src, _ = write_nerfstudio(tmp_path / "src", n=3)
    import_dataset("nerfstudio", src, dst)
    (tmp_path / "src" / "images" / "f02.png").write_bytes(b"broken")
    with pytest.raises(DataError, match="f02.png"):
        import_dataset("nerfstudio", src, dst, ImportOptions(force=True))
    assert len(FrameStore.open(dst)) == 3
    assert sorted(p.name for p in dst.parent.iterdir()) == ["store"]


def test_destination_inside_the_source(tmp_path):
    src, _ = write_nerfstudio(tmp_path / "src", n=2)
    with pytest.raises(DataError, match="outside the source"):
        import_dataset("nerfstudio", src, tmp_path / "src" / "store")


# -- unparsable files ---------------------------------------------------------------------------
def test_cambridge_line_with_wrong_field_count(tmp_path, dst):
    write_cambridge(tmp_path / "scene")
    path = tmp_path / "scene" / "dataset_train.txt"
    lines = path.read_text().splitlines()
    lines[5] = lines[5].rsplit(" ", 2)[0]
    path.write_text("\n".join(lines))
    fails("cambridge", tmp_path / "scene", dst, "dataset_train.txt:6", "expected 8 fields", "got 6")


def test_cambridge_line_with_a_non_number(tmp_path, dst):
    write_cambridge(tmp_path / "scene")
    path = tmp_path / "scene" / "dataset_test.txt"
    lines = path.read_text().splitlines()
    lines[3] = lines[3].replace(" ", " x", 1)
    path.write_text("\n".join(lines))
    fails("cambridge", tmp_path / "scene", dst, "dataset_test.txt:4", "expected numbers")


def test_cambridge_without_intrinsics_asks_for_focal(tmp_path, dst):
    write_cambridge(tmp_path / "scene", nvm=False)
    fails("cambridge", tmp_path / "scene", dst, "dataset_train.txt:4", "pass --focal")


def test_cambridge_image_missing_from_nvm(tmp_path, dst):
    write_cambridge(tmp_path / "scene")
    nvm = tmp_path / "scene" / "reconstruction.nvm"
    lines = nvm.read_text().splitlines()
    lines[2] = "5"
    del lines[5]  # seq1/frame00003
    nvm.write_text("\n".join(lines))
    fails("cambridge", tmp_path / "scene", dst, "dataset_train.txt:6", "seq1/frame00003.png",
          "reconstruction.nvm", "--focal")


def test_cambridge_bad_nvm_line(tmp_path, dst):
    write_cambridge(tmp_path / "scene")
    nvm = tmp_path / "scene" / "reconstruction.nvm"
    nvm.write_text(nvm.read_text().replace("seq1/frame00002.jpg 29.0", "seq1/frame00002.jpg abc"))
    fails("cambridge", tmp_path / "scene", dst, "reconstruction.nvm:5", "not a number")


def test_transforms_not_valid_json(tmp_path, dst):
    src, _ = write_nerfstudio(tmp_path / "src", n=2)
    src.write_text(src.read_text().replace('"frames"', "frames", 1))
    fails("nerfstudio", src, dst, "transforms.json:", "not valid JSON")


def test_transform_matrix_missing(tmp_path, dst):
    src, doc = write_nerfstudio(tmp_path / "src", n=2)
    doc["frames"][1] = {"file_path": "images/f01.png"}
    save_json(src, doc)
    fails("nerfstudio", src, dst, "frames[1]", "transform_matrix")


def test_unreadable_colmap_model(tmp_path, dst):
    model = write_colmap(tmp_path / "proj", colmap_reconstruction(ring_cameras(2)))
    (model / "cameras.txt").write_text("1 PINHOLE not-a-number\n")
    fails("colmap", tmp_path / "proj", dst, "sparse/0", "cannot read the COLMAP model")


def test_llff_file_with_wrong_shape(tmp_path, dst):
    write_llff(tmp_path / "src", 3)
    np.save(tmp_path / "src" / "poses_bounds.npy", np.zeros((3, 15)))
    fails("llff", tmp_path / "src", dst, "poses_bounds.npy", "N x 17", "(3, 15)")


def test_missing_source(tmp_path, dst):
    fails("llff", tmp_path / "nowhere", dst, "nowhere", "does not exist")
