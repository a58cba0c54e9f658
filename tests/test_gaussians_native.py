"""The compiled CPU rasteriser (`backends.gaussians.native`) against the plain-PyTorch
reference (`raster.rasterize`): the same images and the same gradients on random scenes
with Gaussians behind the camera, outside the field of view (the clamped Jacobian), partly
and wholly off-screen, saturating tiles (the early stop) and SH bands below the model's;
and the one-warning fallback where the library cannot be built."""
import os
import subprocess
import sys

import pytest

torch = pytest.importorskip("torch")

from backends.gaussians import native  # noqa: E402
from backends.gaussians.model import Gaussians  # noqa: E402
from backends.gaussians.raster import RasterSettings, rasterize  # noqa: E402

needs_native = pytest.mark.skipif(not native.available(warn=False),
                                  reason="the compiled rasteriser cannot be built here")
W, H = 96, 72
K = torch.tensor([[80.0, 0, 47.5], [0, 80.0, 35.5], [0, 0, 1]])


def random_scene(n: int, seed: int, degree: int = 3, opaque: bool = False) -> Gaussians:
    """n Gaussians: most in front of the camera, 10 % behind it, 15 % far outside the field
    of view at the side (their Jacobian is clamped), anisotropic and rotated."""
    gen = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=gen)  # noqa: E731
    means = r(n, 3) * torch.tensor([0.8, 0.6, 0.4]) + torch.tensor([0.0, 0.0, 2.5])
    means[: n // 10, 2] = -1.0
    side = slice(n // 10, n // 4)
    means[side, 0] = 2.5 * means[side, 2] * torch.sign(r(n // 4 - n // 10))
    log_scales = torch.log(torch.rand(n, 3, generator=gen) * 0.12 + 0.004)
    logits = r(n) * 2 + (4.0 if opaque else 0.0)
    return Gaussians(means, log_scales, r(n, 4), logits, r(n, 1, 3) * 0.6,
                     r(n, (degree + 1) ** 2 - 1, 3) * 0.2)


def camera(seed: int) -> torch.Tensor:
    """A camera a little off the origin and turned a little (w2c)."""
    gen = torch.Generator().manual_seed(seed + 100)
    a = torch.randn(3, generator=gen) * 0.1
    w = torch.tensor([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    w2c = torch.eye(4)
    w2c[:3, :3] = torch.linalg.matrix_exp(w)
    w2c[:3, 3] = torch.randn(3, generator=gen) * 0.1
    return w2c


def render_both(g: Gaussians, w2c, degree: int, settings: RasterSettings, seed: int,
                reference_dtype=torch.float32):
    """(outputs, model gradients, means2d gradient) of the reference (in `reference_dtype`)
    and the compiled rasteriser for the same random linear loss of colour, depth and
    transmittance."""
    gen = torch.Generator().manual_seed(seed + 7)
    weights = torch.randn(H, W, 5, generator=gen)
    results = []
    for fn, dtype in ((rasterize, reference_dtype), (native.rasterize_native, torch.float32)):
        gg = Gaussians(**{k: v.to(dtype).clone().requires_grad_(True)
                          for k, v in g.tensors().items()})
        out = fn(gg, w2c.to(dtype), K.to(dtype), W, H, degree, settings)
        out["means2d"].retain_grad()
        img = torch.cat([out["colour"], out["depth"][..., None],
                         out["transmittance"][..., None]], -1)
        (img * weights.to(dtype)).sum().backward()
        grads = {k: v.grad for k, v in gg.tensors().items()}
        results.append((out, grads, out["means2d"].grad))
    return results


def assert_close_rel(a, b, rtol, what):
    a, b = a.double(), b.double()
    scale = float(a.abs().max().clamp_min(1e-12))
    err = float((a - b).abs().max())
    assert err <= rtol * scale, f"{what}: max |diff| {err:.3g} > {rtol} x {scale:.3g}"


def test_the_compiled_rasteriser_builds_where_there_is_a_compiler():
    """With a C++ compiler on PATH a failed build is our bug, not the machine's: no skip."""
    if native.compiler() is None:
        pytest.skip("no C++ compiler here")
    assert native.available(warn=False), native._load()[1]


@needs_native
@pytest.mark.parametrize("seed,degree,tile,chunk,opaque", [
    (0, 3, 8, 32, False),
    (1, 1, 8, 32, True),  # saturating tiles: the early stop at a pass boundary
    (2, 3, 16, 4, True),  # many short passes
    (3, 0, 32, 32, False),
])
def test_native_matches_the_reference_images_and_gradients(seed, degree, tile, chunk, opaque):
    """At the default 8-pixel tile against the float32 reference; at 16 and 32 against the
    reference in float64: the reference expands each log-alpha around its tile's centre, and
    in float32 that rounding grows with the tile (4e-5 of the quaternion gradients at 32
    pixels, where the compiled path, which does not expand, stays within 6e-6 of float64)."""
    g = random_scene(2500, seed, degree=3, opaque=opaque)
    settings = RasterSettings(tile_size=tile, chunk=chunk, threads=2)
    dtype = torch.float32 if tile == 8 else torch.float64
    (ref, ref_g, ref_m2), (nat, nat_g, nat_m2) = render_both(g, camera(seed), degree, settings,
                                                             seed, dtype)
    assert torch.equal(ref["ids"], nat["ids"])
    assert torch.allclose(ref["radii"].float(), nat["radii"], atol=1e-4, rtol=1e-5)
    assert float((ref["radii"] > 0).float().mean()) > 0.3
    tol = 1e-5 if tile == 8 else 2e-5
    for k, t in (("colour", 1e-5), ("transmittance", 1e-5), ("depth", 3e-5)):  # depth ~2.5
        err = float((ref[k].detach().double() - nat[k].detach().double()).abs().max())
        assert err <= t, (k, err)
    if opaque:
        assert float((nat["transmittance"] < 1e-3).float().mean()) > 0.2  # tiles did saturate
    for k in ref_g:
        assert_close_rel(ref_g[k], nat_g[k], tol, f"d loss / d {k}")
    assert_close_rel(ref_m2, nat_m2, tol, "d loss / d means2d")


@needs_native
@pytest.mark.parametrize("tile", [8, 16])
def test_native_binning_is_the_reference_pairs_in_the_same_order(tile):
    """Every (tile, Gaussian) pair the reference bins, in its order (tile, then depth, ties in
    index order): Gaussians of radius 0, partly and wholly off-screen, and many equal
    depths (the depth sort must be stable)."""
    from backends.gaussians.raster import bin_tiles

    gen = torch.Generator().manual_seed(tile)
    n = 3000
    means2d = torch.rand(n, 2, generator=gen) * torch.tensor([W + 60.0, H + 60.0]) - 30.0
    radii = torch.rand(n, generator=gen) * 12.0
    radii[::7] = 0.0
    depths = 0.2 + torch.rand(n, generator=gen) * 10.0
    depths[::3] = torch.randint(1, 40, (len(depths[::3]),), generator=gen).float() * 0.25  # ties
    depths[1::3] = 1.0 + torch.rand(len(depths[1::3]), generator=gen) * 1e-4  # low bits differ
    tiles, ids = bin_tiles(means2d, radii, depths, W, H, tile)
    offsets, gids = native.bin_tiles_native(means2d, radii, depths, W, H, tile)
    assert torch.equal(gids, ids)
    counts = torch.bincount(tiles, minlength=len(offsets) - 1)
    assert torch.equal(offsets, torch.cat([torch.zeros(1, dtype=torch.int64),
                                           torch.cumsum(counts, 0)]))
    assert int(torch.bincount(ids).max()) > 1  # one spanning several tiles is in each


@needs_native
def test_native_sees_nothing_when_everything_is_behind_or_off_screen():
    g = random_scene(300, 5)
    g.means[:, 2] = -1.0 - g.means[:, 2].abs()
    out = native.rasterize_native(g, torch.eye(4), K, W, H, 3, RasterSettings(threads=2))
    assert torch.all(out["transmittance"] == 1) and torch.all(out["colour"] == 0)
    g = random_scene(300, 6)
    g.means[:, 0] += 50.0  # far to the side, in front
    out = native.rasterize_native(g, torch.eye(4), K, W, H, 3, RasterSettings(threads=2))
    assert torch.all(out["transmittance"] == 1)


@needs_native
def test_native_threads_give_the_same_image_and_reproducible_gradients():
    """Any thread count gives the same image; with two threads the gradients are the same
    from run to run (each thread's tiles are fixed), so a fit is reproducible."""
    g = random_scene(2000, 8)
    one = native.rasterize_native(g, camera(8), K, W, H, 3, RasterSettings(threads=1))
    two = native.rasterize_native(g, camera(8), K, W, H, 3, RasterSettings(threads=2))
    assert torch.equal(one["colour"], two["colour"])
    runs = [render_both(g, camera(8), 3, RasterSettings(threads=2), 8)[1][1] for _ in range(3)]
    for k in runs[0]:
        assert torch.equal(runs[0][k], runs[1][k]) and torch.equal(runs[0][k], runs[2][k]), k


def test_a_library_that_cannot_be_built_falls_back_with_one_warning_line(tmp_path):
    """A broken compiler: the `auto` rasteriser is the reference, said in one line on
    stderr (once however often it is asked for), and rendering works."""
    code = ("import torch\n"
            "from backends.gaussians.gsplat_path import rasterizer, rasteriser_name\n"
            "fns = [rasterizer('auto', 'cpu') for _ in range(3)]\n"
            "print(rasteriser_name(fns[0]), rasteriser_name(fns[2]))\n")
    env = {**os.environ, "CXX": "/bin/false", "UGNA_NATIVE_DIR": str(tmp_path / "native")}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["torch", "torch"]
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "compiled rasteriser unavailable" in lines[0], res.stderr
    assert not list((tmp_path / "native").rglob("*.so"))  # nothing half-built left behind
