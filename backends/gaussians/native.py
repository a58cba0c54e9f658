"""The compiled CPU rasteriser (`csrc/raster.cpp`): build, load, and its autograd wrapper.

`rasterize_native` computes what `raster.rasterize` (the plain-PyTorch reference) computes,
with the projection and SH colours, the depth sort and tile binning, and the compositing
(each forward and backward, as torch autograd Functions) in C++, the per-Gaussian and
per-tile loops in threads. The library is plain C ABI
loaded with ctypes: it needs a C++17 compiler (``$CXX``, else g++ / c++), no torch headers,
and builds in seconds, once per source / flags / compiler, into ``$UGNA_NATIVE_DIR`` (else
``~/.cache/ugna-native``); `tools/setup.sh` builds it. Where it cannot be built or loaded
the caller falls back to the reference with one warning line (`available`).

The x86 build targets AVX2 + FMA where this CPU has them (the build key holds the flags, so
a CPU without them gets its own portable build), never ``-march=native``.
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import torch
from torch import Tensor

from backends.gaussians.model import Gaussians
from backends.gaussians.raster import MAX_PASS_GROWTH, RasterSettings, splat

SOURCE = Path(__file__).with_name("csrc") / "raster.cpp"
ABI_VERSION = 3
BASE_FLAGS = ("-O3", "-std=c++17", "-fPIC", "-shared", "-pthread", "-fopenmp-simd",
              "-fno-math-errno")
MAX_TILE = 32

_warned = False


def compiler() -> str | None:
    """The C++ compiler: ``$CXX``, else g++, else c++ on PATH (None: none found)."""
    for name in (os.environ.get("CXX"), "g++", "c++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def isa_flags() -> tuple[str, ...]:
    """-mavx2 -mfma where this CPU has AVX2 and FMA (x86-64), else nothing."""
    from backends.common.runtime import cpu_identity

    flags = set(cpu_identity()[1].split())
    return ("-mavx2", "-mfma") if {"avx2", "fma"} <= flags else ()


def build_dir() -> Path:
    return Path(os.environ.get("UGNA_NATIVE_DIR") or Path.home() / ".cache" / "ugna-native")


def library_path(cxx: str) -> Path:
    """Where this source built with this compiler and these flags lives."""
    version = subprocess.run([cxx, "--version"], capture_output=True, text=True).stdout
    key = hashlib.sha256("\0".join([SOURCE.read_text(), version, *BASE_FLAGS, *isa_flags()])
                         .encode()).hexdigest()[:16]
    return build_dir() / key / "libugna_gs.so"


def build(verbose: bool = False) -> Path:
    """Compile the library if it is not built yet (atomically: a temporary file renamed into
    place), and return its path. Raises RuntimeError with the compiler's message."""
    cxx = compiler()
    if cxx is None:
        raise RuntimeError("no C++ compiler found (set CXX, or install g++)")
    out = library_path(cxx)
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out.parent)
    os.close(fd)
    cmd = [cxx, *BASE_FLAGS, *isa_flags(), str(SOURCE), "-o", tmp]
    if verbose:
        print(" ".join(cmd), flush=True)
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        os.unlink(tmp)
        tail = (res.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"{Path(cxx).name} failed on {SOURCE.name}: {tail}")
    os.replace(tmp, out)
    return out


@functools.cache
def _load() -> tuple[ctypes.CDLL | None, str]:
    """(the loaded library, "") or (None, why not); built on first use."""
    if os.environ.get("UGNA_NATIVE", "1") == "0":
        return None, "disabled by UGNA_NATIVE=0"
    try:
        lib = ctypes.CDLL(str(build()))
    except (OSError, RuntimeError, subprocess.SubprocessError) as e:
        return None, str(e)
    if lib.ugna_gs_abi_version() != ABI_VERSION:
        return None, f"stale library (ABI {lib.ugna_gs_abi_version()}, want {ABI_VERSION})"
    p, i, i64 = ctypes.c_void_p, ctypes.c_int, ctypes.c_int64
    lib.ugna_gs_bin.argtypes = [i64, p, p, i, i, p, p]
    lib.ugna_gs_rects.argtypes = [i64, p, p, p, i, i, i, p, p, p]
    lib.ugna_gs_rects.restype = i64
    lib.ugna_gs_forward.argtypes = [i, i, i, i, i, i64, p, p, p, p, p, p, i]
    lib.ugna_gs_backward.argtypes = [i, i, i, i64, p, p, p, p, p, p, p, p, p, i]
    f = ctypes.c_float
    lib.ugna_gs_project.argtypes = [i64, p, p, p, p, p, p, i, i, p, p, i, i, f, p, p, p, p, p, p,
                                    i]
    lib.ugna_gs_project_backward.argtypes = [i64, p, p, p, p, p, p, i, i, p, p, i, i, f, p, p, p,
                                             p, p, p, p, p, p, i]
    return lib, ""


