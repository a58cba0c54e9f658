"""Binary PLY for the fused geometry: float32 xyz + uint8 rgb vertices, int32 triangles.

Written and read bit-exactly with numpy (what is rendered after `load` equals what was fitted);
the files open in MeshLab, open3d and trimesh.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ugna.data.imageio import atomic_write_bytes
from ugna.errors import DataError

_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                    ("red", "u1"), ("green", "u1"), ("blue", "u1")])
_FACE = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
_VERTEX_HEADER = ("property float x\nproperty float y\nproperty float z\n"
                  "property uchar red\nproperty uchar green\nproperty uchar blue\n")


def _vertex_block(xyz: np.ndarray, rgb: np.ndarray) -> bytes:
    v = np.empty(len(xyz), _VERTEX)
    for k, name in enumerate("xyz"):
        v[name] = xyz[:, k]
    for k, name in enumerate(("red", "green", "blue")):
        v[name] = rgb[:, k]
    return v.tobytes()


def write_mesh_ply(path: Path, vertices: np.ndarray, faces: np.ndarray, rgb: np.ndarray) -> None:
    """vertices [V, 3] float32, faces [F, 3] int32, rgb [V, 3] uint8 -> binary PLY."""
    f = np.empty(len(faces), _FACE)
    f["n"], f["i"] = 3, faces
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(vertices)}\n"
              f"{_VERTEX_HEADER}element face {len(faces)}\n"
              "property list uchar int vertex_indices\nend_header\n")
    atomic_write_bytes(path, header.encode() + _vertex_block(vertices, rgb) + f.tobytes())


def write_points_ply(path: Path, points: np.ndarray, rgb: np.ndarray) -> None:
    """points [P, 3] float32, rgb [P, 3] uint8 -> binary PLY."""
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\n"
              f"{_VERTEX_HEADER}end_header\n")
    atomic_write_bytes(path, header.encode() + _vertex_block(points, rgb))


def split_ply(path: Path, what: str = "PLY file") -> tuple[str, bytes]:
    """(header text, body bytes) of a PLY file; one `DataError` naming it if it is missing or
    not a PLY."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise DataError(path, f"{what} is missing") from None
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise DataError(path, "not a PLY file")
    return data[:end].decode("ascii", errors="replace"), data[end + len(b"end_header\n"):]


def _read(path: Path) -> tuple[dict[str, int], bytes]:
    """(element counts, binary body) of a PLY written by this module."""
    header, body = split_ply(path)
    if "format binary_little_endian 1.0" not in header or _VERTEX_HEADER not in header:
        raise DataError(path, "unexpected PLY layout (expected this backend's binary format)")
    counts = {ln.split()[1]: int(ln.split()[2]) for ln in header.splitlines()
              if ln.startswith("element ")}
    return counts, body


def _split_vertices(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    xyz = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float32)
    rgb = np.stack([v["red"], v["green"], v["blue"]], 1).astype(np.uint8)
    return xyz, rgb


def read_mesh_ply(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices [V, 3] float32, faces [F, 3] int32, rgb [V, 3] uint8)."""
    counts, body = _read(path)
    nv, nf = counts.get("vertex", 0), counts.get("face", 0)
    if len(body) != nv * _VERTEX.itemsize + nf * _FACE.itemsize:
        raise DataError(path, "PLY file is truncated or has extra data")
    v = np.frombuffer(body, _VERTEX, nv)
    f = np.frombuffer(body, _FACE, nf, offset=nv * _VERTEX.itemsize)
    xyz, rgb = _split_vertices(v)
    return xyz, f["i"].astype(np.int32), rgb


def read_points_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(points [P, 3] float32, rgb [P, 3] uint8)."""
    counts, body = _read(path)
    n = counts.get("vertex", 0)
    if len(body) != n * _VERTEX.itemsize:
        raise DataError(path, "PLY file is truncated or has extra data")
    return _split_vertices(np.frombuffer(body, _VERTEX, n))
