"""The plain-PyTorch rasteriser: EWA projection, tile binning, depth-ordered compositing.

Pixel convention (`ugna.cameras`): the centre of the top-left pixel is (0, 0). Every step is
differentiable through autograd except the binning (integer work under no_grad). Compositing
runs per screen tile in passes of `chunk` Gaussians (doubling up to 4 x `chunk`) in depth
order, each pass one batched tensor computation over all tiles that still have Gaussians and
unsaturated pixels; the transmittance carries over from pass to pass, so no Gaussian of a
crowded tile is dropped.

Owns: `project`, `tile_rects`, `bin_tiles`, `composite`, `rasterize`, `splat` (the steps
shared with the compiled path, `native`). Does not own: fitting, gsplat, the C++ kernels.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from backends.gaussians.config import GaussiansConfig
from backends.gaussians.model import Gaussians, covariances, sh_colours

ALPHA_MIN = 1.0 / 255.0
"""Contributions with a smaller alpha are skipped (paper)."""
ALPHA_MAX = 0.99
"""Alpha is clamped here so that the transmittance never reaches 0 (paper)."""
T_MIN = 1e-4
"""A tile stops compositing once all its pixels' transmittance is below this (paper)."""


_DEFAULTS = GaussiansConfig()


@dataclass(frozen=True)
class RasterSettings:
    """What one rasteriser call reads of a `GaussiansConfig` (its fields' meanings and
    defaults are that config's)."""

    tile_size: int = _DEFAULTS.tile_size
    chunk: int = _DEFAULTS.chunk
    eps2d: float = _DEFAULTS.eps2d
    near_plane: float = _DEFAULTS.near_plane
    threads: int = 1
    """Worker threads of the compiled rasteriser (`native`; the reference uses torch's)."""

    @classmethod
    def of(cls, cfg: GaussiansConfig) -> "RasterSettings":
        return cls(cfg.tile_size, cfg.chunk, cfg.eps2d, cfg.near_plane, cfg.cpu_threads())


def project(means: Tensor, covs: Tensor, w2c: Tensor, K: Tensor, width: int, height: int,
            eps2d: float = 0.3) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """EWA splatting of world Gaussians (means [N, 3], covariances [N, 3, 3]) into a pinhole
    camera (w2c [4, 4], K [3, 3]): (means2d [N, 2], conics [N, 3], depths [N], lam_max [N],
    ok [N] bool). The Jacobian is taken at the mean, its x/z and y/z clamped to 1.3x the field
    of view as in the paper; `eps2d` is the screen-space low-pass filter."""
    R, t = w2c[:3, :3], w2c[:3, 3]
    p = means @ R.T + t
    z = p[:, 2].clamp_min(1e-6)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    # the image spans pixel coordinates [-0.5, width - 0.5] (pixel centres at integers, see
    # ugna.cameras), so its edges lie at -(cx + 0.5) / fx and (width - cx - 0.5) / fx
    ex, ey = cx + 0.5, cy + 0.5
    tx = z * (p[:, 0] / z).clamp(-(ex / fx + 0.3 * tan_x), (width - ex) / fx + 0.3 * tan_x)
    ty = z * (p[:, 1] / z).clamp(-(ey / fy + 0.3 * tan_y), (height - ey) / fy + 0.3 * tan_y)
    zero = torch.zeros_like(z)
    J = torch.stack([fx / z, zero, -fx * tx / z ** 2,
                     zero, fy / z, -fy * ty / z ** 2], -1).reshape(-1, 2, 3)
    M = J @ R
    cov2d = M @ covs @ M.transpose(1, 2)
    a, b, c = cov2d[:, 0, 0] + eps2d, cov2d[:, 0, 1], cov2d[:, 1, 1] + eps2d
    det = a * c - b * b
    ok = det > 1e-12
    det = torch.where(ok, det, torch.ones_like(det))
    conics = torch.stack([c / det, -b / det, a / det], -1)
    mid = 0.5 * (a + c)
    lam_max = mid + torch.sqrt((mid * mid - det).clamp_min(0.1))
    means2d = torch.stack([fx * p[:, 0] / z + cx, fy * p[:, 1] / z + cy], -1)
    return means2d, conics, p[:, 2], lam_max, ok


