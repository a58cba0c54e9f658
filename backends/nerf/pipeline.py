"""Coarse + fine rendering of ray batches, and chunked rendering of whole cameras.

One pass (Mildenhall et al. §5.2): `coarse_samples` stratified depths -> coarse network ->
weights -> `fine_samples` importance depths -> the fine network on the sorted union of both
sets -> composite. NeRF-H (codes given) conditions the fine colour on the appearance code and,
while training, composites the transient head with the static field (NeRF-W); renders use the
static field only.

Two paths with the same maths: the **fast** path skips samples in empty occupancy-grid cells
(they get density 0 without evaluating the networks) and runs the MLPs in the settings'
`precision` (bf16 under autocast where `backends.nerf.precision` chose it for that use; on
CUDA, the device's autocast dtype); when rendering (``prune``) it also stops evaluating a
ray's coarse samples once its transmittance is below `TERMINATE_T` (early ray termination)
and does not re-evaluate, in the fine pass, coarse samples whose coarse weight is below
`PRUNE_WEIGHT` (free or occluded space: they keep density 0). The **reference** path
evaluates every sample in float32. `tests/test_nerf.py` checks that they agree.

**Grid-marching renders** (``march`` > 0, rendering on the fast path only): no coarse network
and no importance samples; the fine network alone at ``march`` stratified depths, only those
the occupancy grid keeps (seeded from the reconstruction, it is the proposal the coarse
network is in training), evaluated front to back in `MARCH_SEGMENTS` segments and stopped per
ray once its transmittance is below `TERMINATE_T` (Instant-NGP renders this way).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from backends.nerf.fields import STATIC_CHANNELS, mlp_dtype
from backends.nerf.model import SceneModel
from backends.nerf.rays import points_at_depth
from backends.nerf.sampling import importance_samples, stratified_samples
from backends.nerf.volume import Composite, composite, composite_transient, deltas

TERMINATE_T = 1e-3
"""Rendering: a ray whose transmittance fell below this skips its remaining samples."""
PRUNE_WEIGHT = 1e-4
"""Rendering: coarse samples with a coarse weight below this are not re-evaluated by the fine net."""
MARCH_SEGMENTS = 4
"""Grid-marching renders: segments of a ray's samples, with early termination after each."""


@dataclass(frozen=True)
class PassSettings:
    """How one batch is sampled and evaluated."""

    coarse_samples: int
    fine_samples: int
    disparity: bool
    fast: bool = True  # occupancy-grid skipping + the MLPs in `precision`
    precision: str = "fp32"  # fast path: "fp32" | "bf16" | "fp16" (`precision.Choice`)
    prune: bool = False  # rendering: early ray termination and fine-pass pruning (fast only)
    density_noise: float = 0.0
    transient: bool = False  # composite NeRF-W's transient head (training NeRF-H)
    beta_min: float = 0.1
    march: int = 0  # rendering: the fine network alone at this many grid-kept depths (0 = off)


@dataclass
class PassOutput:
    coarse: Composite
    fine: Composite
    samples: int  # network evaluations in this pass (both networks)


