"""Known answers of the `gaussians` backend's rasteriser, density control, appearance and
.ply export; parity with gsplat's pure-PyTorch reference on the CPU (where gsplat is installed)
and with gsplat's CUDA rasteriser where it and a CUDA device are present."""
import math
import sys
import types

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from backends.gaussians import appearance  # noqa: E402
from backends.gaussians.density import DensityStats, densify_and_prune  # noqa: E402
from backends.gaussians.model import (Gaussians, covariances, rgb_to_sh_dc,  # noqa: E402
                                      sh_colours)
from backends.gaussians.plyio import (ply_fields, read_gaussians_ply,  # noqa: E402
                                      write_gaussians_ply)
from backends.gaussians.raster import (ALPHA_MIN, RasterSettings, bin_tiles,  # noqa: E402
                                       project, rasterize)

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


def render(g, settings=RasterSettings(eps2d=0.0), k=K, w=W, h=H, fn=rasterize):
    return fn(g, torch.eye(4, dtype=g.means.dtype), k.to(g.means.dtype), w, h, 0, settings)


def _native():
    from backends.gaussians import native

    if not native.available(warn=False):
        pytest.skip("the compiled rasteriser cannot be built here")
    return native.rasterize_native


# the known answers hold for both CPU rasterisers: the reference and the compiled one
both_rasterisers = pytest.mark.parametrize("which", ["torch", "native"])


def rasteriser(which):
    return rasterize if which == "torch" else _native()


@both_rasterisers
def test_one_isotropic_gaussian_head_on_is_the_analytic_footprint(which):
    """A sphere of std s at depth z projects to a 2-D Gaussian of std f s / z at the principal
    point, scaled by its opacity (cut below alpha 1/255, as in the paper)."""
    out = render(gaussians([[0, 0, 2.0]], [0.05], [0.8], [[1, 1, 1]]), fn=rasteriser(which))
    sigma = F * 0.05 / 2.0
    ys, xs = torch.meshgrid(torch.arange(H) * 1.0, torch.arange(W) * 1.0, indexing="ij")
    r2 = (xs - (W - 1) / 2) ** 2 + (ys - (H - 1) / 2) ** 2
    expected = 0.8 * torch.exp(-0.5 * r2 / sigma ** 2)
    expected = torch.where(expected >= ALPHA_MIN, expected, torch.zeros_like(expected))
    alpha = 1 - out["transmittance"]
    assert torch.allclose(alpha, expected, atol=1e-6)
    assert torch.allclose(out["colour"][..., 0], alpha, atol=1e-6)  # white, no background
    assert torch.allclose(out["depth"], 2.0 * alpha, atol=1e-5)  # alpha-weighted depth


@both_rasterisers
def test_an_off_centre_gaussian_lands_where_the_camera_projects_it(which):
    """u = f x / z + cx = 50 * 0.17 + 31.5 = 40, v = 50 * -0.09 + 23.5 = 19."""
    out = render(gaussians([[0.17, -0.09, 2.0]], [0.02], [0.9], [[1, 1, 1]]), fn=rasteriser(which))
    alpha = 1 - out["transmittance"]
    v, u = np.unravel_index(int(alpha.argmax()), alpha.shape)
    assert (u, v) == (40, 19)


