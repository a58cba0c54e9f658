"""The 3DGS photometric loss: (1 - lambda) L1 + lambda (1 - SSIM), SSIM with an 11x11
Gaussian window (sigma 1.5), separable, on [0, 1] images."""
from __future__ import annotations

import torch
from torch import Tensor

SSIM_C1 = 0.01 ** 2
SSIM_C2 = 0.03 ** 2


def _window(size: int = 11, sigma: float = 1.5) -> Tensor:
    x = torch.arange(size, dtype=torch.float32) - (size - 1) / 2
    w = torch.exp(-0.5 * (x / sigma) ** 2)
    return w / w.sum()


def _blur(x: Tensor, w: Tensor) -> Tensor:
    """Separable Gaussian blur of [1, C, H, W] (valid region only)."""
    c = x.shape[1]
    x = torch.nn.functional.conv2d(x, w.view(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c)
    return torch.nn.functional.conv2d(x, w.view(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c)


def ssim(a: Tensor, b: Tensor) -> Tensor:
    """Mean SSIM of two images [H, W, 3] in [0, 1] (needs H, W >= 11)."""
    w = _window().to(a)  # a's dtype and device
    x, y = a.permute(2, 0, 1)[None], b.permute(2, 0, 1)[None]
    mx, my = _blur(x, w), _blur(y, w)
    sxx = _blur(x * x, w) - mx * mx
    syy = _blur(y * y, w) - my * my
    sxy = _blur(x * y, w) - mx * my
    num = (2 * mx * my + SSIM_C1) * (2 * sxy + SSIM_C2)
    den = (mx * mx + my * my + SSIM_C1) * (sxx + syy + SSIM_C2)
    return (num / den).mean()


def photometric_loss(pred: Tensor, target: Tensor, ssim_weight: float) -> Tensor:
    """(1 - ssim_weight) |pred - target|_1 + ssim_weight (1 - SSIM); images [H, W, 3]."""
    l1 = (pred - target).abs().mean()
    if ssim_weight == 0:
        return l1
    return (1 - ssim_weight) * l1 + ssim_weight * (1 - ssim(pred, target))
