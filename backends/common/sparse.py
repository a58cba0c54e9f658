"""Sparse reconstruction with pycolmap from known poses: SIFT, matching, triangulation.

No pose is re-estimated: the reconstruction is built from the frames' own poses and
intrinsics (PINHOLE) and only points are triangulated (``refine_intrinsics=False``).
"""
from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backends.common.views import View, pose_neighbours
from ugna.data.store import POINTS_FILE
from ugna.errors import UgnaError

MODEL_DIR = "sparse"
"""Sub-directory (of the renderer directory) holding the COLMAP sparse model."""


@dataclass
class SparseModel:
    """Triangulated points of the training views."""

    xyz: np.ndarray  # [N, 3] float64 world coordinates
    rgb: np.ndarray  # [N, 3] uint8
    error: np.ndarray  # [N] float64 mean reprojection error, pixels
    track: np.ndarray  # [N] int64 number of observing images

    @classmethod
    def from_reconstruction(cls, rec) -> "SparseModel":
        pts = list(rec.points3D.values())
        if not pts:
            return cls(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0), np.zeros(0, int))
        return cls(np.array([p.xyz for p in pts], dtype=np.float64),
                   np.array([p.color for p in pts], dtype=np.uint8),
                   np.array([p.error for p in pts], dtype=np.float64),
                   np.array([p.track.length() for p in pts], dtype=np.int64))


def concat_sparse(models: list[SparseModel]) -> SparseModel:
    return SparseModel(*(np.concatenate([getattr(m, k) for m in models])
                         for k in ("xyz", "rgb", "error", "track")))


def _quiet_pycolmap():
    import pycolmap

    pycolmap.logging.minloglevel = 2
    return pycolmap


def write_images(views: list[View], image_dir: Path) -> list[str]:
    """The views as PNG files named by index; returns the names."""
    from PIL import Image

    image_dir.mkdir(parents=True, exist_ok=True)
    names = [f"{i:05d}.png" for i in range(len(views))]
    for name, v in zip(names, views):
        Image.fromarray(v.rgb).save(image_dir / name, compress_level=1)
    return names


def _params(view: View) -> list[float]:
    c = view.camera
    return [c.fx, c.fy, c.cx, c.cy]


def extract(views: list[View], names: list[str], db: Path, image_dir: Path, max_features: int):
    """SIFT into `db`: one PINHOLE camera if all views share intrinsics, else one per image."""
    pycolmap = _quiet_pycolmap()
    shared = len({(v.camera.width, v.camera.height, *_params(v)) for v in views}) == 1
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    reader.camera_params = ",".join(f"{p:.10g}" for p in _params(views[0]))
    opts = pycolmap.FeatureExtractionOptions()
    opts.sift.max_num_features = int(max_features)
    opts.num_threads = 1  # image ids follow `names` (threads assign them in completion order)
    mode = pycolmap.CameraMode.SINGLE if shared else pycolmap.CameraMode.PER_IMAGE
    pycolmap.extract_features(db, image_dir, image_names=names, camera_mode=mode,
                              reader_options=reader, extraction_options=opts,
                              device=pycolmap.Device.cpu)


def _verification(seed: int):
    """Two-view geometry options with a fixed RANSAC seed (deterministic matching)."""
    pycolmap = _quiet_pycolmap()
    opts = pycolmap.TwoViewGeometryOptions()
    opts.ransac.random_seed = seed
    return opts


def match(views: list[View], names: list[str], db: Path, exhaustive_max: int, neighbours: int,
          seed: int = 0):
    """Exhaustive matching for small sets, else the known-pose neighbour pairs."""
    pycolmap = _quiet_pycolmap()
    if len(views) <= exhaustive_max:
        pycolmap.match_exhaustive(db, matching_options=_matching(pycolmap),
                                  verification_options=_verification(seed),
                                  device=pycolmap.Device.cpu)
        return
    pairs = pose_neighbours([v.camera for v in views], neighbours)
    pair_file = db.parent / "pairs.txt"
    pair_file.write_text("".join(f"{names[i]} {names[j]}\n" for i, j in pairs))
    pycolmap.match_image_pairs(db, pairing_options=pycolmap.ImportedPairingOptions(
        match_list_path=str(pair_file)), matching_options=_matching(pycolmap),
        verification_options=_verification(seed), device=pycolmap.Device.cpu)


