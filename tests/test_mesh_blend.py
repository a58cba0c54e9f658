"""Known answers for `backends.mesh.blend` (the training images reprojected through the
geometry): a textured plane seen by shifted source cameras, where the true image at the target
pose is known in closed form. Numpy and OpenCV only (no GL, no fit)."""
from dataclasses import replace

import numpy as np
import pytest

from backends.mesh.blend import TextureViews, blend_colour, choose_sources, ray_weight
from backends.mesh.config import ReconstructionConfig
from ugna.cameras import Camera, intrinsics_matrix, look_at
from ugna.metrics import psnr

W, H = 96, 72
PLANE_Z = 4.0
"""The textured plane z = PLANE_Z (world), seen by cameras near the origin looking along +z."""


def Cfg(**blend):
    """The mesh backend's config (its `blend_*` fields are what blending reads)."""
    return replace(ReconstructionConfig(), **blend)


def camera(x: float, y: float = 0.0, yaw_deg: float = 0.0) -> Camera:
    """A camera at (x, y, 0) looking at the plane, turned `yaw_deg` about the world y axis."""
    a = np.radians(yaw_deg)
    target = np.array([x + np.sin(a) * PLANE_Z, y, np.cos(a) * PLANE_Z])
    c2w = look_at(np.array([x, y, 0.0]), target, up=(0.0, -1.0, 0.0))
    return Camera(c2w, intrinsics_matrix(80.0, 80.0, (W - 1) / 2, (H - 1) / 2), W, H)


def plane_depth(cam: Camera) -> np.ndarray:
    """Camera z-depth [H, W] of the plane at every pixel."""
    ys, xs = np.mgrid[0:cam.height, 0:cam.width]
    rays = np.stack([(xs - cam.cx) / cam.fx, (ys - cam.cy) / cam.fy, np.ones(xs.shape)], -1)
    world = rays @ cam.c2w[:3, :3].T
    t = (PLANE_Z - cam.center[2]) / world[..., 2]  # ray length to the plane, camera z = 1
    return t.astype(np.float32)


