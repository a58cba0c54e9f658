"""Cameras and pose conventions: the one place where axes are converted.

Owns: the `Camera` type (camera-to-world 4x4 in **OpenCV axes**: x right, y down, z forward;
pinhole K at the stored image resolution), its validation, intrinsics scaling, projection,
and the conversions to and from every external convention the project meets:

=====================  =========================================================================
convention             meaning
=====================  =========================================================================
OpenGL                 camera-to-world, camera looks down -Z, +Y up (pyrender, most NeRF code)
nerfstudio / ngp       ``transform_matrix``: OpenGL camera-to-world (same as OpenGL)
COLMAP                 ``cam_from_world``: world-to-camera rotation R and translation t, OpenCV axes
LLFF                   3x5 ``[down, right, back | t | hwf]`` camera-to-world columns
Cambridge Landmarks    ``X Y Z W P Q R``: camera centre and the world-to-camera quaternion (w,x,y,z)
=====================  =========================================================================

Pixel coordinates: the centre of the top-left pixel is (0, 0), as in OpenCV, so
``cx = (width - 1) / 2`` for a centred principal point. Formats that put it at (0.5, 0.5)
(COLMAP, nerfstudio) are shifted by half a pixel on import; GL (pyrender) is shifted back in
`ugna.gl.pyrender_intrinsics`.

Does not own: image I/O, datasets, rendering.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ORTHONORMAL_TOL = 1e-4
"""Max |R^T R - I| entry accepted as a rotation; poses within it are re-orthonormalised."""

_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


class PoseError(ValueError):
    """A camera pose or intrinsics that cannot be used (NaN, not a rotation, bad focal...)."""


def validate_pose(c2w: np.ndarray, tol: float = ORTHONORMAL_TOL) -> np.ndarray:
    """Check a 4x4 (or 3x4) camera-to-world matrix and return it as a clean float64 4x4.

    Raises `PoseError` naming what is wrong: shape, non-finite values, a rotation that is not
    orthonormal within `tol`, or a reflection (det -1). Accepted rotations off by more than 1e-12
    are projected onto SO(3) (SVD) so that float error does not grow through conversions.
    """
    m = np.asarray(c2w, dtype=np.float64)
    if m.shape == (3, 4):
        m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
    if m.shape != (4, 4):
        raise PoseError(f"pose must be 4x4 or 3x4, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise PoseError("pose contains NaN or inf")
    if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
        raise PoseError(f"pose bottom row must be [0 0 0 1], got {m[3].tolist()}")
    r = m[:3, :3]
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    if err > tol:
        raise PoseError(f"rotation is not orthonormal (max |R^T R - I| = {err:.2e} > {tol:.0e})")
    if np.linalg.det(r) < 0:
        raise PoseError("rotation has determinant -1 (a reflection, not a rotation)")
    out = m.copy()
    if err > 1e-12:  # leave exact rotations bit-for-bit unchanged
        u, _, vt = np.linalg.svd(r)
        out[:3, :3] = u @ vt
    return out


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: pose (camera-to-world, OpenCV axes), intrinsics K, image size.

    `K` is at the resolution `width` x `height`. Construct through the ``from_*`` helpers when
    the pose comes from another convention.
    """

    c2w: np.ndarray  # [4, 4] float64, OpenCV axes
    K: np.ndarray  # [3, 3] float64
    width: int
    height: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "c2w", validate_pose(self.c2w))
        k = np.asarray(self.K, dtype=np.float64)
        if k.shape != (3, 3) or not np.all(np.isfinite(k)):
            raise PoseError(f"K must be a finite 3x3 matrix, got {k!r}")
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            raise PoseError(f"focal length must be positive, got fx={k[0, 0]}, fy={k[1, 1]}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise PoseError(f"image size must be positive, got {self.width}x{self.height}")
        object.__setattr__(self, "K", k)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # -- basic properties -------------------------------------------------------------------
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, [3]."""
        return self.c2w[:3, 3].copy()

    @property
    def forward(self) -> np.ndarray:
        """Unit viewing direction (camera +z) in world coordinates, [3]."""
        return self.c2w[:3, 2].copy()

    @property
    def w2c(self) -> np.ndarray:
        return np.linalg.inv(self.c2w)

    def with_pose(self, c2w: np.ndarray) -> "Camera":
        return Camera(c2w, self.K, self.width, self.height)

    def scaled(self, width: int, height: int) -> "Camera":
        """The same camera at another image resolution (K rescaled; pixel centres kept aligned)."""
        sx, sy = width / self.width, height / self.height
        k = self.K.copy()
        k[0, 0] *= sx
        k[1, 1] *= sy
        k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
        k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
        return Camera(self.c2w, k, width, height)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points [N, 3] -> pixel coordinates [N, 2] (x, y) and depths [N] (camera z)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        w2c = self.w2c
        pc = p @ w2c[:3, :3].T + w2c[:3, 3]
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (pc @ self.K.T)[:, :2] / z[:, None]
        return uv, z

    # -- serialisation (plain data, for the manifest and YAML) --------------------------------
    def to_dict(self) -> dict:
        return {
            "c2w": self.c2w.tolist(),
            "intrinsics": [self.fx, self.fy, self.cx, self.cy],
            "width": self.width,
            "height": self.height,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Camera":
        return cls(np.asarray(d["c2w"]), intrinsics_matrix(*d["intrinsics"]), d["width"], d["height"])

    # -- conventions -------------------------------------------------------------------------
    @classmethod
    def from_opengl(cls, c2w_gl: np.ndarray, K: np.ndarray, width: int, height: int) -> "Camera":
        return cls(opengl_to_opencv(c2w_gl), K, width, height)

    def to_opengl(self) -> np.ndarray:
        return opencv_to_opengl(self.c2w)

    from_nerfstudio = from_opengl
    to_nerfstudio = to_opengl

    @classmethod
    def from_colmap(cls, R: np.ndarray, t: np.ndarray, K, width, height) -> "Camera":
        return cls(colmap_to_c2w(R, t), K, width, height)

    def to_colmap(self) -> tuple[np.ndarray, np.ndarray]:
        return c2w_to_colmap(self.c2w)

    @classmethod
    def from_llff(cls, pose_3x5: np.ndarray, width: int, height: int) -> "Camera":
        """From one LLFF 3x5 block; its hwf column gives the focal at its own (h, w)."""
        c2w, (h, w, f) = llff_to_c2w(pose_3x5)
        s = width / w
        return cls(c2w, intrinsics_matrix(f * s, f * height / h, width / 2 - 0.5, height / 2 - 0.5),
                   width, height)

    def to_llff(self) -> np.ndarray:
        return c2w_to_llff(self.c2w, self.height, self.width, self.fx)

    @classmethod
    def from_cambridge(cls, xyzwpqr, K, width, height) -> "Camera":
        return cls(cambridge_to_c2w(xyzwpqr), K, width, height)

    def to_cambridge(self) -> np.ndarray:
        return c2w_to_cambridge(self.c2w)


# -- plain conversion functions -----------------------------------------------------------------
def opencv_to_opengl(c2w: np.ndarray) -> np.ndarray:
    """Camera-to-world OpenCV axes -> OpenGL axes (flip camera y and z); its own inverse.
    The input is validated first (`PoseError` for NaN/inf, bad shape, non-rotations)."""
    return validate_pose(c2w) @ _CV_TO_GL


opengl_to_opencv = opencv_to_opengl


def colmap_to_c2w(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """COLMAP ``cam_from_world`` (x_cam = R x_world + t) -> camera-to-world 4x4."""
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    c2w = np.eye(4)
    c2w[:3, :3] = R.T
    c2w[:3, 3] = -R.T @ t
    return c2w


def c2w_to_colmap(c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w2c = np.linalg.inv(np.asarray(c2w, dtype=np.float64))
    return w2c[:3, :3].copy(), w2c[:3, 3].copy()


def llff_to_c2w(pose_3x5: np.ndarray) -> tuple[np.ndarray, tuple[float, float, float]]:
    """LLFF ``[down, right, back | t | hwf]`` -> (camera-to-world OpenCV, (h, w, focal))."""
    p = np.asarray(pose_3x5, dtype=np.float64).reshape(3, 5)
    down, right, back, t = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, down, -back, t
    h, w, f = p[:, 4]
    return c2w, (float(h), float(w), float(f))


def c2w_to_llff(c2w: np.ndarray, h: float, w: float, focal: float) -> np.ndarray:
    c = np.asarray(c2w, dtype=np.float64)
    out = np.zeros((3, 5))
    out[:, 0], out[:, 1], out[:, 2], out[:, 3] = c[:3, 1], c[:3, 0], -c[:3, 2], c[:3, 3]
    out[:, 4] = [h, w, focal]
    return out


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> 3x3 rotation. Raises `PoseError` on a zero/NaN quaternion."""
    q = np.asarray(q, dtype=np.float64).reshape(4)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-8:
        raise PoseError(f"quaternion {q.tolist()} is zero or not finite")
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """3x3 rotation -> unit quaternion (w, x, y, z) with w >= 0."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


def cambridge_to_c2w(xyzwpqr) -> np.ndarray:
    """Cambridge ``X Y Z W P Q R``: camera centre + world-to-camera quaternion -> c2w (OpenCV)."""
    v = np.asarray(xyzwpqr, dtype=np.float64).reshape(7)
    if not np.all(np.isfinite(v)):
        raise PoseError("pose contains NaN or inf")
    R_cw = quat_to_rotmat(v[3:])
    c2w = np.eye(4)
    c2w[:3, :3] = R_cw.T
    c2w[:3, 3] = v[:3]
    return c2w


def c2w_to_cambridge(c2w: np.ndarray) -> np.ndarray:
    c = np.asarray(c2w, dtype=np.float64)
    return np.concatenate([c[:3, 3], rotmat_to_quat(c[:3, :3].T)])


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world (OpenCV axes) at `eye` looking at `target`, image 'up' towards `up`."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise PoseError("look_at: viewing direction is parallel to `up`")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = x, y, z, eye
    return c2w


def viewing_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in degrees between viewing directions; a [..., 3], b [..., 3] (unit vectors)."""
    cos = np.clip(np.sum(np.asarray(a) * np.asarray(b), axis=-1), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


# -- pose sampling ------------------------------------------------------------------------------
def rotation_xyz_deg(pitch: np.ndarray, yaw: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Rotations [..., 3, 3] in a camera's own (OpenCV) axes: yaw about y (down: a level
    camera turns left/right), pitch about x (right), roll about z (forward); R = Ry Rx Rz."""
    p, y, r = (np.radians(np.asarray(a, np.float64)) for a in (pitch, yaw, roll))
    cp, sp, cy, sy, cr, sr = np.cos(p), np.sin(p), np.cos(y), np.sin(y), np.cos(r), np.sin(r)
    one, zero = np.ones_like(p), np.zeros_like(p)
    rx = np.stack([one, zero, zero, zero, cp, -sp, zero, sp, cp], -1).reshape(*p.shape, 3, 3)
    ry = np.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1).reshape(*p.shape, 3, 3)
    rz = np.stack([cr, -sr, zero, sr, cr, zero, zero, zero, one], -1).reshape(*p.shape, 3, 3)
    return ry @ rx @ rz


def perturb_pose(c2w: np.ndarray, offset: np.ndarray, pitch: float, yaw: float,
                 roll: float) -> np.ndarray:
    """`c2w` moved by `offset` [3] (its own x right, y down, z forward) and turned by the
    angles (degrees, `rotation_xyz_deg`) about its own centre -> a new camera-to-world."""
    delta = np.eye(4)
    delta[:3, :3] = rotation_xyz_deg(pitch, yaw, roll)
    delta[:3, 3] = offset
    out = np.asarray(c2w, np.float64) @ delta
    return validate_pose(out)
