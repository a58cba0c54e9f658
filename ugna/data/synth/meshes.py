"""Flat-shaded mesh building for the embedded world (quads, boxes, prisms, blobs).

`MeshBuilder` accumulates triangles with per-face normals (vertices are never shared between
faces, so smooth and flat shading agree), optional texture coordinates and vertex colours.
Colours are given in sRGB and stored *linear* (glTF's ``COLOR_0`` is linear; pyrender multiplies
it into the lit colour before its final gamma). Winding is fixed from the requested normal, so
back-face culling never hides a face that should be seen.
"""
from __future__ import annotations

import numpy as np

UP = np.array([0.0, 0.0, 1.0])


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def yaw_pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """4x4 rigid transform: rotation `yaw` (radians, about +z) then translation."""
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = (x, y, z)
    return m


class MeshBuilder:
    """Triangles with normals, uv (textured meshes) or colours (vertex-coloured meshes).

    Faces are added in vectorised groups (`quads`, `triangles`); the single-face helpers wrap them.
    """

    def __init__(self, textured: bool):
        self.textured = textured
        self.pos: list[np.ndarray] = []  # per group [N*k, 3]
        self.nrm: list[np.ndarray] = []
        self.uv: list[np.ndarray] = []
        self.col: list[np.ndarray] = []
        self.tris: list[np.ndarray] = []
        self._n = 0

    def _add(self, pts: np.ndarray, normals: np.ndarray, tris: np.ndarray, uv=None, color=None) -> None:
        """pts [N, k, 3] (k corners per face), normals [N, 3], tris [t, 3] per face."""
        n, k = pts.shape[:2]
        self.pos.append(pts.reshape(-1, 3))
        self.nrm.append(np.repeat(normals, k, axis=0))
        if self.textured:
            self.uv.append(np.asarray(uv, dtype=np.float64).reshape(-1, 2))
        else:
            self.col.append(np.tile(srgb_to_linear(color), (n * k, 1)))
        self.tris.append((tris[None] + k * np.arange(n)[:, None, None]).reshape(-1, 3) + self._n)
        self._n += n * k

    def quads(self, corners, normals, uv=None, color=None) -> None:
        """Planar quads: corners [N, 4, 3] in order around each, facing normals [N, 3]."""
        p = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 3)
        n = np.broadcast_to(np.asarray(normals, dtype=np.float64), (len(p), 3))
        n = n / np.linalg.norm(n, axis=1, keepdims=True)
        flip = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), n) < 0
        p = np.where(flip[:, None, None], p[:, [0, 3, 2, 1]], p)
        if uv is not None:
            uv = np.asarray(uv, dtype=np.float64).reshape(-1, 4, 2)
            uv = np.where(flip[:, None, None], uv[:, [0, 3, 2, 1]], uv)
        self._add(p, n, np.array([[0, 1, 2], [0, 2, 3]]), uv, color)

    def quad(self, corners, normal, uv=None, color=None) -> None:
        self.quads(np.asarray(corners)[None], np.asarray(normal)[None], uv, color)

    def triangles(self, pts, color) -> None:
        """Triangles pts [N, 3, 3], each facing the side its corners wind counter-clockwise around."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 3, 3)
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        self._add(p, n / np.linalg.norm(n, axis=1, keepdims=True), np.array([[0, 1, 2]]), color=color)

    def box(self, size, pose: np.ndarray, color, bottom: bool = False) -> None:
        """A box `size` (dx, dy, dz) standing on the xy-plane of `pose` (centre of its base)."""
        hx, hy, hz = np.asarray(size, dtype=np.float64) / 2
        r, t = pose[:3, :3], pose[:3, 3]
        faces = [(a, s) for a in range(3) for s in (-1.0, 1.0) if bottom or not (a == 2 and s < 0)]
        corners = np.stack([_box_face(a, s, hx, hy, hz) for a, s in faces]) @ r.T + t
        self.quads(corners, np.stack([r[:, a] * s for a, s in faces]), color=color)

    def prism(self, x: float, y: float, z0: float, z1: float, radius: float, color, sides: int = 8) -> None:
        """A vertical n-gon prism (trunks, posts, people), with a top cap."""
        ang = np.linspace(0.0, 2 * np.pi, sides + 1)
        ring = np.stack([x + radius * np.cos(ang), y + radius * np.sin(ang)], 1)  # [sides+1, 2]
        a, b = ring[:-1], ring[1:]
        lo, hi = np.full((sides, 1), z0), np.full((sides, 1), z1)
        corners = np.stack([np.hstack([a, lo]), np.hstack([b, lo]), np.hstack([b, hi]), np.hstack([a, hi])], 1)
        mid = (ang[:-1] + ang[1:]) / 2
        self.quads(corners, np.stack([np.cos(mid), np.sin(mid), np.zeros(sides)], 1), color=color)
        centre = np.tile([x, y, z1], (sides, 1))
        self.triangles(np.stack([centre, np.hstack([a, hi]), np.hstack([b, hi])], 1), color)

    def blob(self, centre, radius: float, color, squash: float = 1.0) -> None:
        """A flat-shaded icosahedron (tree crowns, heads)."""
        v, f = _icosahedron()
        centre = np.asarray(centre, dtype=np.float64)
        self.triangles(v[f] * radius * np.array([1.0, 1.0, squash]) + centre, color)

    def arrays(self, transform: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Concatenated arrays, optionally moved by a rigid 4x4 `transform`."""
        pos = np.concatenate(self.pos)
        nrm = np.concatenate(self.nrm)
        if transform is not None:
            pos = pos @ transform[:3, :3].T + transform[:3, 3]
            nrm = nrm @ transform[:3, :3].T
        out = {"positions": pos, "normals": nrm, "faces": np.concatenate(self.tris)}
        if self.textured:
            out["uv"] = np.concatenate(self.uv)
        else:
            out["colors"] = np.concatenate(self.col)  # linear RGB [N, 3]
        return out

    def __len__(self) -> int:
        return self._n

    def to_trimesh(self, transform: np.ndarray | None = None, texture: np.ndarray | None = None):
        """A `trimesh.Trimesh` (textured with the sRGB uint8 `texture`, or vertex-coloured)."""
        import trimesh
        from PIL import Image

        a = self.arrays(transform)
        if self.textured:
            mat = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(texture),
                                                      metallicFactor=0.0, roughnessFactor=0.9)
            visual = trimesh.visual.TextureVisuals(uv=a["uv"], material=mat)
        else:
            rgba = np.concatenate([a["colors"], np.ones((len(a["colors"]), 1))], 1)
            visual = trimesh.visual.ColorVisuals(vertex_colors=np.rint(rgba * 255).astype(np.uint8))
        return trimesh.Trimesh(a["positions"], a["faces"], vertex_normals=a["normals"],
                               visual=visual, process=False)


def _box_face(axis: int, sign: float, hx: float, hy: float, hz: float) -> np.ndarray:
    """Corners [4, 3] of one face of a box whose base centre is the origin."""
    h = np.array([hx, hy, hz])
    u, v = [i for i in range(3) if i != axis]
    corners = np.zeros((4, 3))
    for k, (su, sv) in enumerate([(-1, -1), (1, -1), (1, 1), (-1, 1)]):
        corners[k, axis] = sign * h[axis]
        corners[k, u], corners[k, v] = su * h[u], sv * h[v]
    corners[:, 2] += hz
    return corners


def _icosahedron() -> tuple[np.ndarray, np.ndarray]:
    g = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, g, 0], [1, g, 0], [-1, -g, 0], [1, -g, 0], [0, -1, g], [0, 1, g],
                  [0, -1, -g], [0, 1, -g], [g, 0, -1], [g, 0, 1], [-g, 0, -1], [-g, 0, 1]], float)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    p = v[f]
    inward = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p.mean(1)) < 0
    f[inward] = f[inward][:, ::-1]
    return v, f