def texture(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The plane's colour at world (x, y): smooth stripes in three channels, uint8 [..., 3]."""
    rgb = np.stack([np.sin(3.1 * x + 0.5 * y), np.sin(2.3 * y - 1.7 * x), np.cos(1.9 * x * y)], -1)
    return np.round(127.5 + 120 * rgb).astype(np.uint8)


def plane_image(cam: Camera) -> np.ndarray:
    """What `cam` sees of the plane, [H, W, 3] uint8 (sampled at pixel centres)."""
    d = plane_depth(cam)
    ys, xs = np.mgrid[0:cam.height, 0:cam.width]
    local = np.stack([(xs - cam.cx) / cam.fx * d, (ys - cam.cy) / cam.fy * d, d], -1)
    world = local @ cam.c2w[:3, :3].T + cam.c2w[:3, 3]
    return texture(world[..., 0], world[..., 1])


def views_of(cams: list[Camera], images=None) -> TextureViews:
    return TextureViews(cams, images or [plane_image(c) for c in cams], ["s0"] * len(cams))


def test_blend_reproduces_a_plane_seen_from_shifted_sources():
    """The target sits between sources 0.3 m to either side and is turned 5 degrees: the
    blended sources reproduce its true image closely, far better than the nearest source
    image as it is (what a renderer without geometry could show)."""
    sources = [camera(-0.3), camera(0.3), camera(0.0, 0.3), camera(0.0, -0.3)]
    target = camera(0.05, 0.0, yaw_deg=5.0)
    views = views_of(sources)
    truth = plane_image(target)
    drawn = np.zeros_like(truth)
    rgb, covered = blend_colour(target, plane_depth(target), drawn, views,
                                lambda i: plane_depth(sources[i]), Cfg())
    inner = (slice(8, -8), slice(8, -8))  # the borders fall outside some sources
    assert covered.all()
    assert psnr(rgb[inner], truth[inner]) > 30.0
    assert psnr(views.images[1][inner], truth[inner]) < 20.0


def test_an_occluded_source_is_not_sampled():
    """A source whose own depth says something nearer hides the surface point (an occluder the
    geometry has) contributes nothing: its garbage image leaves the blend unchanged."""
    sources = [camera(-0.2), camera(0.2)]
    target = camera(0.0)
    garbage = np.zeros((H, W, 3), np.uint8)
    garbage[..., 0] = 255
    views = views_of(sources, [garbage, plane_image(sources[1])])
    occluded = lambda i: plane_depth(sources[i]) * (0.5 if i == 0 else 1.0)  # noqa: E731
    rgb, _ = blend_colour(target, plane_depth(target), np.zeros((H, W, 3), np.uint8), views,
                          occluded, Cfg())
    truth = plane_image(target)
    inner = (slice(8, -8), slice(16, -16))
    assert psnr(rgb[inner], truth[inner]) > 30.0
    # the same blend where source 0 is told it sees the surface: the garbage comes through
    seen = lambda i: plane_depth(sources[i])  # noqa: E731
    bad, _ = blend_colour(target, plane_depth(target), np.zeros((H, W, 3), np.uint8), views,
                          seen, Cfg())
    assert psnr(bad[inner], truth[inner]) < 15.0


def test_pixels_without_geometry_take_the_median_depth_plane():
    """Where the geometry drew nothing, the sources come through a plane at the view's median
    depth (here the true plane: the left half has no depth, the right half does)."""
    sources = [camera(-0.3), camera(0.3)]
    target = camera(0.0)
    depth = plane_depth(target)
    depth[:, : W // 2] = 0
    truth = plane_image(target)
    rgb, covered = blend_colour(target, depth, np.zeros_like(truth), views_of(sources),
                                lambda i: plane_depth(sources[i]), Cfg())
    assert covered.all()
    assert psnr(rgb[8:-8, 8:W // 2], truth[8:-8, 8:W // 2]) > 28.0
    none, covered = blend_colour(target, depth, np.zeros_like(truth), views_of(sources),
                                 lambda i: plane_depth(sources[i]),
                                 Cfg(blend_fill_holes=False))
    assert not covered[:, : W // 2].any() and covered[:, W // 2:].all()
    assert (none[:, : W // 2] == 0).all(), "an uncovered pixel keeps the drawn colour"


def test_sources_are_ranked_by_ray_angle_and_facing():
    """The nearest sources in angle come first; one looking away is never chosen."""
    near, mid, far = camera(0.1), camera(-0.6), camera(1.5)
    away = Camera(camera(0.05).c2w @ np.diag([-1.0, 1.0, -1.0, 1.0]), near.K, W, H)
    views = views_of([far, away, mid, near], [np.zeros((H, W, 3), np.uint8)] * 4)
    target = camera(0.0)
    pts = np.array([[0.0, 0.0, PLANE_Z], [0.5, 0.2, PLANE_Z], [-0.4, -0.3, PLANE_Z]])
    assert choose_sources(views, target, pts, Cfg(blend_sources=3)) == [3, 2, 0]
    assert 1 not in choose_sources(views, target, pts, Cfg(blend_sources=4))


@pytest.mark.parametrize("angle", [2.0, 10.0, 20.0])
def test_ray_weight_falls_off_with_angle_and_distance(angle):
    """exp(-a^2 / (2 sigma^2)) for the angle a between the rays, times d_target / d_source when
    the source is farther."""
    p = np.array([[0.0, 0.0, 10.0]])
    target = np.zeros(3)
    a = np.radians(angle)
    source = np.array([10 * np.sin(a), 0.0, 10 - 10 * np.cos(a)])  # same distance, angle a
    w = ray_weight(p, target, source, 10.0)[0]
    assert w == pytest.approx(np.exp(-0.5 * (angle / 10.0) ** 2), rel=0.01)
    farther = np.array([0.0, 0.0, -10.0])  # on the same ray, twice as far
    assert ray_weight(p, target, farther, 10.0)[0] == pytest.approx(0.5, rel=1e-4)


def test_a_view_without_any_surface_is_left_to_the_caller():
    """No depth anywhere: there is no plane to reproject through, so nothing is covered and the
    drawn pixels (the backdrop or the environment the caller shows) come back unchanged."""
    sources = [camera(-0.3), camera(0.3)]
    target = camera(0.0)
    drawn = np.full((H, W, 3), 7, np.uint8)
    rgb, covered = blend_colour(target, np.zeros((H, W), np.float32), drawn, views_of(sources),
                                lambda i: plane_depth(sources[i]), Cfg())
    assert not covered.any() and np.array_equal(rgb, drawn)
