"""Where along each ray the networks are evaluated.

`stratified_samples`: one sample per equal-width bin between near and far, bins linear in
depth or in inverse depth (disparity, what NDC gives forward-facing scenes); jittered inside
each bin while training, bin centres when rendering. `importance_samples`: NeRF's
hierarchical sampling, inverse-transform samples of the piecewise-constant pdf that the
coarse weights define over the intervals between sample midpoints (``sample_pdf`` of the
reference code), deterministic (evenly spaced quantiles) when no generator is given.
"""
from __future__ import annotations

import torch


def stratified_samples(near: torch.Tensor, far: torch.Tensor, n: int, disparity: bool,
                       generator: torch.Generator | None = None) -> torch.Tensor:
    """Sorted depths [R, n] in [near, far]; near [R], far [R]. Jittered iff `generator`."""
    r = near.shape[0]
    dev = near.device
    offset = (torch.rand(r, n, generator=generator, device=dev) if generator is not None
              else torch.full((r, n), 0.5, device=dev))
    s = (torch.arange(n, dtype=torch.float32, device=dev) + offset) / n  # [R, n] in (0, 1)
    near, far = near[:, None], far[:, None]
    if disparity:
        return 1.0 / (1.0 / near * (1.0 - s) + 1.0 / far * s)
    return near * (1.0 - s) + far * s


def importance_samples(t: torch.Tensor, weights: torch.Tensor, n: int,
                       generator: torch.Generator | None = None) -> torch.Tensor:
    """n sorted depths [R, n] drawn from the coarse weights' pdf; t [R, N], weights [R, N].

    The pdf lives on the intervals between consecutive sample midpoints (interior weights
    only, + 1e-5 so an all-empty ray still samples uniformly), as in Mildenhall et al.
    """
    mids = 0.5 * (t[:, 1:] + t[:, :-1])  # [R, N-1] bin edges
    w = weights[:, 1:-1].detach() + 1e-5  # [R, N-2] one per bin
    pdf = w / w.sum(dim=-1, keepdim=True)
    cdf = torch.cat([torch.zeros_like(pdf[:, :1]), torch.cumsum(pdf, dim=-1)], dim=-1)  # [R, N-1]
    cdf[:, -1] = 1.0
    r = t.shape[0]
    if generator is not None:
        u = torch.rand(r, n, generator=generator, device=t.device)
    else:
        u = torch.linspace(0.5 / n, 1.0 - 0.5 / n, n, device=t.device).expand(r, n)
    u = u.contiguous()
    hi = torch.searchsorted(cdf, u, right=True).clamp(1, cdf.shape[-1] - 1)  # [R, n]
    lo = hi - 1
    c0, c1 = cdf.gather(1, lo), cdf.gather(1, hi)
    e0, e1 = mids.gather(1, lo), mids.gather(1, hi)
    frac = ((u - c0) / (c1 - c0).clamp_min(1e-8)).clamp(0.0, 1.0)
    return torch.sort(e0 + frac * (e1 - e0), dim=-1).values