def available(warn: bool = True) -> bool:
    """Whether the compiled rasteriser runs here; if not, one warning line (once per
    process) saying why and that the PyTorch reference is used instead."""
    global _warned
    lib, why = _load()
    if lib is None and warn and not _warned:
        _warned = True
        print(f"ugna: gaussians: compiled rasteriser unavailable ({why}); using the "
              "plain-PyTorch rasteriser (slower)", file=sys.stderr, flush=True)
    return lib is not None


def _ptr(t: Tensor) -> int:
    return t.data_ptr()


@torch.no_grad()
def bin_tiles_native(means2d: Tensor, radii: Tensor, depths: Tensor, width: int, height: int,
                     tile: int) -> tuple[Tensor, Tensor]:
    """(offsets [T + 1], Gaussian index [P]): tile t's Gaussians, front to back, are
    gids[offsets[t]:offsets[t + 1]] (the pairs `raster.bin_tiles` returns, as a CSR)."""
    lib = _load()[0]
    means2d, radii, depths = (x.detach().float().contiguous() for x in (means2d, radii, depths))
    m = len(radii)
    ntx, nty = -(-width // tile), -(-height // tile)
    order = torch.empty(m, dtype=torch.int64)
    rect = torch.empty(m, 4, dtype=torch.int64)
    total = ctypes.c_int64(0)
    n = lib.ugna_gs_rects(m, _ptr(means2d), _ptr(radii), _ptr(depths), width, height, tile,
                          _ptr(order), _ptr(rect), ctypes.byref(total))
    offsets = torch.empty(ntx * nty + 1, dtype=torch.int64)
    gids = torch.empty(total.value, dtype=torch.int64)
    lib.ugna_gs_bin(n, _ptr(order), _ptr(rect), ntx * nty, ntx, _ptr(offsets), _ptr(gids))
    return offsets, gids


class _Project(torch.autograd.Function):
    """Model tensors + visible ids -> (means2d, conics, depths, colours, lam_max, ok): the
    reference's `project` and `sh_colours` (`raster.project_gaussians`) in C++."""

    @staticmethod
    def forward(ctx, means, log_scales, quats, sh_dc, sh_rest, ids, w2c, K, width, height,
                degree, eps2d, threads):
        lib = _load()[0]
        t = [x.detach().contiguous() for x in (means, log_scales, quats, sh_dc, sh_rest)]
        cam = (w2c.detach().float().contiguous(), K.detach().float().contiguous())
        n, n_rest = len(ids), sh_rest.shape[1]
        means2d, conics = torch.empty(n, 2), torch.empty(n, 3)
        depths, colours, lam = torch.empty(n), torch.empty(n, 3), torch.empty(n)
        ok = torch.empty(n, dtype=torch.uint8)
        lib.ugna_gs_project(n, _ptr(ids), *map(_ptr, t), n_rest, degree, *map(_ptr, cam),
                            width, height, eps2d, _ptr(means2d), _ptr(conics), _ptr(depths),
                            _ptr(colours), _ptr(lam), _ptr(ok), threads)
        ctx.save_for_backward(*t, ids, *cam)
        ctx.args = (n_rest, degree, width, height, eps2d, threads)
        ctx.mark_non_differentiable(lam, ok)
        return means2d, conics, depths, colours, lam, ok.bool()

    @staticmethod
    def backward(ctx, g_means2d, g_conics, g_depths, g_colours, _g_lam, _g_ok):
        lib = _load()[0]
        means, log_scales, quats, sh_dc, sh_rest, ids, w2c, K = ctx.saved_tensors
        n_rest, degree, width, height, eps2d, threads = ctx.args
        n = len(ids)
        grads_in = [torch.zeros(n, d) if g is None else g.contiguous()
                    for g, d in ((g_means2d, 2), (g_conics, 3), (g_depths, 1), (g_colours, 3))]
        grads_in[2] = grads_in[2].reshape(n)
        out = [torch.zeros_like(x) for x in (means, log_scales, quats, sh_dc, sh_rest)]
        lib.ugna_gs_project_backward(n, _ptr(ids), _ptr(means), _ptr(log_scales), _ptr(quats),
                                     _ptr(sh_dc), _ptr(sh_rest), n_rest, degree, _ptr(w2c),
                                     _ptr(K), width, height, eps2d, *map(_ptr, grads_in),
                                     *map(_ptr, out), threads)
        return (*out, None, None, None, None, None, None, None, None)


def project_native(g: Gaussians, ids: Tensor, w2c: Tensor, K: Tensor, width: int, height: int,
                   degree: int, eps2d: float, threads: int = 1):
    """`raster.project_gaussians` in C++ (same arguments and results)."""
    means2d, conics, depths, colours, lam, ok = _Project.apply(
        g.means, g.log_scales, g.quats, g.sh_dc, g.sh_rest, ids.contiguous(), w2c, K, width,
        height, degree, eps2d, threads)
    return means2d, conics, depths, colours, lam, ok


class _Composite(torch.autograd.Function):
    """Features [M, 10] -> (colour and alpha-weighted depth [H, W, 4], transmittance [H, W])."""

    @staticmethod
    def forward(ctx, feats, offsets, gids, width, height, tile, chunk, threads):
        lib = _load()[0]
        feats = feats.contiguous()
        n_tiles = len(offsets) - 1
        rgbd = torch.empty(height, width, 4)
        trans = torch.empty(height, width)
        n_done = torch.empty(n_tiles, dtype=torch.int64)
        lib.ugna_gs_forward(width, height, tile, chunk, MAX_PASS_GROWTH, len(feats),
                            _ptr(feats), _ptr(offsets), _ptr(gids), _ptr(rgbd), _ptr(trans),
                            _ptr(n_done), threads)
        ctx.save_for_backward(feats, offsets, gids, n_done, rgbd, trans)
        ctx.shape = (width, height, tile, threads)
        return rgbd, trans

    @staticmethod
    def backward(ctx, g_rgbd, g_trans):
        lib = _load()[0]
        feats, offsets, gids, n_done, rgbd, trans = ctx.saved_tensors
        width, height, tile, threads = ctx.shape
        g_rgbd = torch.zeros_like(rgbd) if g_rgbd is None else g_rgbd.contiguous()
        g_trans = torch.zeros_like(trans) if g_trans is None else g_trans.contiguous()
        g_feats = torch.zeros_like(feats)
        lib.ugna_gs_backward(width, height, tile, len(feats), _ptr(feats), _ptr(offsets),
                             _ptr(gids), _ptr(n_done), _ptr(rgbd), _ptr(trans), _ptr(g_rgbd),
                             _ptr(g_trans), _ptr(g_feats), threads)
        return g_feats, None, None, None, None, None, None, None


def composite_native(means2d: Tensor, conics: Tensor, log_opacities: Tensor, colours: Tensor,
                     depths: Tensor, binned: tuple[Tensor, Tensor], width: int, height: int,
                     tile: int = 8, chunk: int = 32,
                     threads: int = 1) -> tuple[Tensor, Tensor, Tensor]:
    """`raster.composite` in C++ (same arguments, `binned` from `bin_tiles_native`): (colour
    [H, W, 3] without background, alpha-weighted depth [H, W], transmittance [H, W])."""
    feats = torch.cat([means2d, conics, log_opacities[:, None], colours, depths[:, None]], 1)
    rgbd, trans = _Composite.apply(feats, *binned, width, height, tile, chunk, threads)
    return rgbd[..., :3], rgbd[..., 3], trans


def supports(g: Gaussians, settings: RasterSettings) -> bool:
    """Whether these tensors can take the compiled path (float32 on the CPU, tile <= 32)."""
    return (g.means.device.type == "cpu" and g.means.dtype == torch.float32
            and settings.tile_size <= MAX_TILE)


def rasterize_native(g: Gaussians, w2c: Tensor, K: Tensor, width: int, height: int, degree: int,
                     settings: RasterSettings = RasterSettings()) -> dict[str, Tensor]:
    """`raster.rasterize` with the compiled binning and compositing (same keys and meaning);
    the reference runs instead for tensors it does not take (`supports`)."""
    if not supports(g, settings) or not available():
        from backends.gaussians.raster import rasterize

        return rasterize(g, w2c, K, width, height, degree, settings)
    return splat(g, w2c, K, width, height, degree, settings,
                 lambda *a: project_native(*a, threads=settings.threads), bin_tiles_native,
                 lambda *a: composite_native(*a, threads=settings.threads))


if __name__ == "__main__":  # python -m backends.gaussians.native: build now (tools/setup.sh)
    try:
        print(f"[setup] compiled Gaussian rasteriser: {build(verbose='-v' in sys.argv)}")
    except RuntimeError as e:
        print(f"[setup] compiled Gaussian rasteriser not built ({e}); the plain-PyTorch one "
              "will be used", file=sys.stderr)