def render_rays(model: SceneModel, origins: torch.Tensor, dirs: torch.Tensor,
                settings: PassSettings, app: torch.Tensor | None = None,
                transient: torch.Tensor | None = None,
                generator: torch.Generator | None = None) -> PassOutput:
    """origins [R, 3], dirs [R, 3] (unit coordinates, camera z = 1), app [R, A] and transient
    [R, T] codes (NeRF-H) -> coarse and fine composites. A `generator` means training:
    jittered stratification, random importance samples and density noise. Renders with
    ``settings.march`` (no generator, fast path, a grid that is seeded or active) march the
    grid instead: their composite is both the coarse and the fine one."""
    r = origins.shape[0]
    frame = model.frame
    near = torch.full((r,), frame.near, device=origins.device)
    far = torch.full((r,), frame.far, device=origins.device)
    dir_norm = dirs.norm(dim=-1)
    d_enc = model.encode_dirs(dirs)
    if settings.march and settings.fast and generator is None and _grid_knows(model):
        t = stratified_samples(near, far, settings.march, settings.disparity)
        raw, n = _front_to_back(model, "fine", origins, dirs, t, d_enc, dir_norm, settings,
                                MARCH_SEGMENTS, app)
        out = composite(raw[..., 0], raw[..., 1:4], t, dir_norm)
        return PassOutput(out, out, n)
    t_c = stratified_samples(near, far, settings.coarse_samples, settings.disparity, generator)
    prune = settings.fast and settings.prune
    if prune:  # early ray termination: the coarse samples in two halves
        raw_c, n_c = _front_to_back(model, "coarse", origins, dirs, t_c, d_enc, dir_norm,
                                    settings, 2)
    else:
        raw_c, n_c = _evaluate(model, "coarse", origins, dirs, t_c, d_enc, settings, generator)
    coarse = composite(raw_c[..., 0], raw_c[..., 1:4], t_c, dir_norm)
    t_f = importance_samples(t_c, coarse.weights, settings.fine_samples, generator)
    t_all, order = torch.sort(torch.cat([t_c, t_f], dim=-1), dim=-1)
    keep = None
    if prune:
        keep = torch.cat([coarse.weights > PRUNE_WEIGHT, torch.ones_like(t_f, dtype=torch.bool)],
                         dim=-1).gather(1, order)
    raw_f, n_f = _evaluate(model, "fine", origins, dirs, t_all, d_enc, settings, generator,
                           app, transient, keep)
    if settings.transient:
        fine = composite_transient(raw_f[..., 0], raw_f[..., 1:4], raw_f[..., 4],
                                   raw_f[..., 5:8], raw_f[..., 8], t_all, dir_norm,
                                   settings.beta_min)
    else:
        fine = composite(raw_f[..., 0], raw_f[..., 1:4], t_all, dir_norm)
    return PassOutput(coarse, fine, n_c + n_f)


def _front_to_back(model: SceneModel, which: str, origins, dirs, t, d_enc, dir_norm,
                   settings: PassSettings, segments: int, app=None) -> tuple[torch.Tensor, int]:
    """The `which` network on the samples t [R, N] in `segments` consecutive segments, each
    only for the rays still transmitting more than TERMINATE_T after the ones before
    (early ray termination) -> ([R, N, C] outputs, zeros where skipped; samples evaluated).
    The grid's sample mask is taken over whole rays: a seeded ray's fallback to its full
    range is decided by all its samples, not by each segment."""
    r, n = t.shape
    mask = _grid_mask(model, points_at_depth(origins, dirs, t), settings)
    optical = torch.zeros(r, device=t.device)
    dl = deltas(t, dir_norm)
    parts, evaluated = [], 0
    edges = [round(i * n / segments) for i in range(segments + 1)]
    for a, b in zip(edges[:-1], edges[1:]):
        if a == b:
            continue
        keep = None if a == 0 else (torch.exp(-optical) > TERMINATE_T)[:, None].expand(-1, b - a)
        if mask is not None:
            keep = mask[:, a:b] if keep is None else keep & mask[:, a:b]
        raw, k = _evaluate(model, which, origins, dirs, t[:, a:b], d_enc, settings, None, app,
                           keep=keep, masked=True)
        optical = optical + (raw[..., 0] * dl[:, a:b]).sum(dim=-1)
        parts.append(raw)
        evaluated += k
    return torch.cat(parts, dim=1), evaluated


def _grid_knows(model: SceneModel) -> bool:
    """Whether the model's occupancy grid can tell where the surface is (seeded, or learned and
    active): the condition for skipping samples with it, and for marching it (otherwise renders
    use coarse + fine)."""
    grid = model.grid
    return grid is not None and (grid.seeded or bool(grid.active))


def _grid_mask(model: SceneModel, pts: torch.Tensor, settings: PassSettings) -> torch.Tensor | None:
    """The occupancy grid's sample mask [R, N] for the samples pts [R, N, 3] on the fast path,
    or None (every sample)."""
    if not (settings.fast and _grid_knows(model)):
        return None
    return model.grid.sample_mask(pts)