@both_rasterisers
def test_two_gaussians_composite_front_to_back_whatever_their_order(which):
    """At the shared centre: C = a1 c1 + (1 - a1) a2 c2, front (red, z=2) over back (green, z=4)."""
    means, scales = [[0, 0, 2.0], [0, 0, 4.0]], [0.1, 0.2]
    a = [0.6, 0.7]
    front_first = render(gaussians(means, scales, a, [[1, 0, 0], [0, 1, 0]]), fn=rasteriser(which))
    back_first = render(gaussians(means[::-1], scales[::-1], a[::-1], [[0, 1, 0], [1, 0, 0]]),
                        fn=rasteriser(which))
    centre = [(H - 1) // 2, (W - 1) // 2]
    for out in (front_first, back_first):
        c = out["colour"][centre[0], centre[1]]
        a1 = 0.6 * math.exp(-0.5 * 0.5 / (F * 0.1 / 2) ** 2)
        a2 = 0.7 * math.exp(-0.5 * 0.5 / (F * 0.2 / 4) ** 2)
        assert torch.allclose(c, torch.tensor([a1, (1 - a1) * a2, 0.0]), atol=1e-5)
        t = float(out["transmittance"][centre[0], centre[1]])
        assert t == pytest.approx((1 - a1) * (1 - a2), abs=1e-6)
    assert torch.allclose(front_first["colour"], back_first["colour"], atol=1e-6)


@both_rasterisers
def test_compositing_in_passes_equals_one_pass(which):
    """A tile crowded with more Gaussians than one pass holds composites them all, in order."""
    rng = np.random.default_rng(0)
    n = 40
    g = gaussians(np.c_[rng.uniform(-0.2, 0.2, (n, 2)), rng.uniform(2, 5, n)],
                  rng.uniform(0.02, 0.1, n), rng.uniform(0.1, 0.6, n), rng.uniform(0, 1, (n, 3)))
    one = render(g, RasterSettings(eps2d=0.3, chunk=64), fn=rasteriser(which))
    many = render(g, RasterSettings(eps2d=0.3, chunk=3), fn=rasteriser(which))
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


# --- Parity with gsplat's pure-PyTorch reference (gsplat.cuda._torch_impl), on the CPU ---------

GSPLAT_REASON = ("gsplat is not installed: the CPU parity tests compare with gsplat's pure-PyTorch "
                 "reference (pip install gsplat==1.5.3, in the `test` extra)")
NEAR, EPS2D, TILE = 0.01, 0.3, 8
PW, PH = 64, 48
PK = [[90.0, 0, 30.3], [0, 110.0, 24.6], [0, 0, 1]]  # fx != fy, principal point off-centre
MAX_OPACITY = 0.98  # below both alpha clamps (ours 0.99, gsplat 0.999)
GSPLAT_PIXEL_SHIFT = 0.5  # gsplat's pixel centres are (i + 0.5, j + 0.5), ours (i, j)


def _gsplat_torch_impl():
    return pytest.importorskip("gsplat.cuda._torch_impl", reason=GSPLAT_REASON)


def _gsplat_k(k):
    """The same pinhole camera in gsplat's pixel convention (as `gsplat_path` passes it)."""
    k = k.clone()
    k[0, 2] += GSPLAT_PIXEL_SHIFT
    k[1, 2] += GSPLAT_PIXEL_SHIFT
    return k


def _parity_scene(dtype, n=400, seed=0):
    """`n` random anisotropic, rotated Gaussians with SH degree 3 seen by a rotated, translated
    pinhole camera: 12% of them behind the near plane (some at negative depth), the rest at
    depths 1-6 spread over 1.7x the image's width and height (many partly off-screen, some
    beyond the Jacobian's 1.3x field-of-view clamp), opacities 0.05-0.98; plus a stack of 8
    nearly opaque ones at the image centre that saturates pixels (transmittance < 1e-4)."""
    rng = np.random.default_rng(seed)
    t = lambda x: torch.as_tensor(np.asarray(x), dtype=dtype)  # noqa: E731
    a = rng.normal(size=3) * 0.2
    w2c = torch.eye(4, dtype=dtype)
    w2c[:3, :3] = torch.linalg.matrix_exp(t([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]]))
    w2c[:3, 3] = t([0.1, -0.2, 0.5])
    z = np.where(rng.uniform(size=n) < 0.12, rng.uniform(-1.0, NEAR, n), rng.uniform(1.0, 6.0, n))
    xy = np.c_[rng.uniform(-0.55, 0.55, n), rng.uniform(-0.4, 0.4, n)] * np.abs(z)[:, None]
    stack = 8
    xy = np.r_[xy, rng.normal(size=(stack, 2)) * 0.01]
    z = np.r_[z, np.linspace(2.0, 3.0, stack)]
    opac = np.r_[rng.uniform(0.05, MAX_OPACITY, n), np.full(stack, 0.95)]
    log_scales = np.r_[rng.uniform(math.log(0.01), math.log(0.2), (n, 3)),
                       np.log(rng.uniform(0.08, 0.12, (stack, 3)))]
    cam = t(np.c_[xy, z])
    means = (cam - w2c[:3, 3]) @ w2c[:3, :3]  # world = R^T (camera - t)
    sh = t(rng.normal(size=(n + stack, 16, 3)) * 0.3)
    op = t(opac)
    quats = t(rng.normal(size=(n + stack, 4)))
    g = Gaussians(means, t(log_scales), quats, torch.log(op / (1 - op)),
                  sh[:, :1].contiguous(), sh[:, 1:].contiguous())
    return g, w2c, t(PK)


