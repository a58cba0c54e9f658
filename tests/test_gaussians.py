"""Known answers of the `gaussians` backend's rasteriser, density control, appearance and
.ply export; parity with gsplat where it and a CUDA device are present."""
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from backends.gaussians import appearance  # noqa: E402
from backends.gaussians.density import DensityStats, densify_and_prune  # noqa: E402
from backends.gaussians.model import Gaussians, rgb_to_sh_dc  # noqa: E402
from backends.gaussians.plyio import (ply_fields, read_gaussians_ply,  # noqa: E402
                                      write_gaussians_ply)
from backends.gaussians.raster import ALPHA_MIN, RasterSettings, rasterize  # noqa: E402

torch.set_num_threads(1)
W, H, F = 64, 48, 100.0
K = torch.tensor([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1.0]])


def gaussians(means, scales, opacities, rgb, dtype=torch.float32) -> Gaussians:
    """Isotropic, axis-aligned Gaussians with diffuse colours."""
    n = len(means)
    t = lambda x: torch.as_tensor(x, dtype=dtype)  # noqa: E731
    quats = torch.zeros(n, 4, dtype=dtype)
    quats[:, 0] = 1
    op = t(opacities)
    return Gaussians(t(means), torch.log(t(scales))[:, None].repeat(1, 3), quats,
                     torch.log(op / (1 - op)), rgb_to_sh_dc(t(rgb))[:, None],
                     torch.zeros(n, 0, 3, dtype=dtype))


def render(g, settings=RasterSettings(eps2d=0.0), k=K, w=W, h=H):
    return rasterize(g, torch.eye(4, dtype=g.means.dtype), k.to(g.means.dtype), w, h, 0, settings)


def test_one_isotropic_gaussian_head_on_is_the_analytic_footprint():
    """A sphere of std s at depth z projects to a 2-D Gaussian of std f s / z at the principal
    point, scaled by its opacity (cut below alpha 1/255, as in the paper)."""
    out = render(gaussians([[0, 0, 2.0]], [0.05], [0.8], [[1, 1, 1]]))
    sigma = F * 0.05 / 2.0
    ys, xs = torch.meshgrid(torch.arange(H) * 1.0, torch.arange(W) * 1.0, indexing="ij")
    r2 = (xs - (W - 1) / 2) ** 2 + (ys - (H - 1) / 2) ** 2
    expected = 0.8 * torch.exp(-0.5 * r2 / sigma ** 2)
    expected = torch.where(expected >= ALPHA_MIN, expected, torch.zeros_like(expected))
    alpha = 1 - out["transmittance"]
    assert torch.allclose(alpha, expected, atol=1e-6)
    assert torch.allclose(out["colour"][..., 0], alpha, atol=1e-6)  # white, no background
    assert torch.allclose(out["depth"], 2.0 * alpha, atol=1e-5)  # alpha-weighted depth


def test_an_off_centre_gaussian_lands_where_the_camera_projects_it():
    """u = f x / z + cx = 50 * 0.17 + 31.5 = 40, v = 50 * -0.09 + 23.5 = 19."""
    out = render(gaussians([[0.17, -0.09, 2.0]], [0.02], [0.9], [[1, 1, 1]]))
    alpha = 1 - out["transmittance"]
    v, u = np.unravel_index(int(alpha.argmax()), alpha.shape)
    assert (u, v) == (40, 19)


