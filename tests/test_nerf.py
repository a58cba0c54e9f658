"""The shared NeRF machinery (backends/nerf/) against its specification. The backends' fit /
render / save / load behaviour is covered by the conformance suite (test_renderer_conformance)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from backends.nerf.appearance import HistogramCodes, luminance_histogram  # noqa: E402
from backends.nerf.config import NerfConfig  # noqa: E402
from backends.nerf.encoding import encoding_dim, positional_encoding  # noqa: E402
from backends.nerf.losses import nerfw_loss  # noqa: E402
from backends.nerf.model import SceneModel  # noqa: E402
from backends.nerf.pipeline import PassSettings, render_rays  # noqa: E402
from backends.nerf.rays import camera_rays, points_at_depth  # noqa: E402
from backends.nerf.sampling import importance_samples, stratified_samples  # noqa: E402
from backends.nerf.scene import SceneFrame, scene_frame  # noqa: E402
from backends.nerf.volume import Composite, composite, composite_transient  # noqa: E402
from ugna.cameras import Camera, intrinsics_matrix, look_at  # noqa: E402
from ugna.errors import UgnaError  # noqa: E402


def _camera(w=40, h=30, eye=(1.0, -2.0, 0.5), target=(0.0, 0.0, 0.0)) -> Camera:
    K = intrinsics_matrix(35.0, 33.0, (w - 1) / 2 + 1.3, (h - 1) / 2 - 0.7)
    return Camera(look_at(eye, target, up=(0, 0, 1)), K, w, h)


def _unit_frame(near=0.1, far=3.0) -> SceneFrame:
    return SceneFrame(np.zeros(3), 1.0, near, far, -np.ones(3) * 2, np.ones(3) * 2, "config")


# -- rays -------------------------------------------------------------------------------------
def test_rays_land_on_their_pixels_and_t_is_z_depth():
    cam = _camera()
    frame = SceneFrame(np.array([0.3, -0.2, 0.1]), 0.5, 0.1, 3.0, -np.ones(3), np.ones(3), "config")
    origins, dirs = camera_rays(cam, frame)
    assert origins.shape == dirs.shape == (cam.width * cam.height, 3)
    t = torch.full((origins.shape[0], 1), 1.7)  # unit coordinates
    unit = points_at_depth(origins.double(), dirs.double(), t.double())[:, 0].numpy()
    world = unit / frame.scale + frame.centre
    uv, z = cam.project(world)
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    np.testing.assert_allclose(uv[:, 0], u.ravel(), atol=1e-4)
    np.testing.assert_allclose(uv[:, 1], v.ravel(), atol=1e-4)
    np.testing.assert_allclose(z, 1.7 / frame.scale, rtol=1e-5)


# -- encoding ---------------------------------------------------------------------------------
def test_positional_encoding_dims_and_values():
    assert encoding_dim(3, 10) == 63 and encoding_dim(3, 4) == 27
    x = torch.tensor([[0.25, -0.5, 1.0]])
    enc = positional_encoding(x, 4)
    assert enc.shape == (1, 27)
    torch.testing.assert_close(enc[:, :3], x)
    torch.testing.assert_close(enc[0, 3], torch.sin(torch.tensor(np.pi * 0.25)))  # freq 2^0, x
    torch.testing.assert_close(enc[0, 3 + 3 * 4 + 3 * 3], torch.cos(torch.tensor(8 * np.pi)))
    assert positional_encoding(x, 0).shape == (1, 3)


# -- sampling ---------------------------------------------------------------------------------
@pytest.mark.parametrize("disparity", [False, True])
def test_stratified_samples_one_per_bin_sorted_within_bounds(disparity):
    near, far = torch.full((64,), 0.5), torch.full((64,), 4.0)
    g = torch.Generator().manual_seed(0)
    t = stratified_samples(near, far, 16, disparity, g)
    assert t.shape == (64, 16)
    assert torch.all(t >= 0.5) and torch.all(t <= 4.0) and torch.all(t[:, 1:] > t[:, :-1])
    s = (1 / t - 1 / 0.5) / (1 / 4.0 - 1 / 0.5) if disparity else (t - 0.5) / 3.5
    bins = torch.floor(s * 16).long()
    assert torch.equal(bins, torch.arange(16).expand(64, 16))
    mid = stratified_samples(near[:2], far[:2], 16, disparity)  # no generator: bin centres
    assert torch.equal(mid[0], mid[1])
    assert torch.equal(stratified_samples(near, far, 16, disparity, torch.Generator().manual_seed(0)), t)


def test_importance_samples_concentrate_near_a_peak():
    t = torch.linspace(0.0, 1.0, 65).expand(8, 65).contiguous()
    w = torch.zeros(8, 65)
    w[:, 40] = 1.0  # a surface at t = 0.625
    samples = importance_samples(t, w, 128, torch.Generator().manual_seed(0))
    assert samples.shape == (8, 128) and torch.all(samples[:, 1:] >= samples[:, :-1])
    near_peak = ((samples - 0.625).abs() <= 1.0 / 64).float().mean()
    assert near_peak > 0.95
    det = importance_samples(t, w, 32)
    assert torch.equal(det, importance_samples(t, w, 32))


# -- volume rendering -------------------------------------------------------------------------
def test_weights_sum_at_most_one_and_opaque_surface_takes_all():
    g = torch.Generator().manual_seed(0)
    t = torch.sort(torch.rand(32, 24, generator=g) * 3, dim=-1).values
    sigma = torch.rand(32, 24, generator=g) * 5
    rgb = torch.rand(32, 24, 3, generator=g)
    out = composite(sigma, rgb, t, torch.ones(32))
    assert torch.all(out.weights >= 0) and torch.all(out.weights.sum(-1) <= 1 + 1e-6)
    sigma = torch.zeros(4, 10)
    sigma[:, 3] = 1e6
    t = torch.linspace(1, 2, 10).expand(4, 10)
    out = composite(sigma, torch.rand(4, 10, 3, generator=g), t, torch.full((4,), 2.0))
    torch.testing.assert_close(out.weights[:, 3], torch.ones(4))
    torch.testing.assert_close(out.depth, t[:, 3])
    empty = composite(torch.zeros(2, 5), torch.rand(2, 5, 3), t[:2, :5], torch.ones(2))
    assert torch.all(empty.weights[:, :-1] == 0)  # all of it lands on the background sample


def test_transient_composite_reduces_to_static_without_transient_density():
    g = torch.Generator().manual_seed(1)
    t = torch.sort(torch.rand(6, 12, generator=g), dim=-1).values
    sigma, rgb = torch.rand(6, 12, generator=g) * 4, torch.rand(6, 12, 3, generator=g)
    static = composite(sigma, rgb, t, torch.ones(6))
    both = composite_transient(sigma, rgb, torch.zeros(6, 12), torch.rand(6, 12, 3),
                               torch.rand(6, 12), t, torch.ones(6), beta_min=0.1)
    torch.testing.assert_close(both.rgb, static.rgb)
    torch.testing.assert_close(both.beta, torch.full((6,), 0.1))


def test_nerfw_loss_on_known_inputs():
    target = torch.tensor([[0.5, 0.5, 0.5], [1.0, 0.0, 0.0]])
    coarse = Composite(torch.tensor([[0.5, 0.5, 0.7], [1.0, 0.0, 0.0]]), None, None, None)
    fine = Composite(torch.tensor([[0.5, 0.5, 0.5], [0.8, 0.0, 0.0]]), None, None, None,
                     beta=torch.tensor([0.1, 0.2]), transient_sigma=torch.tensor([[1.0, 3.0]]))
    coarse_term = 0.5 * (0.2 ** 2) / 6
    colour_term = (0.2 ** 2 / (2 * 0.2 ** 2)) / 6
    expected = coarse_term + colour_term + 3 + (np.log(0.1) + np.log(0.2)) / 2 + 0.01 * 2.0
    assert nerfw_loss(coarse, fine, target).item() == pytest.approx(expected, rel=1e-5)


# -- appearance -------------------------------------------------------------------------------
def test_luminance_histogram_as_rounded_percentages():
    img = np.zeros((10, 10, 3), np.uint8)
    img[:, 5:] = 255
    img[0, 0] = (128, 128, 128)  # luminance 0.502 -> bin 5
    hist = luminance_histogram(img)
    assert hist.dtype == np.int64 and hist.shape == (10,)
    assert hist.tolist() == [49, 0, 0, 0, 0, 1, 0, 0, 0, 50]
    codes = HistogramCodes(10, 1000, 5, 2)
    idx = codes.indices(np.array([hist, np.full(10, 2000)]))
    assert idx[0].tolist() == hist.tolist() and idx[1].max() == 999
    app, tr = codes(idx)
    assert app.shape == (2, 50) and tr.shape == (2, 20)
    torch.testing.assert_close(app[0, :5], codes.appearance.weight[49])
    torch.testing.assert_close(tr[0, 18:], codes.transient.weight[50])


def test_unused_embedding_rows_are_interpolated_between_used_ones():
    codes = HistogramCodes(2, 200, 3, 2)
    used = torch.tensor([[10, 30]])
    before = codes.appearance.weight.detach().clone()
    codes.infill_unused(used)
    w = codes.appearance.weight.detach()
    torch.testing.assert_close(w[10], before[10])
    torch.testing.assert_close(w[30], before[30])
    torch.testing.assert_close(w[20], 0.5 * (before[10] + before[30]))
    torch.testing.assert_close(w[0], before[10])
    torch.testing.assert_close(w[150], before[30])


# -- scene normalisation ----------------------------------------------------------------------
def _cams():
    return [Camera(look_at((x, 0.0, 1.5), (x + 10.0, 5.0, 1.5)), intrinsics_matrix(50, 50, 31.5, 23.5),
                   64, 48) for x in np.linspace(0, 8, 5)]


def test_scene_frame_sources_and_stated_bounds():
    cams = _cams()
    cfg = NerfConfig()
    f = scene_frame(cams, cfg, bounds=[(2.0, 20.0)] * len(cams))
    assert f.source == "bounds"
    assert f.near / f.scale == pytest.approx(1.8) and f.far / f.scale == pytest.approx(22.0)
    assert np.all(np.abs(f.to_unit(np.stack([c.center for c in cams]))) <= 1.0)
    g = scene_frame(cams, cfg)
    assert g.source == "cameras" and g.near / g.scale == pytest.approx(cfg.near_rel * 4.0)
    h = scene_frame(cams, NerfConfig(near=0.5, far=50.0))
    assert h.source == "config" and h.far / h.scale == pytest.approx(50.0)
    rng = np.random.default_rng(0)
    pts = np.array([10.0, 5.0, 1.5]) + rng.normal(size=(500, 3))
    p = scene_frame(cams, cfg, points=pts)
    assert p.source == "points" and 0 < p.near < p.far
    assert SceneFrame.from_dict(p.to_dict()).to_dict() == p.to_dict()
    with pytest.raises(UgnaError, match="one position"):
        scene_frame([cams[0]] * 3, cfg)


# -- fast path vs reference path --------------------------------------------------------------
class _Ball(torch.nn.Module):
    """A known field: density 40 inside a ball of radius 0.4 at the origin, colour = position."""

    def forward(self, x_enc, rows, d_enc, app=None, transient=None, noise_std=0.0,
                generator=None, with_transient=True):
        x = x_enc[:, :3].float()  # the encoding keeps the raw input first
        return torch.cat([self.density(x_enc)[:, None], (x + 1) / 2], dim=-1)

    def density(self, x_enc):
        return 40.0 * (x_enc[:, :3].float().norm(dim=-1) < 0.4).float()


def _ball_model():
    cfg = NerfConfig(grid_resolution=32)
    model = SceneModel(cfg, _unit_frame(0.2, 4.0))
    model.coarse, model.fine = _Ball(), _Ball()
    model.grid.update(lambda x: model.coarse_density(x, "fp32"), torch.Generator().manual_seed(0), 1.0)
    model.grid.activate()
    return model


def test_occupancy_grid_skips_samples_without_changing_the_render():
    model = _ball_model()
    assert 0.0 < model.grid.occupancy() < 0.1
    cam = Camera(look_at((0.0, -1.1, 0.2), (0.0, 0.0, 0.0)), intrinsics_matrix(20, 20, 15.5, 11.5), 32, 24)
    o, d = camera_rays(cam, model.frame)
    fast = render_rays(model, o, d, PassSettings(48, 32, False, fast=True, prune=True))
    ref = render_rays(model, o, d, PassSettings(48, 32, False, fast=False))
    assert fast.samples < 0.5 * ref.samples
    torch.testing.assert_close(fast.fine.rgb, ref.fine.rgb, atol=2e-3, rtol=0)
    torch.testing.assert_close(fast.fine.depth, ref.fine.depth, atol=1e-2, rtol=0)
    assert (ref.fine.opacity > 0.5).float().mean() > 0.1  # the ball is in view


def test_grid_marching_renders_the_same_image_without_the_coarse_network(monkeypatch):
    """Renders that march the grid (`render_samples`) evaluate only the fine network, only in
    occupied cells, and stop behind the surface: the image of a dense fp32 reference (512
    coarse samples: at 48 its stratification misses the ball's silhouette)."""
    model = _ball_model()
    coarse_calls = []
    model.coarse.forward = lambda *a, **k: coarse_calls.append(1)  # must not be called
    cam = Camera(look_at((0.0, -1.1, 0.2), (0.0, 0.0, 0.0)), intrinsics_matrix(20, 20, 15.5, 11.5), 32, 24)
    o, d = camera_rays(cam, model.frame)
    march = render_rays(model, o, d, PassSettings(48, 32, False, fast=True, prune=True,
                                                  march=256))
    ref = render_rays(_ball_model(), o, d, PassSettings(512, 32, False, fast=False))
    assert not coarse_calls
    torch.testing.assert_close(march.fine.rgb, ref.fine.rgb, atol=2e-2, rtol=0)
    torch.testing.assert_close(march.fine.opacity, ref.fine.opacity, atol=3e-2, rtol=0)
    import backends.nerf.pipeline as pipeline
    monkeypatch.setattr(pipeline, "MARCH_SEGMENTS", 1)  # no early termination
    whole = render_rays(model, o, d, PassSettings(48, 32, False, fast=True, prune=True,
                                                  march=256))
    torch.testing.assert_close(march.fine.rgb, whole.fine.rgb, atol=2e-3, rtol=0)
    assert march.samples < 0.8 * whole.samples  # stopped inside the ball: its far side skipped
    young = SceneModel(NerfConfig(grid_resolution=32), _unit_frame(0.2, 4.0))  # grid not active
    young.coarse, young.fine = _Ball(), _Ball()
    out = render_rays(young, o, d, PassSettings(48, 32, False, fast=True, prune=True,
                                                march=256))
    assert out.coarse is not out.fine  # nothing to march: coarse + fine


def test_only_the_seeded_default_marches_the_grid():
    """Grid-marching renders need a grid that knows the surface from the first step: the seeded
    NeRF-H default marches; the unseeded presets and NeRF-O render coarse + fine."""
    from ugna.render import renderer_config

    default = renderer_config("nerf-h", "default")
    assert default.grid_seed == "points" and default.render_samples > 0
    for name, preset in [("nerf-h", p) for p in ("frequency", "quick", "tiny", "paper")] + [
            ("nerf-o", "default")]:
        cfg = renderer_config(name, preset)
        assert (cfg.grid_seed, cfg.render_samples) == ("off", 0), (name, preset)


def test_bf16_fast_path_matches_the_fp32_reference():
    """bf16 runs on every CPU (oneDNN's fused kernels where `cpu_bf16`, else the plain ops)
    and renders what fp32 does up to bf16 rounding."""
    cfg = NerfConfig(width=64)
    torch.manual_seed(0)
    model = SceneModel(cfg, _unit_frame())
    g = torch.Generator().manual_seed(3)
    o = torch.zeros(256, 3)
    d = torch.cat([torch.rand(256, 2, generator=g) - 0.5, torch.ones(256, 1)], dim=-1)
    ref = render_rays(model, o, d, PassSettings(32, 16, True, fast=False))
    for prune in (False, True):
        fast = render_rays(model, o, d, PassSettings(32, 16, True, precision="bf16", prune=prune))
        assert (fast.fine.rgb - ref.fine.rgb).abs().max() < 0.03
        assert (fast.fine.opacity - ref.fine.opacity).abs().max() < 0.03
        fp32 = render_rays(model, o, d, PassSettings(32, 16, True, precision="fp32", prune=prune))
        assert not torch.equal(fast.fine.rgb, fp32.fine.rgb)  # bf16 did run: it rounds


# -- training ---------------------------------------------------------------------------------
def _toy_rays(n=4096):
    from backends.nerf.train import TrainRays

    g = torch.Generator().manual_seed(5)
    d = torch.cat([torch.rand(n, 2, generator=g) - 0.5, torch.ones(n, 1)], dim=-1)
    rgb = (torch.rand(n, 3, generator=g) * 255).to(torch.uint8)
    return TrainRays(torch.zeros(2, 3), torch.arange(n) % 2, d, rgb, np.zeros((2, 10), np.int64))


def _train(cfg, ckpt=None, stop_after=None):
    from backends.nerf.train import Recipe, seeded_model, train_scene

    model = seeded_model(lambda: SceneModel(cfg, _unit_frame()), 7)
    gen = torch.Generator().manual_seed(7)
    stats = train_scene(model, _toy_rays(), cfg, Recipe(), gen, ckpt, "sig", progress=False,
                        stop_after=stop_after)
    return model, stats


def test_killed_fit_resumes_to_the_same_numbers(tmp_path):
    cfg = NerfConfig(width=32, depth=2, coarse_samples=8, fine_samples=8, batch_rays=64,
                     iterations=12, checkpoint_every=4, grid_warmup=4, grid_every=2,
                     grid_resolution=16)
    full, _ = _train(cfg)
    ckpt = tmp_path / "scene.pt"
    _, part = _train(cfg, ckpt, stop_after=6)  # "killed" after step 6
    assert part.steps == 6
    resumed, stats = _train(cfg, ckpt)  # fresh model and generator, same checkpoint
    assert stats.resumed_from == 6 and stats.steps == 12
    for k, v in full.state_dict().items():
        assert torch.equal(v, resumed.state_dict()[k]), k
    _, other = _train(cfg, tmp_path / "none.pt")
    assert other.resumed_from == 0


def test_import_of_the_backend_modules_loads_no_torch():
    code = ("import sys, backends.nerf_o, backends.nerf_h, backends.nerf.config, "
            "backends.nerf.precision; "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_occupancy_grid_never_empties_a_nearly_empty_field():
    from backends.nerf.occupancy import OccupancyGrid

    grid = OccupancyGrid(-np.ones(3), np.ones(3), 16, threshold=0.01)
    # far below the threshold everywhere, a little denser in one corner
    faint = lambda x: 1e-4 * (1.0 + (x > 0.5).all(dim=-1).float())  # noqa: E731
    grid.update(faint, torch.Generator().manual_seed(0), fraction=1.0)
    assert 0.0 < grid.occupancy() < 0.5


def test_auto_spacing_is_inverse_depth_only_for_llff_bounds():
    from backends.nerf.train import Recipe, pass_settings

    cfg = NerfConfig()
    for source, disparity in (("bounds", True), ("cameras", False), ("points", False)):
        frame = SceneFrame(np.zeros(3), 1.0, 0.1, 10.0, -np.ones(3), np.ones(3), source)
        model = SceneModel(cfg, frame)
        assert pass_settings(cfg, model, Recipe(), training=True).disparity is disparity
    lin = NerfConfig(spacing="linear")
    assert not pass_settings(lin, model, Recipe(), training=False).disparity


def test_fused_inference_layers_equal_the_plain_ones():
    """Rendering fuses linear + ReLU (+ the per-ray add) into oneDNN kernels where available;
    the outputs must be the plain layers' up to bf16 rounding."""
    from backends.nerf import fields

    if not fields.cpu_bf16():
        pytest.skip("this CPU / torch build has no fused oneDNN bf16 kernels (bf16 runs the "
                    "plain ops)")
    torch.manual_seed(0)
    layer = fields.SplitLinear(16, 8, 32)
    x, x_full = torch.randn(500, 16).to(torch.bfloat16), torch.randn(500, 24).to(torch.bfloat16)
    per_ray, rows = torch.randn(20, 8).to(torch.bfloat16), torch.randint(20, (500,))
    outs = {}
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        for fused in (True, False):
            fields._FUSED = fused
            try:
                outs[fused] = [layer(x_full, act="relu").float(),
                               layer(x, per_ray, rows, act="relu").float()]
            finally:
                fields._FUSED = None
    for a, b in zip(outs[True], outs[False]):
        assert torch.allclose(a, b, atol=0.05, rtol=0.02) and (a >= 0).all()


# -- tri-plane encoding and the seeded occupancy grid (issue 17) ------------------------------
def test_triplane_encoding_interpolates_its_planes_bilinearly():
    """Planes holding linear functions of their two coordinates are reproduced exactly at any
    point (bilinear interpolation is exact on them), at every level, in the documented order."""
    from backends.nerf.encoding import TriPlaneEncoding

    lo, hi = np.array([0.0, -1.0, 1.0]), np.array([2.0, 1.0, 5.0])
    enc = TriPlaneEncoding(lo, hi, resolution=8, levels=2, features=1)
    assert enc.dim == 6 and [p.shape[-1] for p in enc.planes] == [4, 8]
    with torch.no_grad():
        for p in enc.planes:
            g = torch.linspace(-1, 1, p.shape[-1])
            p[0, 0] = g[None, :] + 2.0 * g[:, None]  # xy plane: width = x, height = y
            p[1, 0] = 3.0 * g[None, :] - g[:, None]  # xz plane
            p[2, 0] = 0.5 * g[:, None]  # yz plane: height = z
    x = torch.rand(200, 3, generator=torch.Generator().manual_seed(0)) * torch.tensor(hi - lo) \
        + torch.tensor(lo)
    u = (x - torch.tensor(lo)) / torch.tensor(hi - lo) * 2 - 1  # box -> [-1, 1]
    want = torch.stack([u[:, 0] + 2 * u[:, 1], 3 * u[:, 0] - u[:, 2], 0.5 * u[:, 2]], 1)
    out = enc(x.float())
    for level in range(2):
        torch.testing.assert_close(out[:, level::2], want.float(), atol=1e-5, rtol=0)


def test_triplane_planes_learn_at_their_own_rate():
    from backends.nerf.train import param_groups, _set_lr

    cfg = NerfConfig(encoding="triplane", depth=2, width=32, plane_resolution=16,
                     plane_levels=2, plane_features=4, plane_lr_scale=10.0, iterations=5,
                     batch_rays=64, coarse_samples=8, fine_samples=8, max_seconds=0,
                     checkpoint_every=0)
    model = SceneModel(cfg, _unit_frame())
    assert model.encoders["coarse"].dim == 24
    opt = torch.optim.Adam(param_groups(model, cfg), lr=1e-3)
    _set_lr(opt, 2e-3)
    lrs = sorted(g["lr"] for g in opt.param_groups)
    assert lrs == pytest.approx([2e-3, 2e-2])
    n_enc = sum(p.numel() for p in model.encoders.parameters())
    assert sum(p.numel() for p in opt.param_groups[1]["params"]) == n_enc > 0
    from backends.nerf.train import seeded_model

    init = seeded_model(lambda: SceneModel(cfg, _unit_frame()), 7).state_dict()  # as `_train`
    trained, stats = _train(cfg)  # trains end to end: gradients reach the planes
    assert stats.steps == cfg.iterations
    moved = [k for k, v in trained.state_dict().items()
             if k.startswith("encoders") and not torch.equal(v, init[k])]
    assert moved, "no plane was updated"


def _sphere_points(n=4000, radius=0.4):
    d = torch.randn(n, 3, generator=torch.Generator().manual_seed(1))
    return radius * d / d.norm(dim=1, keepdim=True)


def test_seeded_grid_samples_only_near_the_surface():
    cfg = NerfConfig(grid_resolution=64, grid_seed="points")
    model = SceneModel(cfg, _unit_frame(0.2, 3.0))  # rays end inside the box
    model.coarse, model.fine = _Ball(), _Ball()
    model.grid.seed(_sphere_points(), dilate=1)
    assert 0.0 < model.grid.seed_share() < 0.02
    cam = Camera(look_at((0.0, -1.1, 0.2), (0.0, 0.0, 0.0)), intrinsics_matrix(20, 20, 15.5, 11.5), 32, 24)
    o, d = camera_rays(cam, model.frame)
    hit = (torch.cross(d / d.norm(dim=1, keepdim=True), -o, dim=1).norm(dim=1) < 0.35)
    fast = render_rays(model, o[hit], d[hit], PassSettings(48, 32, False, fast=True))
    ref = render_rays(model, o[hit], d[hit], PassSettings(48, 32, False, fast=False))
    assert hit.sum() > 50 and fast.samples < 0.6 * ref.samples
    torch.testing.assert_close(fast.fine.rgb, ref.fine.rgb, atol=1e-2, rtol=0)


def test_a_ray_that_meets_no_seeded_cell_samples_its_whole_range():
    cfg = NerfConfig(grid_resolution=32, grid_seed="points")
    model = SceneModel(cfg, _unit_frame(0.2, 3.0))  # rays end inside the box
    model.coarse, model.fine = _Ball(), _Ball()
    model.grid.seed(_sphere_points(), dilate=1)
    o = torch.tensor([[0.0, -1.1, 0.2]]).expand(16, 3).contiguous()
    d = torch.cat([torch.linspace(-0.2, 0.2, 16)[:, None], -torch.ones(16, 1),
                   torch.zeros(16, 1)], 1)  # looking away from the ball
    out = render_rays(model, o, d, PassSettings(48, 32, False, fast=True))
    assert out.samples == 16 * (48 + 48 + 32)  # every coarse and fine sample: the full range
    unseeded = SceneModel(NerfConfig(grid_resolution=32), _unit_frame(0.2, 3.0))  # rays end inside the box
    unseeded.coarse, unseeded.fine = _Ball(), _Ball()
    ref = render_rays(unseeded, o, d, PassSettings(48, 32, False, fast=False))
    torch.testing.assert_close(out.fine.rgb, ref.fine.rgb)


def test_early_termination_keeps_the_whole_rays_seed_fallback():
    """Rendering evaluates a ray's coarse samples in two halves (early termination); whether a
    seeded ray falls back to its full range is decided over the whole ray, as in training,
    not per half: a ray whose seeded cells all lie in its first half, still transmitting
    after it (a faint field), samples the second half only where the seed allows."""
    class _Faint(_Ball):  # a faint ball in a fog: what the seed skips would change the render
        def density(self, x_enc):
            return 0.01 * super().density(x_enc) + 0.2

    cfg = NerfConfig(grid_resolution=32, grid_seed="points")
    model = SceneModel(cfg, _unit_frame(0.2, 5.0))  # the halves meet at y = 1.5
    model.coarse, model.fine = _Faint(), _Faint()
    model.grid.seed(_sphere_points(), dilate=1)
    o = torch.tensor([[0.0, -1.1, 0.0]]).expand(8, 3).contiguous()
    d = torch.cat([torch.linspace(-0.05, 0.05, 8)[:, None], torch.ones(8, 1),
                   torch.zeros(8, 1)], 1)  # through the ball, which lies in the first half
    pruned = render_rays(model, o, d, PassSettings(48, 32, False, fast=True, prune=True))
    whole = render_rays(model, o, d, PassSettings(48, 32, False, fast=True))
    assert (whole.coarse.weights[:, 24:].sum(dim=1) > 0.05).all()  # alive after the first half
    torch.testing.assert_close(pruned.coarse.weights, whole.coarse.weights)
    torch.testing.assert_close(pruned.coarse.rgb, whole.coarse.rgb)


def test_seeded_nerf_h_fits_the_tiny_world_with_fewer_samples(tiny_store, tmp_path):
    from conftest import skip_unless_available
    from ugna.render import create_renderer, renderer_config
    from ugna.metrics import psnr

    skip_unless_available("points")  # the seed is the points backend's reconstruction
    cfg = renderer_config("nerf-h", "tiny", {"grid_seed": "points", "grid_seed_preset": "tiny",
                                             "iterations": 200})
    r = create_renderer("nerf-h", cfg)
    report = r.fit(tiny_store.frames(split="train", synthetic=False), tiny_store, tmp_path,
                   progress=False)
    for scene in report.details["scenes"].values():
        assert 0.0 < scene["seed_share"] < 0.3
        assert scene["samples_per_ray"] < 0.8 * (2 * cfg.coarse_samples + cfg.fine_samples)
    assert not list(tmp_path.glob("checkpoints/*"))  # the seed cache went with the checkpoints
    frames = tiny_store.frames(split="test", session="test-aligned", synthetic=False)[:4]
    train = [tiny_store.image(f) for f in tiny_store.frames(split="train", synthetic=False)]
    mean = np.mean([t.reshape(-1, 3).mean(0) for t in train], axis=0).round().astype(np.uint8)
    ours = np.mean([psnr(r.render([f.camera]).rgb[0], tiny_store.image(f)) for f in frames])
    flat = np.mean([psnr(np.broadcast_to(mean, tiny_store.image(f).shape), tiny_store.image(f))
                    for f in frames])
    assert ours > flat, (ours, flat)
    import dataclasses  # the default's renders: the fine network marching the seeded grid
    r.config = dataclasses.replace(r.config, render_samples=64)
    marched = np.mean([psnr(r.render([f.camera]).rgb[0], tiny_store.image(f)) for f in frames])
    assert marched > max(flat, ours - 1.0), (marched, ours, flat)


# -- precision: fp32 or bf16 by measurement -----------------------------------------------------
class _LinearInputs(torch.overrides.TorchFunctionMode):
    """Records the dtype and grad mode of every linear layer's input, and backward calls."""

    def __init__(self):
        super().__init__()
        self.dtypes, self.grad, self.backward = set(), set(), False

    def __torch_function__(self, func, types, args=(), kwargs=None):
        if func in (torch.nn.functional.linear, torch.addmm):
            self.dtypes.add((args[1] if func is torch.addmm else args[0]).dtype)
            self.grad.add(torch.is_grad_enabled())
        self.backward |= func is torch.Tensor.backward
        return func(*args, **(kwargs or {}))


@pytest.fixture
def probe_env(monkeypatch, tmp_path):
    """A fresh probe: its own cache directory, no UGNA_PRECISION, no answers in the process;
    returns the precision module."""
    from backends.nerf import precision

    monkeypatch.setenv("UGNA_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv(precision.ENV, raising=False)
    monkeypatch.setattr(precision, "_CHOICES", {})
    return precision


def _probe_cfg(**kw):
    return NerfConfig(**{"depth": 2, "width": 32, "coarse_samples": 8, "fine_samples": 8, **kw})


def _plant(precision, monkeypatch, times: dict) -> list:
    """Make every probe timing return times[use, arithmetic]; returns the list of timed
    workloads (one entry per timing)."""
    timed = []

    def fake(w):
        timed.append((w.use, w.arithmetic))
        return times[w.use, w.arithmetic]

    monkeypatch.setattr(precision, "_elapsed_ms", fake)
    return timed


def test_probe_picks_the_faster_arithmetic_for_each_use(probe_env, monkeypatch):
    precision = probe_env
    cfg = _probe_cfg()
    model = SceneModel(cfg, _unit_frame())
    _plant(precision, monkeypatch, {("render", "bf16"): 5.0, ("render", "fp32"): 10.0,
                                    ("train", "bf16"): 30.0, ("train", "fp32"): 10.0})
    choice = precision.resolve(cfg, model, nerfw=False)
    assert (choice.render, choice.train, choice.source) == ("bf16", "fp32", "probe")
    assert choice.ms == {"render": {"fp32": 10.0, "bf16": 5.0},
                         "train": {"fp32": 10.0, "bf16": 30.0}}
    monkeypatch.setattr(precision, "_CHOICES", {})
    monkeypatch.setenv("UGNA_CACHE", str(Path(os.environ["UGNA_CACHE"]) / "other"))
    _plant(precision, monkeypatch, {("render", "bf16"): 12.0, ("render", "fp32"): 10.0,
                                    ("train", "bf16"): 8.0, ("train", "fp32"): 10.0})
    choice = precision.resolve(cfg, model, nerfw=False)
    assert (choice.render, choice.train) == ("fp32", "bf16")
    # a tie within BF16_MIN_GAIN keeps the reference arithmetic
    near = 1.0 - precision.BF16_MIN_GAIN / 2
    assert precision.faster({"fp32": 10.0, "bf16": 10.0 * near}) == "fp32"


def test_probe_workloads_run_the_network_as_renders_and_training_do(probe_env):
    """Each workload is the model's own networks in its arithmetic: render without gradients,
    train with a backward pass (NeRF-H's codes and transient head included)."""
    from backends.nerf.model import HistogramSpec

    precision = probe_env
    cfg = _probe_cfg()
    model = SceneModel(cfg, _unit_frame(), HistogramSpec(10, 1000, 5, 2, 2, 16))
    loads = precision.workloads(cfg, model, nerfw=True)
    assert sorted((w.use, w.arithmetic) for w in loads) == [
        ("render", "bf16"), ("render", "fp32"), ("train", "bf16"), ("train", "fp32")]
    for w in loads:
        with _LinearInputs() as seen:
            w.run()
        want = torch.bfloat16 if w.arithmetic == "bf16" else torch.float32
        assert seen.dtypes == {want}, (w.use, w.arithmetic, seen.dtypes)
        assert seen.grad == {w.use == "train"} and seen.backward is (w.use == "train")
    assert all(p.grad is None for p in model.parameters())  # the probe ran on a copy


def test_probe_answer_is_cached_by_machine_and_network(probe_env, monkeypatch):
    from backends.common.runtime import torch_runtime

    precision = probe_env
    cfg = _probe_cfg()
    model = SceneModel(cfg, _unit_frame())
    timed = _plant(precision, monkeypatch, {("render", "bf16"): 5.0, ("render", "fp32"): 10.0,
                                            ("train", "bf16"): 30.0, ("train", "fp32"): 10.0})
    first = precision.resolve(cfg, model, nerfw=False)
    assert timed and not first.cached
    entries = precision.read_cache(precision.cache_path())
    assert len(entries) == 1
    (entry,) = entries.values()
    assert entry["cpu"] == precision.cpu_identity()[0] and entry["network"]["width"] == 32
    real_read = precision.read_cache
    monkeypatch.setattr(precision, "read_cache", lambda path: pytest.fail("read the file again"))
    assert precision.resolve(cfg, model, nerfw=False) is first  # the in-process answer
    monkeypatch.setattr(precision, "read_cache", real_read)
    ties = {(u, a): 1.0 for u in ("render", "train") for a in ("fp32", "bf16")}
    timed = _plant(precision, monkeypatch, ties)
    monkeypatch.setattr(precision, "_CHOICES", {})  # a new process: the same key reads the file
    again = precision.resolve(cfg, model, nerfw=False)
    assert not timed and again.cached and (again.render, again.train) == ("bf16", "fp32")
    name, flags = precision.cpu_identity()
    monkeypatch.setattr(precision, "cpu_identity", lambda: (name, flags + " avx512_bf16"))
    other_cpu = precision.resolve(cfg, model, nerfw=False)
    per_probe = len(timed)
    assert per_probe and not other_cpu.cached and other_cpu.render == "fp32"  # ties: fp32
    wider = _probe_cfg(width=48)
    precision.resolve(wider, SceneModel(wider, _unit_frame()), nerfw=False)
    assert len(timed) == 2 * per_probe  # another network
    threads = 2 if torch.get_num_threads() != 2 else 1
    with torch_runtime(threads):
        precision.resolve(wider, SceneModel(wider, _unit_frame()), nerfw=False)
    assert len(timed) == 3 * per_probe  # another thread count
    assert len(precision.read_cache(precision.cache_path())) == 4


def test_the_real_probe_times_both_arithmetics_quickly(probe_env):
    """Unplanted: every use gets a time per arithmetic, and a small network's probe is short."""
    import time

    precision = probe_env
    cfg = _probe_cfg()
    t0 = time.perf_counter()
    choice = precision.resolve(cfg, SceneModel(cfg, _unit_frame()), nerfw=False)
    assert time.perf_counter() - t0 < 10.0
    assert choice.source == "probe" and choice.probe_s > 0
    assert all(choice.ms[u][a] > 0 for u in ("render", "train") for a in ("fp32", "bf16"))
    assert choice.render == precision.faster(choice.ms["render"])
    assert choice.train == precision.faster(choice.ms["train"])


def test_ugna_precision_forces_every_nerf_and_a_bad_value_is_one_error(probe_env, monkeypatch):
    from backends.nerf.train import Recipe, pass_settings

    precision = probe_env
    timed = _plant(precision, monkeypatch, {})  # any timing would be a KeyError
    cfg = _probe_cfg(precision="fp32")
    model = SceneModel(cfg, _unit_frame())
    assert precision.resolve(cfg, model, False).source == "config"
    monkeypatch.setenv(precision.ENV, "bf16")
    choice = precision.resolve(cfg, model, False)
    assert (choice.render, choice.train, choice.source) == ("bf16", "bf16", "forced")
    settings = pass_settings(cfg, model, Recipe(), training=False)
    assert settings.precision == "bf16"
    o, d = torch.zeros(8, 3), torch.tensor([[0.1, 0.0, 1.0]]).expand(8, 3)
    with _LinearInputs() as seen:
        render_rays(model, o, d, settings)
    assert seen.dtypes == {torch.bfloat16}
    monkeypatch.setenv(precision.ENV, " FP32 ")
    assert precision.resolve(_probe_cfg(precision="bf16"), model, False).train == "fp32"
    assert not timed
    monkeypatch.setenv(precision.ENV, "half")
    with pytest.raises(UgnaError, match="UGNA_PRECISION='half'"):
        precision.resolve(cfg, model, False)
    with pytest.raises(UgnaError, match="UGNA_PRECISION"):
        pass_settings(cfg, model, Recipe(), training=True)


def test_a_bad_ugna_precision_stops_ugna_fit_with_one_line(probe_env, monkeypatch, tiny_world,
                                                          tmp_path, capsys):
    from ugna.cli import main

    monkeypatch.setenv(probe_env.ENV, "fp64")
    rc = main(["fit", str(tmp_path / "r"), "--renderer", "nerf-o", "--data", str(tiny_world),
               "--preset", "tiny", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "UGNA_PRECISION='fp64'" in err


def test_ugna_fit_records_and_prints_the_precision(probe_env, tiny_world, tmp_path, capsys):
    import json

    from ugna.cli import main

    out = tmp_path / "fit"
    assert main(["fit", str(out), "--renderer", "nerf-o", "--data", str(tiny_world), "--preset",
                 "tiny", "--quiet", "--set", "iterations=3"]) == 0
    printed = capsys.readouterr().out
    recorded = json.loads((out / "renderer.json").read_text())["details"]["precision"]
    assert recorded["source"] == "probe" and set(recorded["ms"]) == {"render", "train"}
    assert recorded["cpu"] == probe_env.cpu_identity()[0] and recorded["threads"] == 1
    assert (f"precision: render {recorded['render']}, train {recorded['train']} (probe, "
            f"{recorded['cpu']}, threads 1)") in printed


def test_ugna_renderers_shows_the_cached_precision_without_torch(probe_env, tmp_path):
    from ugna.render import renderer_config

    env = {**os.environ, "UGNA_CACHE": str(tmp_path / "cache")}
    code = ("import sys; from ugna.cli import main; main(['renderers']); "
            "print('torch loaded:', 'torch' in sys.modules)")

    def listing():
        return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              check=True, env=env).stdout

    before = listing()
    assert "torch loaded: False" in before
    assert before.count("precision: auto, measured at the first fit on this CPU") == 2
    cfg = renderer_config("nerf-h")
    digest = probe_env._digest(probe_env.probe_key(cfg, cfg.threads))
    probe_env._write_entry(probe_env.cache_path(), digest, {
        "render": "bf16", "train": "fp32", "cpu": "planted CPU", "threads": cfg.threads,
        "ms": {"render": {"fp32": 2.0, "bf16": 1.0}, "train": {"fp32": 3.0, "bf16": 9.0}}})
    after = listing()
    nerf_h = after[after.index("nerf-h"):after.index("nerf-o")]
    assert (f"precision on this CPU: render bf16, train fp32 (probe, planted CPU, threads "
            f"{cfg.threads}; probe: render fp32 2.0 ms / bf16 1.0 ms") in nerf_h
    assert "measured at the first fit" in after[after.index("nerf-o"):]
    env["UGNA_PRECISION"] = "fp32"
    assert listing().count("precision: fp32 (forced by UGNA_PRECISION)") == 2
    env["UGNA_PRECISION"] = "bogus"  # said under each NeRF; the others are still listed
    bad = listing()
    assert bad.count("-> UGNA_PRECISION='bogus'") == 2 and "oracle" in bad


def test_a_saved_fit_with_the_former_bf16_key_loads(tmp_path, monkeypatch):
    import json

    from backends.nerf.config import current_keys
    from backends.nerf.renderer import STATE_JSON, FittedScene
    from backends.nerf_o import NerfORenderer
    from ugna.render import renderer_config

    monkeypatch.setenv("UGNA_PRECISION", "fp32")
    r = NerfORenderer(renderer_config("nerf-o", "tiny"))
    model = SceneModel(r.config, _unit_frame())
    r._scenes = {"s": FittedScene("s", model, np.zeros((1, 3)), {})}
    cam = _camera(16, 12)
    want = r.render([cam]).rgb
    for old, new in ((True, "auto"), (False, "fp32")):
        r.save(tmp_path / new)
        doc = json.loads((tmp_path / new / STATE_JSON).read_text())
        del doc["config"]["precision"]
        doc["config"]["bf16"] = old
        (tmp_path / new / STATE_JSON).write_text(json.dumps(doc))
        loaded = NerfORenderer.load(tmp_path / new)
        assert loaded.config.precision == new
        assert np.array_equal(loaded.render([cam]).rgb, want)
    assert current_keys({"bf16": False, "precision": "bf16"}) == {"precision": "bf16"}


def test_cuda_keeps_the_devices_autocast_dtype(monkeypatch):
    """No probe on CUDA: auto and bf16 mean the device's autocast dtype (float16 for renders
    only, where the GPU has no bf16), fp32 means fp32."""
    import ugna.devices
    from backends.nerf import precision

    gpu = torch.device("cuda", 0)
    for amp, render, train in ((torch.bfloat16, "bf16", "bf16"), (torch.float16, "fp16", "fp32")):
        monkeypatch.setattr(ugna.devices, "amp_dtype", lambda device, amp=amp: amp)
        auto = precision._cuda_choice(gpu, "auto", "config")
        assert (auto.render, auto.train, auto.source) == (render, train, "device")
        forced = precision._cuda_choice(gpu, "bf16", "forced")
        assert (forced.render, forced.train, forced.source) == (render, train, "forced")
        assert precision._cuda_choice(gpu, "fp32", "config").train == "fp32"
