"""Camera conventions: every conversion round-trips, validation rejects bad poses, projection works."""
import numpy as np
import pytest

from ugna.cameras import (Camera, PoseError, cambridge_to_c2w, intrinsics_matrix, look_at,
                          quat_to_rotmat, rotmat_to_quat, validate_pose)

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run

K = intrinsics_matrix(100.0, 110.0, 63.5, 47.5)


def random_pose(rng):
    q = rng.normal(size=4)
    c2w = np.eye(4)
    c2w[:3, :3] = quat_to_rotmat(q)
    c2w[:3, 3] = rng.normal(scale=5, size=3)
    return c2w


@pytest.fixture
def cams():
    rng = np.random.default_rng(0)
    return [Camera(random_pose(rng), K, 128, 96) for _ in range(20)]


def test_opengl_round_trip_and_axes(cams):
    for cam in cams:
        gl = cam.to_opengl()
        assert np.allclose(Camera.from_opengl(gl, K, 128, 96).c2w, cam.c2w)
        # OpenGL looks down -Z and has +Y up: the same world directions as OpenCV +Z / -Y
        assert np.allclose(-gl[:3, 2], cam.forward)
        assert np.allclose(gl[:3, 1], -cam.c2w[:3, 1])
        assert np.allclose(gl[:3, 3], cam.center)


def test_nerfstudio_is_opengl(cams):
    cam = cams[0]
    assert np.allclose(cam.to_nerfstudio(), cam.to_opengl())
    assert np.allclose(Camera.from_nerfstudio(cam.to_nerfstudio(), K, 128, 96).c2w, cam.c2w)


def test_colmap_round_trip(cams):
    for cam in cams:
        R, t = cam.to_colmap()
        # cam_from_world maps the camera centre to the origin and world points into OpenCV axes
        assert np.allclose(R @ cam.center + t, 0, atol=1e-9)
        p = cam.center + 3.0 * cam.forward
        assert np.allclose(R @ p + t, [0, 0, 3.0])
        assert np.allclose(Camera.from_colmap(R, t, K, 128, 96).c2w, cam.c2w)


def test_llff_round_trip_and_columns(cams):
    for cam in cams:
        blk = cam.to_llff()
        assert np.allclose(blk[:, 0], cam.c2w[:3, 1])  # down = OpenCV +y
        assert np.allclose(blk[:, 1], cam.c2w[:3, 0])  # right = OpenCV +x
        assert np.allclose(blk[:, 2], -cam.forward)    # back = -z
        back = Camera.from_llff(blk, 128, 96)
        assert np.allclose(back.c2w, cam.c2w)
        assert np.isclose(back.fx, cam.fx)


def test_llff_focal_scales_with_image_size():
    blk = np.zeros((3, 5))
    blk[:, :3] = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]
    blk[:, 4] = [3024, 4032, 3260.0]
    cam = Camera.from_llff(blk, 504, 378)
    assert np.isclose(cam.fx, 3260.0 / 8) and np.isclose(cam.fy, 3260.0 / 8)


def test_cambridge_round_trip(cams):
    for cam in cams:
        v = cam.to_cambridge()
        assert np.allclose(v[:3], cam.center)
        assert np.allclose(Camera.from_cambridge(v, K, 128, 96).c2w, cam.c2w)


def test_cambridge_quaternion_is_world_to_camera():
    # a camera at (1,2,3) rotated 90 deg about world z: R_cw is the inverse rotation
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])  # +90 deg about z
    c2w = cambridge_to_c2w(np.concatenate([[1, 2, 3], q]))
    assert np.allclose(c2w[:3, :3], quat_to_rotmat(q).T)
    assert np.allclose(c2w[:3, 3], [1, 2, 3])


def test_quaternion_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(20):
        R = quat_to_rotmat(rng.normal(size=4))
        assert np.allclose(quat_to_rotmat(rotmat_to_quat(R)), R)


def test_scaled_keeps_pixel_centres():
    cam = Camera(np.eye(4), K, 128, 96)
    half = cam.scaled(64, 48)
    assert np.isclose(half.fx, 50) and np.isclose(half.fy, 55)
    p = np.array([[0.3, -0.2, 4.0]])
    uv_full, _ = cam.project(p)
    uv_half, _ = half.project(p)
    # pixel-centre convention: x_half + 0.5 = (x_full + 0.5) / 2
    assert np.allclose(uv_half + 0.5, (uv_full + 0.5) / 2)
    assert half.scaled(128, 96).K == pytest.approx(cam.K)


def test_projection_of_known_scene():
    # camera at the origin looking along +x, z up: a point 10 m ahead, 1 m left, 2 m up
    cam = Camera(look_at([0, 0, 0], [1, 0, 0]), intrinsics_matrix(200, 200, 160, 120), 320, 240)
    uv, z = cam.project(np.array([[10.0, 1.0, 2.0], [10.0, 0, 0]]))
    assert np.allclose(z, [10, 10])
    assert np.allclose(uv[1], [160, 120])
    assert np.allclose(uv[0], [160 - 200 * 1 / 10, 120 - 200 * 2 / 10])  # left -> smaller x, up -> smaller y


@pytest.mark.parametrize("bad, msg", [
    (np.full((4, 4), np.nan), "NaN or inf"),
    (np.diag([1.0, 1.0, 1.0, 1.0]) * np.array([1, 1, 1.2, 1.0]), "not orthonormal"),
    (np.diag([1.0, 1.0, -1.0, 1.0]), "determinant -1"),
    (np.eye(3), "4x4 or 3x4"),
])
def test_validation_rejects_bad_poses(bad, msg):
    with pytest.raises(PoseError, match=msg):
        validate_pose(bad)


@pytest.mark.parametrize("f", [0.0, -10.0])
def test_validation_rejects_bad_focal(f):
    with pytest.raises(PoseError, match="focal length must be positive"):
        Camera(np.eye(4), intrinsics_matrix(f, 100, 10, 10), 20, 20)


def test_small_float_error_is_cleaned():
    R = quat_to_rotmat([0.3, 0.1, -0.5, 0.8]) + 1e-7
    c2w = np.eye(4)
    c2w[:3, :3] = R
    out = validate_pose(c2w)
    assert np.allclose(out[:3, :3].T @ out[:3, :3], np.eye(3), atol=1e-12)


def test_dict_round_trip(cams):
    cam = cams[3]
    back = Camera.from_dict(cam.to_dict())
    assert np.array_equal(back.c2w, cam.c2w) and np.array_equal(back.K, cam.K)