def test_two_gaussians_composite_front_to_back_whatever_their_order():
    """At the shared centre: C = a1 c1 + (1 - a1) a2 c2, front (red, z=2) over back (green, z=4)."""
    means, scales = [[0, 0, 2.0], [0, 0, 4.0]], [0.1, 0.2]
    a = [0.6, 0.7]
    front_first = render(gaussians(means, scales, a, [[1, 0, 0], [0, 1, 0]]))
    back_first = render(gaussians(means[::-1], scales[::-1], a[::-1], [[0, 1, 0], [1, 0, 0]]))
    centre = [(H - 1) // 2, (W - 1) // 2]
    for out in (front_first, back_first):
        c = out["colour"][centre[0], centre[1]]
        a1 = 0.6 * math.exp(-0.5 * 0.5 / (F * 0.1 / 2) ** 2)
        a2 = 0.7 * math.exp(-0.5 * 0.5 / (F * 0.2 / 4) ** 2)
        assert torch.allclose(c, torch.tensor([a1, (1 - a1) * a2, 0.0]), atol=1e-5)
        t = float(out["transmittance"][centre[0], centre[1]])
        assert t == pytest.approx((1 - a1) * (1 - a2), abs=1e-6)
    assert torch.allclose(front_first["colour"], back_first["colour"], atol=1e-6)


def test_compositing_in_passes_equals_one_pass():
    """A tile crowded with more Gaussians than one pass holds composites them all, in order."""
    rng = np.random.default_rng(0)
    n = 40
    g = gaussians(np.c_[rng.uniform(-0.2, 0.2, (n, 2)), rng.uniform(2, 5, n)],
                  rng.uniform(0.02, 0.1, n), rng.uniform(0.1, 0.6, n), rng.uniform(0, 1, (n, 3)))
    one = render(g, RasterSettings(eps2d=0.3, chunk=64))
    many = render(g, RasterSettings(eps2d=0.3, chunk=3))
    assert torch.allclose(one["colour"], many["colour"], atol=1e-5)
    assert torch.allclose(one["transmittance"], many["transmittance"], atol=1e-5)


def test_gradients_match_finite_differences():
    """Autograd through projection, binning and compositing equals central differences
    (float64, a tiny image where every alpha is far from the 1/255 and 0.99 cuts)."""
    k = torch.tensor([[20.0, 0, 3.5], [0, 20.0, 3.5], [0, 0, 1.0]], dtype=torch.float64)
    g0 = gaussians([[0.02, -0.01, 1.0], [-0.03, 0.02, 1.5]], [0.2, 0.3], [0.7, 0.5],
                   [[0.9, 0.3, 0.1], [0.2, 0.6, 0.8]], dtype=torch.float64)
    g0.quats = torch.tensor([[1.0, 0.1, -0.2, 0.05], [0.9, 0.0, 0.3, -0.1]], dtype=torch.float64)
    weights = torch.rand(8, 8, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)

    def loss(means, log_scales, quats, logits, dc):
        g = Gaussians(means, log_scales, quats, logits, dc, g0.sh_rest)
        out = rasterize(g, torch.eye(4, dtype=torch.float64), k, 8, 8, 0,
                        RasterSettings(eps2d=0.3))
        return (out["colour"] * weights).sum() + out["depth"].sum() + out["transmittance"].sum()

    inputs = tuple(t.clone().requires_grad_(True) for t in
                   (g0.means, g0.log_scales, g0.quats, g0.opacity_logits, g0.sh_dc))
    assert torch.autograd.gradcheck(loss, inputs, eps=1e-6, atol=1e-5)


def test_ply_export_is_the_standard_3dgs_layout_and_round_trips(tmp_path):
    gen = torch.Generator().manual_seed(0)
    g = Gaussians(torch.randn(50, 3, generator=gen), torch.randn(50, 3, generator=gen),
                  torch.randn(50, 4, generator=gen), torch.randn(50, generator=gen),
                  torch.randn(50, 1, 3, generator=gen), torch.randn(50, 15, 3, generator=gen))
    write_gaussians_ply(tmp_path / "g.ply", g)
    header = (tmp_path / "g.ply").read_bytes().split(b"end_header\n")[0].decode()
    assert "element vertex 50" in header
    assert ply_fields(15)[:9] == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    assert ply_fields(15)[-8:] == ["opacity", "scale_0", "scale_1", "scale_2",
                                   "rot_0", "rot_1", "rot_2", "rot_3"] and len(ply_fields(15)) == 62
    back = read_gaussians_ply(tmp_path / "g.ply")
    for name, t in g.tensors().items():
        assert torch.equal(getattr(back, name), t), name
    # f_rest is channel-major: f_rest_1 is the red coefficient of the second band
    body = (tmp_path / "g.ply").read_bytes().split(b"end_header\n")[1]
    raw = np.frombuffer(body, "<f4").reshape(50, 62)
    assert raw[0, 10] == g.sh_rest[0, 1, 0] and raw[0, 9 + 15] == g.sh_rest[0, 0, 1]


def test_a_high_gradient_large_gaussian_is_split_and_a_small_one_cloned():
    g = gaussians([[0, 0, 2.0], [1, 0, 2.0], [2, 0, 2.0]], [0.5, 0.01, 0.01], [0.5, 0.5, 0.001],
                  [[1, 1, 1]] * 3)
    params = {k: v.requires_grad_(True) for k, v in g.tensors().items()}
    opt = torch.optim.Adam([{"params": [v], "name": k} for k, v in params.items()])
    stats = DensityStats(3)
    stats.grad[:], stats.count[:] = torch.tensor([1.0, 1.0, 0.0]), 1
    new = densify_and_prune(g, opt, stats, 0.5, dense_size=0.1, max_gaussians=100,
                            min_opacity=0.005, max_size=None, generator=torch.Generator())
    # kept: the small one; dropped: the split parent, the transparent one; added: clone, 2 children
    assert new.n == 4
    assert torch.allclose(new.scales()[-2:], torch.full((2, 3), 0.5 / 1.6))
    assert [p.shape[0] for grp in opt.param_groups for p in grp["params"]] == [4] * 6


def test_appearance_reuses_a_training_image_transform_then_the_session_mean():
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (32, 40, 3), dtype=np.uint8) for _ in range(3)]
    thumbs = np.stack([appearance.thumbnail(im) for im in images])
    transforms = appearance.identity(3).numpy()
    transforms[:, 9:] = [[0.1] * 3, [0.2] * 3, [0.4] * 3]
    sessions = ["day", "day", "night"]
    pick = lambda im, s: appearance.choose(transforms, thumbs, sessions, im, s, 0.03)  # noqa: E731
    assert np.array_equal(pick(images[1], "night"), transforms[1])
    other = rng.integers(0, 255, (32, 40, 3), dtype=np.uint8)
    assert np.allclose(pick(other, "day")[9:], 0.15)
    assert np.array_equal(pick(other, "dusk"), appearance.identity(1)[0].numpy())