def _unclamped(g, w2c, k, width=PW, height=PH):
    """[N] bool: the Jacobian's x/z and y/z clamp (1.3x the field of view) is inactive for
    each Gaussian (or it is behind the near plane and culled anyway). The scene must hold
    both kinds so that the parity covers the clamp."""
    p = g.means @ w2c[:3, :3].T + w2c[:3, 3]
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    mx, my = 0.15 * width / fx, 0.15 * height / fy
    u, v = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    inside = ((u > -((cx + 0.5) / fx + mx)) & (u < (width - cx - 0.5) / fx + mx)
              & (v > -((cy + 0.5) / fy + my)) & (v < (height - cy - 0.5) / fy + my))
    return inside | (p[:, 2] <= NEAR)


def _gsplat_project(gt, g, w2c, k, width=PW, height=PH):
    """gsplat's pure-PyTorch projection of `g` (its covariance from quaternion and scale):
    (3-D covariances [N, 3, 3], radii [N, 2] int, means2d [N, 2] in gsplat's pixels,
    depths [N], conics [N, 3])."""
    covars, _ = gt._quat_scale_to_covar_preci(g.quats, torch.exp(g.log_scales),
                                              compute_preci=False)
    radii, means2d, depths, conics, _ = gt._fully_fused_projection(
        g.means, covars, w2c[None], _gsplat_k(k)[None], width, height, eps2d=EPS2D,
        near_plane=NEAR)
    return covars, radii[0], means2d[0], depths[0], conics[0]


def _nerfacc_on_the_cpu():
    """The two nerfacc calls `gsplat.cuda._torch_impl.accumulate` makes, in plain PyTorch
    (nerfacc's packed scans are CUDA kernels): per ray (intersections grouped by ray, front to
    back) the exclusive transmittance, weights = alpha * transmittance, and their sums."""
    m = types.ModuleType("nerfacc")

    def render_weight_from_alpha(alphas, ray_indices, n_rays):
        counts = torch.bincount(ray_indices, minlength=n_rays)
        pos = torch.arange(len(alphas)) - (torch.cumsum(counts, 0) - counts)[ray_indices]
        one_minus = alphas.new_ones(n_rays, int(counts.max()) + 1)
        one_minus[ray_indices, pos + 1] = 1 - alphas
        trans = torch.cumprod(one_minus, 1)[ray_indices, pos]
        return trans * alphas, trans

    def accumulate_along_rays(weights, values, ray_indices, n_rays):
        src = weights[:, None] if values is None else weights[:, None] * values
        return src.new_zeros(n_rays, src.shape[-1]).index_add_(0, ray_indices, src)

    m.render_weight_from_alpha = render_weight_from_alpha
    m.accumulate_along_rays = accumulate_along_rays
    return m