def _matching(pycolmap):
    """One matching thread: with several, which pair a thread's RANSAC generator verifies
    depends on scheduling, and a refit could differ (seen once in the conformance suite)."""
    opts = pycolmap.FeatureMatchingOptions()
    opts.num_threads = 1
    return opts


def known_pose_reconstruction(views: list[View], names: list[str], db: Path):
    """A pycolmap Reconstruction with the database's camera/image ids and the known poses."""
    pycolmap = _quiet_pycolmap()
    by_name = {n: v for n, v in zip(names, views)}
    rec = pycolmap.Reconstruction()
    database = pycolmap.Database.open(db)
    try:
        images = database.read_all_images()
        cameras = {c.camera_id: c for c in database.read_all_cameras()}
        for im in images:  # per-image cameras get their own view's intrinsics
            cam = cameras[im.camera_id]
            cam.params = _params(by_name[im.name])
            database.update_camera(cam)
    finally:
        database.close()
    for cam in cameras.values():
        rec.add_camera_with_trivial_rig(cam)
    for im in images:
        R, t = by_name[im.name].camera.to_colmap()
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(R), t)
        rec.add_image_with_trivial_frame(
            pycolmap.Image(name=im.name, camera_id=im.camera_id, image_id=im.image_id), pose)
    return rec


def reconstruct_sparse(views: list[View], out_dir: Path, max_features: int,
                       exhaustive_max: int, neighbours: int, scratch: Path,
                       seed: int = 0) -> SparseModel:
    """Run the whole sparse stage; writes the COLMAP model (binary) into `out_dir`.

    RANSAC and triangulation are seeded (`seed`) so that the same input gives the same model.
    """
    pycolmap = _quiet_pycolmap()
    pycolmap.set_random_seed(seed)
    if len(views) < 2:
        raise UgnaError(f"sparse reconstruction needs at least 2 training frames, got {len(views)}")
    shutil.rmtree(scratch, ignore_errors=True)
    image_dir, db = scratch / "images", scratch / "database.db"
    names = write_images(views, image_dir)
    extract(views, names, db, image_dir, max_features)
    match(views, names, db, exhaustive_max, neighbours, seed)
    rec = known_pose_reconstruction(views, names, db)
    shutil.rmtree(out_dir, ignore_errors=True)
    out_dir.mkdir(parents=True)
    options = pycolmap.IncrementalPipelineOptions()
    options.random_seed = seed
    rec = pycolmap.triangulate_points(rec, db, image_dir, out_dir, options=options,
                                      refine_intrinsics=False)
    rec.write(out_dir)
    model = SparseModel.from_reconstruction(rec)
    if len(model.xyz) < 8:
        raise UgnaError(f"pycolmap triangulated only {len(model.xyz)} points from {len(views)} "
                        "frames: too little texture or overlap for the mesh/points backends")
    return model


def sparse_from_frames(cameras, images, settings, model_dir: Path, seed: int) -> SparseModel:
    """`reconstruct_sparse` of posed training images (`cameras`, `images` [H, W, 3] uint8)
    with a backend's `backends.common.sfm.SparseSettings`: the images downscaled to
    ``sparse_max_size``, pycolmap's scratch folder beside `model_dir`, removed afterwards."""
    from backends.common.views import resize_view

    views = [resize_view(cam, im, settings.sparse_max_size) for cam, im in zip(cameras, images)]
    scratch = model_dir.parent / f".colmap-{model_dir.name}"
    try:
        return reconstruct_sparse(views, model_dir, settings.max_features,
                                  settings.exhaustive_max, settings.match_neighbours,
                                  scratch=scratch, seed=seed)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def read_sparse(model_dir: Path) -> SparseModel:
    """Read a sparse model written by `reconstruct_sparse`."""
    pycolmap = _quiet_pycolmap()
    return SparseModel.from_reconstruction(pycolmap.Reconstruction(model_dir))


def load_points(store_root) -> np.ndarray | None:
    """The store's sparse points ``xyz`` [N, 3] (world), or None if it has none."""
    from pathlib import Path

    path = Path(store_root) / POINTS_FILE
    if not path.is_file():
        return None
    with np.load(path) as data:
        xyz = np.asarray(data["xyz"], np.float64) if "xyz" in data else None
    return xyz if xyz is not None and xyz.ndim == 2 and xyz.shape[1] == 3 else None