def _evaluate(model: SceneModel, which: str, origins, dirs, t, d_enc, settings: PassSettings,
              generator, app=None, transient=None, keep: torch.Tensor | None = None,
              masked: bool = False) -> tuple[torch.Tensor, int]:
    """Packed outputs [R, N, C] of the `which` network ("coarse" | "fine") at depths t [R, N];
    skipped samples (empty grid cells, or False in `keep` [R, N]) are all zeros (density 0).
    `masked`: `keep` already includes the grid's mask. Returns (outputs, samples evaluated)."""
    net = getattr(model, which)
    pts = points_at_depth(origins, dirs, t)  # [R, N, 3]
    occupied = None if masked else _grid_mask(model, pts, settings)  # [R, N] bool
    if occupied is not None:
        keep = occupied if keep is None else keep & occupied
    channels = _channels(net, settings)
    r, n = pts.shape[:2]
    if keep is None:
        rows = torch.arange(r, device=pts.device).repeat_interleave(n)
        flat_pts = pts.reshape(-1, 3)
    else:  # flat indices and index_select / index_copy: much faster on CPU than [rows, cols]
        flat = keep.reshape(-1).nonzero().squeeze(1)
        rows = torch.div(flat, n, rounding_mode="floor")
        flat_pts = pts.reshape(-1, 3).index_select(0, flat)
    out = _run(model, which, flat_pts, rows, d_enc, app, transient, settings, generator)
    if keep is None:
        return out.reshape(r, n, channels), out.shape[0]
    raw = torch.zeros(r * n, channels, device=out.device).index_copy(0, flat, out)
    return raw.view(r, n, channels), out.shape[0]


def _run(model, which: str, pts, rows, d_enc, app, transient, settings: PassSettings,
         generator) -> torch.Tensor:
    """`run_network` with the pass's settings; no points -> [0, C]."""
    if pts.shape[0] == 0:
        return torch.zeros(0, _channels(getattr(model, which), settings), device=pts.device)
    noise = settings.density_noise if generator is not None else 0.0
    low = mlp_dtype(settings.precision) if settings.fast else None
    return run_network(model, which, pts, rows, d_enc, app, transient, low, noise, generator,
                       settings.transient)


def run_network(model: SceneModel, which: str, pts, rows, d_enc, app=None, transient=None,
                low: torch.dtype | None = None, noise: float = 0.0,
                generator: torch.Generator | None = None,
                with_transient: bool = False) -> torch.Tensor:
    """The `which` network on flat points [P, 3] of rays `rows` [P] (per-ray inputs d_enc
    [R, Dd], app [R, A], transient [R, T]) -> [P, C] float32; the MLP in float32 or, given
    `low`, in that dtype under autocast, the encodings cast to it once so that every
    concatenation inside the MLP stays in it."""
    dtype = low or torch.float32
    cast = lambda x: None if x is None else x.to(dtype)  # noqa: E731
    with torch.autocast(pts.device.type, dtype=low or torch.bfloat16, enabled=low is not None):
        return getattr(model, which)(
            cast(model.encode_points(pts, which)), rows, cast(d_enc), cast(app), cast(transient),
            noise, generator, with_transient=with_transient).float()


def _channels(net, settings: PassSettings) -> int:
    return net.channels if settings.transient else STATIC_CHANNELS


@torch.no_grad()
def render_image_rays(model: SceneModel, origins: torch.Tensor, dirs: torch.Tensor,
                      settings: PassSettings, chunk: int,
                      app: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Render many rays in chunks: origins, dirs [R, 3], one appearance code app [A] or None
    -> rgb [R, 3] in [0, 1] and z-depth [R] (unit coordinates, 0 = nothing hit)."""
    rgbs, depths = [], []
    for o, d in zip(origins.split(chunk), dirs.split(chunk)):
        a = None if app is None else app.expand(o.shape[0], -1)
        out = render_rays(model, o, d, settings, app=a)
        rgbs.append(out.fine.rgb)
        depths.append(out.fine.depth)
    return torch.cat(rgbs).clamp(0, 1), torch.cat(depths)