def _gsplat_pixel_intersections(means2d, conics, opacities, offsets, flatten_ids, width, height):
    """gsplat's `rasterize_to_indices_in_range` (a CUDA kernel, RasterizeToIndices3DGS.cu) for
    one image, all batches, transcribed: for every pixel (centre (j + 0.5, i + 0.5)), its tile's
    Gaussians front to back, alpha = min(0.999, o exp(-sigma)), skipped where sigma < 0 or
    alpha < 1/255, up to (excluding) the first whose next transmittance is <= 1e-4.
    -> (gaussian ids [P], pixel ids [P], pixel done [H * W] bool), by pixel id."""
    th, tw = offsets.shape
    ends = torch.cat([offsets.flatten()[1:].long(), torch.tensor([len(flatten_ids)])])
    ys, xs = torch.meshgrid(torch.arange(TILE), torch.arange(TILE), indexing="ij")
    gids, pids = [], []
    done = torch.zeros(height * width, dtype=torch.bool)
    for tile, (lo, hi) in enumerate(zip(offsets.flatten().tolist(), ends.tolist())):
        if hi <= lo:
            continue
        i, j = (tile // tw * TILE + ys).flatten(), (tile % tw * TILE + xs).flatten()
        i, j = i[(i < height) & (j < width)], j[(i < height) & (j < width)]
        g = flatten_ids[lo:hi].long()
        dx = means2d[g, 0][None] - (j[:, None] + 0.5)
        dy = means2d[g, 1][None] - (i[:, None] + 0.5)
        c = conics[g]
        sigma = 0.5 * (c[:, 0] * dx * dx + c[:, 2] * dy * dy) + c[:, 1] * dx * dy
        alpha = torch.clamp_max(opacities[g] * torch.exp(-sigma), 0.999)
        use = (sigma >= 0) & (alpha >= 1.0 / 255.0)
        next_t = torch.cumprod(torch.where(use, 1 - alpha, torch.ones_like(alpha)), 1)
        stop = use & (next_t <= 1e-4)  # transmittance only falls: all after the first stop too
        use &= ~stop
        done[i * width + j] = stop.any(1)
        p, q = torch.nonzero(use, as_tuple=True)  # row-major: by pixel, then front to back
        gids.append(g[q])
        pids.append((i * width + j)[p])
    gids, pids = torch.cat(gids), torch.cat(pids)
    order = torch.argsort(pids, stable=True)  # by pixel id, as the kernel writes them
    return gids[order], pids[order], done


def _gsplat_render(gt, g, w2c, k, degree, width=PW, height=PH):
    """gsplat's `rasterization(..., packed=False, render_mode="RGB+D", rasterize_mode="classic")`
    from its pure-PyTorch pieces: projection, SH colour (+0.5, clamped at 0), `_isect_tiles`,
    `_isect_offset_encode`, the per-pixel intersections (`_gsplat_pixel_intersections`) and
    `accumulate` (its nerfacc calls replaced by `_nerfacc_on_the_cpu`): the images (colour
    [H, W, 3], depth, transmittance, pixel done [H, W]), the intersections (gids, pids [P]) and
    the projected Gaussians (means2d, conics, colours, depths, tiles_per_gauss)."""
    _, radii, means2d, depths, conics = _gsplat_project(gt, g, w2c, k, width, height)
    centre = -w2c[:3, :3].T @ w2c[:3, 3]
    colours = torch.clamp_min(gt._spherical_harmonics(degree, g.means - centre, g.sh) + 0.5, 0.0)
    tw, th = math.ceil(width / TILE), math.ceil(height / TILE)
    per_gauss, isect_ids, flatten_ids = gt._isect_tiles(means2d[None], radii[None], depths[None],
                                                        TILE, tw, th)
    offsets = gt._isect_offset_encode(isect_ids, 1, tw, th)[0]
    opac = torch.sigmoid(g.opacity_logits)
    gids, pids, done = _gsplat_pixel_intersections(means2d, conics, opac, offsets, flatten_ids,
                                                   width, height)
    saved = sys.modules.get("nerfacc")
    sys.modules["nerfacc"] = _nerfacc_on_the_cpu()
    try:
        out, alpha = gt.accumulate(means2d[None], conics[None], opac[None],
                                   torch.cat([colours, depths[:, None]], 1)[None], gids, pids,
                                   torch.zeros_like(gids), width, height)
    finally:
        if saved is None:
            del sys.modules["nerfacc"]
        else:
            sys.modules["nerfacc"] = saved
    return {"colour": out[0, ..., :3], "depth": out[0, ..., 3],
            "transmittance": 1 - alpha[0, ..., 0], "done": done.reshape(height, width),
            "tiles_per_gauss": per_gauss[0], "gids": gids, "pids": pids, "means2d": means2d,
            "conics": conics, "colours": colours, "depths": depths}


# the largest differences allowed: means2d in pixels, the rest relative to the quantity's largest
# entry (measured, float64: 0 / 4.4e-16 / 1.4e-14 px / 7.3e-15;
# float32: 0 / 2.4e-7 / 7.6e-6 px / 2.8e-6)
PROJECTION_TOL = {
    torch.float64: {"covariance": 1e-14, "sh": 1e-14, "means2d": 1e-12, "conic": 1e-13},
    torch.float32: {"covariance": 1e-6, "sh": 1e-6, "means2d": 2e-5, "conic": 1e-5}}


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_projection_matches_gsplats_pytorch_reference(dtype):
    """Our covariances, SH colours and EWA projection against gsplat 1.5.3's pure-PyTorch
    `_quat_scale_to_covar_preci`, `_spherical_harmonics` and `_fully_fused_projection` (pinhole)
    on the same Gaussians. Conventions: gsplat's pixel centres are ours + 0.5 (its principal
    point is shifted by half a pixel, as in `gsplat_path`); both add eps2d to the 2-D
    covariance's diagonal before inverting it; both take w2c = [R | t] (world to camera, OpenCV
    axes). Equal: means2d (+0.5), depths, conics and the near-plane culling, wherever the
    Jacobian's field-of-view clamp is inactive (its window differs by half a pixel: see
    test_jacobian_clamp_window_is_gsplats; where it is active ours equals gsplat given ours'
    principal point). Different by design: the screen radius (ours sqrt(largest eigenvalue) x
    min(3, sqrt(2 ln(255 opacity))), a circle; gsplat's reference ceil(3.33 sqrt(cov_xx)),
    ceil(3.33 sqrt(cov_yy)), a box), so the off-screen culling is compared where it matters: a
    Gaussian drawn by one and not the other never reaches alpha 1/255 at a pixel centre, or
    only beyond ours' 3-sigma cut."""
    gt = _gsplat_torch_impl()
    tol = PROJECTION_TOL[dtype]
    g, w2c, k = _parity_scene(dtype)
    covars, radii, means2d, depths, conics = _gsplat_project(gt, g, w2c, k)
    covs = covariances(g.log_scales, g.quats)
    assert (covs - covars).abs().max() <= tol["covariance"] * covars.abs().max()

    centre = -w2c[:3, :3].T @ w2c[:3, 3]
    dirs = torch.nn.functional.normalize(g.means - centre, dim=-1)
    ref = torch.clamp_min(gt._spherical_harmonics(3, g.means - centre, g.sh) + 0.5, 0.0)
    assert (sh_colours(g.sh, dirs, 3) - ref).abs().max() <= tol["sh"] * ref.abs().max()

    ours = rasterize(g, w2c, k, PW, PH, 3, RasterSettings(eps2d=EPS2D, near_plane=NEAR))
    ids = ours["ids"]
    assert torch.equal(ids, torch.nonzero(depths > NEAR).squeeze(1))  # the near-plane culling
    assert not radii[depths <= NEAR].any() and len(ids) < g.n  # some are behind the near plane
    m2, con, dep, lam, ok = project(g.means[ids], covs[ids], w2c, k, PW, PH, EPS2D)
    assert ok.all()
    assert torch.allclose(m2 + GSPLAT_PIXEL_SHIFT, means2d[ids], rtol=0, atol=tol["means2d"])
    assert torch.allclose(ours["means2d"], m2)
    assert torch.equal(dep, depths[ids])
    free = _unclamped(g, w2c, k)[ids]
    assert free.sum() > 100 and (~free).sum() > 10
    scale = conics[ids].abs().amax(-1, keepdim=True)
    # with the Jacobian clamp inactive and active alike (the same window as gsplat's)
    assert ((con - conics[ids]).abs() / scale).max() <= tol["conic"]

    # off-screen culling: ours draws what bin_tiles bins, gsplat what _isect_tiles does
    tiles, gids = bin_tiles(m2, ours["radii"], dep, PW, PH, TILE)
    ours_drawn = torch.zeros(g.n, dtype=torch.bool)
    ours_drawn[ids[gids]] = True
    theirs_drawn = (radii > 0).all(-1) & (depths > NEAR)
    ys, xs = torch.meshgrid(torch.arange(PH), torch.arange(PW), indexing="ij")
    dx = means2d[ids, 0, None] - (xs.flatten() + 0.5).to(dtype)
    dy = means2d[ids, 1, None] - (ys.flatten() + 0.5).to(dtype)
    c = conics[ids]
    sigma = 0.5 * (c[:, :1] * dx * dx + c[:, 2:] * dy * dy) + c[:, 1:2] * dx * dy
    opac = torch.sigmoid(g.opacity_logits)
    peak = torch.zeros(g.n, dtype=dtype)
    peak[ids] = (opac[ids, None] * torch.exp(-sigma)).amax(1)  # highest alpha at a pixel
    assert ours_drawn.sum() > 100 and theirs_drawn.sum() > 100
    ours_only, theirs_only = ours_drawn & ~theirs_drawn, theirs_drawn & ~ours_drawn
    assert (peak[ours_only] < ALPHA_MIN).all()
    # ours culls a Gaussian when no pixel centre lies within min(3, sqrt(2 ln(255 o))) sigma
    reach = torch.clamp_min(opac * math.exp(-4.5), ALPHA_MIN)  # alpha at ours' cut
    assert (peak[theirs_only] <= reach[theirs_only]).all()


# relative to the largest colour / 1 / the largest depth (measured at the pixels where no
# difference by design applies, float64: 3.8e-15 / 3.9e-15 / 1.6e-14;
# float32: 1.1e-6 / 1.2e-6 / 6.1e-6)
RASTER_TOL = {torch.float64: 1e-13, torch.float32: 1e-5}


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_rasterisation_matches_gsplats_pytorch_reference(dtype):
    """Our rasterised colour, alpha-weighted depth and transmittance (1 - alpha) against
    gsplat's pure-PyTorch pipeline (`_gsplat_render`: its projection, SH, tile intersection and
    `accumulate`, with the per-pixel intersection kernel transcribed) on the same Gaussians,
    SH degree 3, 8-pixel tiles, eps2d 0.3, near plane 0.01 (our `RasterSettings` set to gsplat's).
    Equal, up to rounding, at every
    pixel except where a difference by design applies:
    - alpha clamp: ours 0.99, gsplat 0.999 (no knob in RasterSettings); opacities here stay
      <= 0.98, so neither clamp is reached;
    - the 1/255 alpha threshold: the same in both (ours on log-alpha, before the clamp);
    - saturation: gsplat stops a pixel before the Gaussian that would take its transmittance
      to <= 1e-4 (and leaves that one out); ours composites on, in passes, until every pixel
      of a tile is below 1e-4. At such ("done") pixels the two differ by at most gsplat's
      remaining transmittance T (colour: T x the largest colour, depth: T x the largest depth);
    - the radius: ours cuts a Gaussian at min(3, sqrt(2 ln(255 opacity))) sigma (the 3-sigma
      cap binds for opacity > e^4.5 / 255 = 0.35), gsplat's reference at 3.33 sigma (its CUDA
      kernel at min(3.33, sqrt(2 ln(255 opacity))) sigma); only tiles outside ours' cut are
      affected. At pixels where gsplat composites a Gaussian whose tile ours did not bin, the
      two differ by at most the sum of those alphas (times the largest colour / depth)."""
    gt = _gsplat_torch_impl()
    tol = RASTER_TOL[dtype]
    g, w2c, k = _parity_scene(dtype)
    ours = rasterize(g, w2c, k, PW, PH, 3, RasterSettings(tile_size=TILE, eps2d=EPS2D,
                                                          near_plane=NEAR))
    ref = _gsplat_render(gt, g, w2c, k, 3)
    trans, done, gids, pids = ref["transmittance"], ref["done"], ref["gids"], ref["pids"]
    assert done.any() and (ref["tiles_per_gauss"] > 0).sum() > 100

    # the (Gaussian, pixel) pairs gsplat composites in tiles where ours did not bin the Gaussian
    tiles, ours_gids = bin_tiles(ours["means2d"], ours["radii"], ref["depths"][ours["ids"]], PW,
                                 PH, TILE)
    binned = set(zip(tiles.tolist(), ours["ids"][ours_gids].tolist()))
    pix_tile = pids // PW // TILE * math.ceil(PW / TILE) + pids % PW // TILE
    left_out = torch.tensor([p not in binned for p in zip(pix_tile.tolist(), gids.tolist())])
    m2, con = ref["means2d"][gids], ref["conics"][gids]
    dx, dy = m2[:, 0] - (pids % PW + 0.5).to(dtype), m2[:, 1] - (pids // PW + 0.5).to(dtype)
    sigma = 0.5 * (con[:, 0] * dx * dx + con[:, 2] * dy * dy) + con[:, 1] * dx * dy
    opac = torch.sigmoid(g.opacity_logits)
    alpha = opac[gids] * torch.exp(-sigma)
    cut = torch.zeros(PH * PW, dtype=dtype).index_add_(0, pids[left_out], alpha[left_out])
    assert left_out.any() and (opac[gids[left_out]] > math.exp(4.5) / 255).all()

    bound = cut.reshape(PH, PW) + torch.where(done, trans, torch.zeros_like(trans))
    exact = bound == 0
    assert exact.float().mean() > 0.95
    scales = {"colour": float(ref["colours"][ours["ids"]].max()), "transmittance": 1.0,
              "depth": float(ref["depths"][ours["ids"]].max())}
    for name, scale in scales.items():
        diff = (ours[name] - ref[name]).abs()
        diff = diff.amax(-1) if diff.ndim == 3 else diff
        assert diff[exact].max() <= tol * scale, name
        assert (diff <= (bound + tol) * scale).all(), name


def test_jacobian_clamp_window_is_gsplats():
    """`raster.project` clamps the Jacobian's x/z to the image's window widened by 0.3 tan on
    each side, with the image spanning [-0.5, W - 0.5] in our pixel coordinates (centres at
    (i, j)); gsplat's formula with its cx = ours + 0.5 is the same window. A Gaussian beyond
    the 1.3x field of view must get gsplat's 2-D covariance (it was half a pixel off)."""
    gt = _gsplat_torch_impl()
    k = torch.tensor(PK, dtype=torch.float64)
    mean = torch.tensor([[-0.5 * 2.0, 0.0, 2.0]], dtype=torch.float64)  # x/z = -0.5 < -0.48
    cov = torch.diag(torch.tensor([0.04, 0.01, 0.02], dtype=torch.float64))[None]
    m2, con, _, _, _ = project(mean, cov, torch.eye(4, dtype=torch.float64), k, PW, PH, EPS2D)
    _, m2g, _, cong, _ = gt._fully_fused_projection(
        mean, cov, torch.eye(4, dtype=torch.float64)[None], _gsplat_k(k)[None], PW, PH,
        eps2d=EPS2D, near_plane=NEAR)[:5]
    assert torch.allclose(m2 + GSPLAT_PIXEL_SHIFT, m2g[0], atol=1e-12)
    assert torch.allclose(con, cong[0], rtol=1e-9, atol=0), (con, cong)


def test_importing_gsplat_builds_nothing():
    """`import gsplat` (what the parity tests need) loads no CUDA backend: gsplat JIT-compiles
    its extension only when a CUDA function is first called (gsplat.cuda._backend), which
    the CPU parity tests never do (a CUDA toolkit on the machine would start a build)."""
    import subprocess

    _gsplat_torch_impl()
    code = ("import sys, time; t = time.time(); import gsplat, gsplat.cuda._torch_impl; "
            "print('gsplat.cuda._backend' in sys.modules, round(time.time() - t, 2))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded, seconds = res.stdout.split()
    assert loaded == "False", res.stdout + res.stderr
    assert "CUDA" not in res.stdout + res.stderr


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
