"""The logistic-normal likelihood of a descriptor (paper section III-B) and the uncertainty scalar.

Each dimension d_i of an L2-normalised VPR descriptor lies in [-1, 1]; it is mapped
**bijectively** into (0, 1) by ``y = (d + 1) / 2`` and clamped to [eps, 1 - eps] (the same map in
training and scoring; the released code clamped d itself, which sends every negative
component to eps). logit(y) is modelled as N(mu, s2) per dimension, so the negative
log-likelihood per dimension is, up to 0.5 log(2 pi),

    0.5 log s2 + log(y (1 - y)) + (logit(y) - mu)^2 / (2 s2)

and the loss is its mean over dimensions and targets. The term log(y (1 - y)) (the Jacobian of
the logit) depends only on the label, so it is a constant w.r.t. the network: it changes the
loss value, never its gradient; it is kept so that the reported loss is the paper's.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ugna.registry import Registry


def to_unit_interval(descriptor: Tensor, eps: float) -> Tensor:
    """y = clamp((d + 1) / 2, eps, 1 - eps). descriptor: [..., D] in [-1, 1] -> [..., D]."""
    return ((descriptor + 1.0) / 2.0).clamp(eps, 1.0 - eps)


def logit(y: Tensor) -> Tensor:
    """log(y / (1 - y)) of labels y in (0, 1): the space the UE models. [..., D] -> [..., D]."""
    return torch.log(y) - torch.log1p(-y)


def logistic_normal_nll(y: Tensor, mu: Tensor, logvar: Tensor) -> Tensor:
    """Mean NLL (module docstring) of labels y in (0, 1) under logit(y) ~ N(mu, exp(logvar)).
    y, mu, logvar: [B, D] -> scalar."""
    nll = 0.5 * logvar + torch.log(y * (1.0 - y)) + (logit(y) - mu) ** 2 / (2.0 * logvar.exp())
    return nll.mean()


def delta_std(mu: Tensor, var: Tensor) -> Tensor:
    """Delta-method std of sigmoid(X), X ~ N(mu, var): sigmoid'(mu) sqrt(var). [M, D] -> [M, D].
    Accurate for the small logit variances a trained UE predicts; for huge ones (e.g. the
    maximal variance of a candidate no reference sees) it exceeds the true bound 0.5 but stays
    monotone in var, which is all a ranking needs."""
    s = torch.sigmoid(mu)
    return s * (1.0 - s) * var.sqrt()


def mc_std(mu: Tensor, var: Tensor, samples: int, generator: torch.Generator) -> Tensor:
    """Monte-Carlo std (unbiased, `samples` draws) of sigmoid(X), X ~ N(mu, var). [M, D] -> [M, D]."""
    noise = torch.randn((samples, *mu.shape), generator=generator, dtype=mu.dtype)
    return torch.sigmoid(mu + var.sqrt() * noise).std(dim=0)


def uncertainty_scalar(mu: Tensor, var: Tensor, method: str, samples: int = 100,
                       generator: torch.Generator | None = None) -> Tensor:
    """A candidate's uncertainty: the mean over the D dimensions of std(sigmoid(X)) in (0, 1)
    descriptor space, X ~ N(mu, var) in logit space. mu, var: [M, D] -> [M]."""
    return UNCERTAINTY_METHODS.lookup(method)(mu, var, samples, generator).mean(dim=-1)


def _mc(mu: Tensor, var: Tensor, samples: int, generator: torch.Generator | None) -> Tensor:
    if generator is None:
        raise ValueError("uncertainty method 'mc' needs a seeded generator")
    return mc_std(mu, var, samples, generator)


UNCERTAINTY_METHODS = Registry("UE uncertainty method", [
    ("delta", lambda mu, var, samples, generator: delta_std(mu, var)),
    ("mc", _mc),
])
"""How the UE's logit-space Gaussian becomes a per-dimension std in descriptor space: the
delta method (closed form) or Monte-Carlo sampling."""