def screen_radii(lam_max: Tensor, opacities: Tensor) -> Tensor:
    """Pixel radius beyond which a Gaussian's alpha is below ALPHA_MIN (at most 3 sigma), [M]."""
    k = torch.sqrt(2.0 * torch.log((opacities / ALPHA_MIN).clamp_min(1.0))).clamp_max(3.0)
    return torch.sqrt(lam_max) * k


@torch.no_grad()
def tile_rects(means2d: Tensor, radii: Tensor, width: int, height: int, tile: int):
    """The drawn Gaussians and the tiles they touch: (idx [M'] of the on-screen ones with
    radius > 0, their inclusive tile ranges x0, x1, y0, y1 [M'], tiles across ntx, down nty)."""
    ntx, nty = math.ceil(width / tile), math.ceil(height / tile)
    u, v = means2d[:, 0], means2d[:, 1]
    on = ((radii > 0) & (u + radii >= 0) & (u - radii <= width - 1)
          & (v + radii >= 0) & (v - radii <= height - 1))
    idx = torch.nonzero(on).squeeze(1)
    r, u, v = radii[idx], u[idx], v[idx]
    x0 = torch.floor((u - r) / tile).clamp(0, ntx - 1).long()
    x1 = torch.floor((u + r) / tile).clamp(0, ntx - 1).long()
    y0 = torch.floor((v - r) / tile).clamp(0, nty - 1).long()
    y1 = torch.floor((v + r) / tile).clamp(0, nty - 1).long()
    return idx, x0, x1, y0, y1, ntx, nty