def test_gsplat_parity():
    """Our projection + rasterisation against gsplat.rasterization on the same Gaussians."""
    from backends.gaussians.gsplat_path import gsplat_available, rasterize_gsplat

    ok, why = gsplat_available()
    if not ok:
        pytest.skip(f"gsplat parity needs gsplat and a CUDA device: {why}")
    rng = np.random.default_rng(0)
    n = 200
    g = gaussians(np.c_[rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(2, 5, n)],
                  rng.uniform(0.02, 0.1, n), rng.uniform(0.1, 0.9, n), rng.uniform(0, 1, (n, 3)))
    ours = render(g, RasterSettings(eps2d=0.3))
    gd = Gaussians(**{k: v.cuda() for k, v in g.tensors().items()})
    theirs = rasterize_gsplat(gd, torch.eye(4).cuda(), K.cuda(), W, H, 0, RasterSettings(eps2d=0.3))
    assert torch.allclose(ours["colour"], theirs["colour"].cpu(), atol=2e-2)
    assert torch.allclose(ours["transmittance"], theirs["transmittance"].cpu(), atol=2e-2)
    assert torch.allclose(ours["depth"], theirs["depth"].cpu(), atol=5e-2)


def test_importing_the_backend_loads_no_torch():
    import subprocess
    import sys

    code = "import sys, backends.gaussians; print('torch' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "False"


def test_a_training_image_renders_in_its_own_learned_appearance(tmp_path):
    """The renderer applies the transform of the training image a query image matches (and
    the same after save / load); without an appearance, the identity."""
    from ugna.cameras import Camera
    from ugna.render import Appearance
    from backends.gaussians.config import GaussiansConfig
    from backends.gaussians.renderer import FittedScene, GaussiansRenderer

    g = gaussians([[0, 0, 2.0]], [0.2], [0.9], [[0.5, 0.5, 0.5]])
    rng = np.random.default_rng(1)
    images = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(2)]
    transforms = appearance.identity(2).numpy()
    transforms[1, 9:] = [0.2, 0.0, -0.2]
    r = GaussiansRenderer(GaussiansConfig(background="black"))
    r._scenes["s"] = FittedScene("s", g, np.zeros((1, 3)), [0.0, 0.0, 0.0], transforms,
                                 np.stack([appearance.thumbnail(im) for im in images]),
                                 ["a", "b"], {})
    cam = Camera(np.eye(4), K.numpy().astype(np.float64), W, H)
    plain = r.render([cam]).rgb[0].astype(int)
    own = r.render([cam], Appearance(image=images[1], session="b")).rgb[0].astype(int)
    centre = own[H // 2, W // 2] - plain[H // 2, W // 2]
    assert abs(centre[0] - 51) <= 1 and centre[1] == 0 and abs(centre[2] + 51) <= 1
    r.save(tmp_path)
    again = GaussiansRenderer.load(tmp_path)
    assert np.array_equal(again.render([cam], Appearance(image=images[1])).rgb[0], own)
