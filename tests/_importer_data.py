"""Small datasets in each import format, written by the tests (never into /work/shared)."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from PIL import Image

from ugna.cameras import Camera, intrinsics_matrix, look_at

SHARED_DATA = Path(os.environ.get("UGNA_SHARED_DATA",
                                  Path(__file__).resolve().parents[1].parent / "shared" / "data"))
W, H = 32, 24  # image size of the written fixtures


def write_image(path: Path, seed: int, size=(W, H)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    rgb = np.random.default_rng(seed).integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
    Image.fromarray(rgb).save(path)
    return path


def ring_cameras(n: int, radius: float = 4.0, K=None, size=(W, H)) -> list[Camera]:
    """`n` cameras on a circle at height 1, all looking at the origin (OpenCV axes, z up world)."""
    K = intrinsics_matrix(30.0, 30.0, 15.5, 11.5) if K is None else K
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        eye = [radius * np.cos(a), radius * np.sin(a), 1.0 + 0.1 * i]
        cams.append(Camera(look_at(eye, [0.0, 0.0, 0.0]), K, *size))
    return cams


# -- nerfstudio -------------------------------------------------------------------------------
def nerfstudio_frame(file_path: str, cam: Camera) -> dict:
    return {"file_path": file_path, "transform_matrix": cam.to_nerfstudio().tolist()}


def write_nerfstudio(root: Path, n: int = 4, ext: str = ".png", **intrinsics) -> tuple[Path, dict]:
    """A transforms.json with `n` frames ``images/f{i}<ext>``; returns (json path, document)."""
    cams = ring_cameras(n)
    frames = []
    for i, cam in enumerate(cams):
        write_image(root / "images" / f"f{i:02d}{ext}", i)
        frames.append(nerfstudio_frame(f"images/f{i:02d}{ext}", cam))
    doc = {"fl_x": 30.0, "fl_y": 30.0, "cx": 16.0, "cy": 12.0, "w": W, "h": H, **intrinsics,
           "frames": frames}
    return save_json(root / "transforms.json", doc), doc


def save_json(path: Path, doc) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1))
    return path


# -- llff ---------------------------------------------------------------------------------------
def write_llff(root: Path, n_poses: int = 3, n_images: int | None = None, folder="images_4",
               full=(W * 4, H * 4), focal: float = 120.0) -> np.ndarray:
    """poses_bounds.npy for `n_poses` ring cameras + `n_images` images at 1/4 of `full` size."""
    rows = []
    for cam in ring_cameras(n_poses):
        block = cam.to_llff()
        block[:, 4] = [full[1], full[0], focal]
        rows.append(np.concatenate([block.reshape(-1), [0.5, 20.0]]))
    for i in range(n_poses if n_images is None else n_images):
        write_image(root / folder / f"img{i:03d}.png", i)
    rows = np.array(rows)
    np.save(root / "poses_bounds.npy", rows)
    return rows


# -- cambridge ----------------------------------------------------------------------------------
CAMBRIDGE_HEADER = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"


def cambridge_line(name: str, cam: Camera) -> str:
    return name + " " + " ".join(f"{v:.10f}" for v in cam.to_cambridge())


def write_cambridge(root: Path, nvm: bool = True, focal: float = 28.0) -> dict[str, Camera]:
    """seq1 (train, 4 frames) + seq2 (test, 2 frames), with a reconstruction.nvm naming .jpg."""
    cams = ring_cameras(6)
    names = [f"seq1/frame{i:05d}.png" for i in range(1, 5)] + ["seq2/frame00001.png",
                                                                  "seq2/frame00002.png"]
    for i, name in enumerate(names):
        write_image(root / name, i)
    (root / "dataset_train.txt").write_text(
        CAMBRIDGE_HEADER + "\n".join(cambridge_line(n, c) for n, c in zip(names[:4], cams)) + "\n")
    (root / "dataset_test.txt").write_text(
        CAMBRIDGE_HEADER + "\n".join(cambridge_line(n, c) for n, c in zip(names[4:], cams[4:])))
    if nvm:
        lines = [f"{n[:-4]}.jpg {focal + i} 1 0 0 0 0 0 0 0.01 0" for i, n in enumerate(names)]
        (root / "reconstruction.nvm").write_text("NVM_V3\n\n" + f"{len(names)}\n" +
                                                 "\n".join(lines) + "\n\n0\n")
    return dict(zip(names, cams))


# -- colmap -------------------------------------------------------------------------------------
def colmap_reconstruction(cams: list[Camera], model: str = "PINHOLE", params=None,
                          names: list[str] | None = None):
    """A pycolmap Reconstruction with one camera and the given poses, plus 5 coloured points."""
    import pycolmap

    c = cams[0]
    if params is None:  # COLMAP's principal point puts the first pixel centre at 0.5
        params = [c.fx, c.fy, c.cx + 0.5, c.cy + 0.5]
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model=model, width=c.width, height=c.height,
                                                    params=list(params), camera_id=1))
    for i, cam in enumerate(cams, 1):
        R, t = cam.to_colmap()
        name = names[i - 1] if names else f"im{i:02d}.png"
        rec.add_image_with_trivial_frame(pycolmap.Image(name=name, camera_id=1, image_id=i),
                                         pycolmap.Rigid3d(pycolmap.Rotation3d(R), t))
    for k in range(5):
        rec.add_point3D(np.array([0.1 * k, -0.2 * k, 0.3]), pycolmap.Track(),
                        np.array([10 * k, 20, 250 - k], dtype=np.uint8))
    return rec


def write_colmap(root: Path, rec, binary: bool = False, model_dir: str = "sparse/0") -> Path:
    """A COLMAP project: ``images/`` (one image per model image) + the model as text or binary."""
    out = root / model_dir
    out.mkdir(parents=True, exist_ok=True)
    rec.write_binary(out) if binary else rec.write_text(out)
    for i, image in enumerate(rec.images.values()):
        cam = rec.cameras[image.camera_id]
        write_image(root / "images" / image.name, i, (cam.width, cam.height))
    return out
