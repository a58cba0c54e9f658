"""Training losses: NeRF's (Mildenhall et al.) and NeRF-W's (Martin-Brualla et al.), the latter
with the weights DFNet uses."""
from __future__ import annotations

import torch

from backends.nerf.volume import Composite


def nerf_loss(coarse: Composite, fine: Composite, target: torch.Tensor) -> torch.Tensor:
    """Sum of the coarse and fine mean squared errors; target [R, 3] in [0, 1]."""
    return ((coarse.rgb - target) ** 2).mean() + ((fine.rgb - target) ** 2).mean()


def nerfw_loss(coarse: Composite, fine: Composite, target: torch.Tensor,
               transient_weight: float = 0.01) -> torch.Tensor:
    """NeRF-W: ``0.5 MSE(coarse) + mean(|c - c_hat|^2 / (2 beta^2)) + 3 + mean(log beta)
    + transient_weight * mean(sigma_transient)``; target [R, 3].

    `fine` must come from `composite_transient` (it carries beta [R], which includes beta_min,
    and the transient densities [R, N]). The constant 3 keeps the loss positive, as in NeRF-W.
    """
    beta = fine.beta[:, None]  # [R, 1]
    colour = (((fine.rgb - target) ** 2) / (2 * beta ** 2)).mean()
    return (0.5 * ((coarse.rgb - target) ** 2).mean() + colour + 3.0 + torch.log(beta).mean()
            + transient_weight * fine.transient_sigma.mean())