@torch.no_grad()
def bin_tiles(means2d: Tensor, radii: Tensor, depths: Tensor, width: int, height: int,
              tile: int) -> tuple[Tensor, Tensor]:
    """(tile id, Gaussian index) [P] of every (tile, Gaussian) overlap, sorted by tile, then
    by depth front to back. means2d [M, 2], radii [M] (0 = not drawn), depths [M]."""
    idx, x0, x1, y0, y1, ntx, _ = tile_rects(means2d, radii, width, height, tile)
    dev = idx.device
    w = x1 - x0 + 1
    counts = w * (y1 - y0 + 1)
    total = int(counts.sum())
    which = torch.repeat_interleave(torch.arange(len(idx), device=dev), counts)
    local = (torch.arange(total, device=dev)
             - torch.repeat_interleave(torch.cumsum(counts, 0) - counts, counts))
    tiles = (y0[which] + local // w[which]) * ntx + x0[which] + local % w[which]
    rank = torch.empty(len(idx), dtype=torch.long, device=dev)
    rank[torch.argsort(depths[idx], stable=True)] = torch.arange(len(idx), device=dev)
    order = torch.argsort(tiles * max(1, len(idx)) + rank[which], stable=True)
    return tiles[order], idx[which[order]]


LOG_ALPHA_MIN = math.log(ALPHA_MIN)
LOG_ALPHA_MAX = math.log(ALPHA_MAX)
MAX_PASS_GROWTH = 4
"""Passes double in width from `chunk` up to this many times it (fewer passes in deep tiles)."""
EMPTY_LOG_OPACITY = -1e4
"""Log-opacity of the padding slot of a pass (alpha exactly 0, finite gradients)."""


def tile_centres(width: int, height: int, tile: int) -> Tensor:
    """Pixel coordinates (x, y) of every tile's centre, [T, 2] (tiles row-major)."""
    ntx, nty = math.ceil(width / tile), math.ceil(height / tile)
    ys, xs = torch.meshgrid(torch.arange(nty), torch.arange(ntx), indexing="ij")
    return (torch.stack([xs, ys], -1).reshape(-1, 2) * tile + (tile - 1) / 2).float()


def pixel_features(tile: int) -> Tensor:
    """[x^2, xy, y^2, x, y, 1] of a tile's pixels relative to its centre, [tile * tile, 6]:
    a Gaussian's log-alpha at every pixel of a tile is one matrix product with these."""
    ys, xs = torch.meshgrid(torch.arange(tile), torch.arange(tile), indexing="ij")
    x, y = xs.reshape(-1).float() - (tile - 1) / 2, ys.reshape(-1).float() - (tile - 1) / 2
    return torch.stack([x * x, x * y, y * y, x, y, torch.ones_like(x)], -1)


def log_alpha_coefficients(f: Tensor, centres: Tensor) -> Tensor:
    """The quadratic form of each Gaussian's log-alpha in tile-local pixel coordinates:
    features f [A, C, >=6] (u, v, a, b, c, log-opacity), tile centres [A, 2] -> [A, C, 6]
    such that log alpha(x, y) = [x^2, xy, y^2, x, y, 1] . coefficients."""
    du, dv = f[..., 0] - centres[:, None, 0], f[..., 1] - centres[:, None, 1]
    a, b, c = f[..., 2], f[..., 3], f[..., 4]
    const = f[..., 5] - (0.5 * a * du * du + b * du * dv + 0.5 * c * dv * dv)
    return torch.stack([-0.5 * a, -b, -0.5 * c, a * du + b * dv, c * dv + b * du, const], -1)


def untile(x: Tensor, width: int, height: int, tile: int) -> Tensor:
    """[T, tile * tile, D] per-tile pixels -> the image [H, W, D]."""
    ntx, nty = math.ceil(width / tile), math.ceil(height / tile)
    img = x.reshape(nty, ntx, tile, tile, -1).permute(0, 2, 1, 3, 4)
    return img.reshape(nty * tile, ntx * tile, -1)[:height, :width]


def composite(means2d: Tensor, conics: Tensor, log_opacities: Tensor, colours: Tensor,
              depths: Tensor, tiles: Tensor, gids: Tensor, width: int, height: int,
              tile: int = 8, chunk: int = 32) -> tuple[Tensor, Tensor, Tensor]:
    """Front-to-back alpha compositing of the binned Gaussians (means2d [M, 2], conics [M, 3],
    log-opacities [M], colours [M, 3], depths [M]; tiles / gids from `bin_tiles`):
    (colour [H, W, 3] without background, alpha-weighted depth [H, W], transmittance [H, W])."""
    n_tiles = math.ceil(width / tile) * math.ceil(height / tile)
    centres, pix = tile_centres(width, height, tile).to(means2d), pixel_features(tile).to(means2d)
    feats = torch.cat([means2d, conics, log_opacities[:, None], colours, depths[:, None]], 1)
    empty = feats.new_zeros(1, feats.shape[1])
    empty[0, 5] = EMPTY_LOG_OPACITY
    feats = torch.cat([feats, empty])
    counts = torch.bincount(tiles, minlength=n_tiles)
    dev = tiles.device
    pos = torch.arange(len(tiles), device=dev) - (torch.cumsum(counts, 0) - counts)[tiles]  # rank
    by_pos = torch.argsort(pos, stable=True)  # a pass's pairs are then one contiguous slice
    tiles, gids, pos = tiles[by_pos], gids[by_pos], pos[by_pos]
    colour = feats.new_zeros(n_tiles, tile * tile, 4)  # RGB and depth
    trans = feats.new_ones(n_tiles, tile * tile)
    active = torch.nonzero(counts > 0).squeeze(1)
    start, span = 0, chunk
    while len(active):
        lo, hi = torch.searchsorted(pos, torch.tensor([start, start + span], device=dev)).tolist()
        table = torch.full((n_tiles, span), len(means2d), dtype=torch.long, device=dev)
        table[tiles[lo:hi], pos[lo:hi] - start] = gids[lo:hi]
        f = feats[table[active]]  # [A, C, 10]
        w, t_out = _pass_weights(pix, log_alpha_coefficients(f, centres[active]), trans[active])
        colour = colour.index_add(0, active, w @ f[..., 6:10])
        trans = trans.index_copy(0, active, t_out)
        start, span = start + span, min(2 * span, MAX_PASS_GROWTH * chunk)
        with torch.no_grad():
            keep = (counts[active] > start) & (trans[active] > T_MIN).any(1)
        active = active[keep]
    image = untile(torch.cat([colour, trans[..., None]], -1), width, height, tile)
    return image[..., :3], image[..., 3], image[..., 4]


def _pass_weights(pix: Tensor, coef: Tensor, t_in: Tensor) -> tuple[Tensor, Tensor]:
    """One compositing pass: pixel features [P, 6], log-alpha coefficients [A, C, 6] (depth
    order), incoming transmittance [A, P] -> (blending weights [A, P, C], outgoing
    transmittance [A, P])."""
    log_alpha = pix @ coef.transpose(1, 2)  # [A, P, C]
    if torch.is_grad_enabled():
        alpha = torch.exp(log_alpha.clamp(LOG_ALPHA_MIN - 1.0, LOG_ALPHA_MAX))  # no denormals
        alpha = torch.where(log_alpha >= LOG_ALPHA_MIN, alpha, torch.zeros_like(alpha))
        t = torch.cumprod(torch.cat([t_in[:, :, None], 1.0 - alpha], -1), -1)
        return t[..., :-1] - t[..., 1:], t[..., -1]
    # the same in place; alpha <= 0.99 keeps 1 - alpha >= 0.01, so dividing by it is exact enough
    skip = log_alpha < LOG_ALPHA_MIN
    one_minus = (log_alpha.clamp_(LOG_ALPHA_MIN - 1.0, LOG_ALPHA_MAX).exp_()
                 .masked_fill_(skip, 0.0).neg_().add_(1.0))
    t = torch.cumprod(one_minus, -1).mul_(t_in[:, :, None])  # transmittance after each
    return t.div(one_minus).sub_(t), t[..., -1]


def rasterize(g: Gaussians, w2c: Tensor, K: Tensor, width: int, height: int, degree: int,
              settings: RasterSettings = RasterSettings()) -> dict[str, Tensor]:
    """Render the Gaussians `g` into one camera (w2c [4, 4], K [3, 3]) with SH bands up to
    `degree`: colour [H, W, 3] (no background), depth (alpha-weighted) [H, W], transmittance
    [H, W], and for densification means2d [M, 2], radii [M], ids [M] of the visible ones.
    The plain-PyTorch reference (any device, any float dtype)."""
    return splat(g, w2c, K, width, height, degree, settings, project_gaussians, bin_tiles,
                 lambda m, c, lo, col, d, binned, *rest: composite(m, c, lo, col, d, *binned,
                                                                   *rest))


def project_gaussians(g: Gaussians, ids: Tensor, w2c: Tensor, K: Tensor, width: int,
                      height: int, degree: int, eps2d: float):
    """The Gaussians `ids` [M] of `g` on screen: (means2d [M, 2], conics [M, 3], depths [M],
    colours [M, 3] from the SH bands up to `degree` seen from the camera centre, lam_max [M],
    ok [M]); `project` and `sh_colours` through autograd."""
    means = g.means[ids]
    covs = covariances(g.log_scales[ids], g.quats[ids])
    means2d, conics, depths, lam_max, ok = project(means, covs, w2c, K, width, height, eps2d)
    centre = -w2c[:3, :3].T @ w2c[:3, 3]
    dirs = torch.nn.functional.normalize(means - centre, dim=-1)
    colours = sh_colours(torch.cat([g.sh_dc[ids], g.sh_rest[ids]], 1), dirs, degree)
    return means2d, conics, depths, colours, lam_max, ok


def splat(g: Gaussians, w2c: Tensor, K: Tensor, width: int, height: int, degree: int,
          settings: RasterSettings, project_fn, bin_fn, composite_fn) -> dict[str, Tensor]:
    """`rasterize` with its steps given: ``project_fn(g, ids, w2c, K, width, height, degree,
    eps2d)`` (as `project_gaussians`), ``bin_fn(means2d, radii, depths, width, height, tile)``
    and ``composite_fn(means2d, conics, log_opacities, colours, depths, binned, width,
    height, tile, chunk)``: the reference's or `native`'s."""
    with torch.no_grad():
        z = g.means @ w2c[2, :3] + w2c[2, 3]
        ids = torch.nonzero(z > settings.near_plane).squeeze(1)
    means2d, conics, depths, colours, lam_max, ok = project_fn(
        g, ids, w2c, K, width, height, degree, settings.eps2d)
    log_opac = torch.nn.functional.logsigmoid(g.opacity_logits[ids])
    with torch.no_grad():
        opac = torch.exp(log_opac)
        radii = torch.where(ok & (opac >= ALPHA_MIN), screen_radii(lam_max, opac),
                            torch.zeros_like(lam_max))
        binned = bin_fn(means2d, radii, depths, width, height, settings.tile_size)
    colour, depth, trans = composite_fn(means2d, conics, log_opac, colours, depths, binned,
                                        width, height, settings.tile_size, settings.chunk)
    return {"colour": colour, "depth": depth, "transmittance": trans, "means2d": means2d,
            "radii": radii, "ids": ids}
