"""The UE network (paper section III-A, Fig. 3), written as the paper describes it.

encoder (a trainable copy of the VPR trunk, early stages frozen) -> reference feature maps
E_n [C, h, w] -> warp to the candidate view (`ugna.ue.geometry`) e_n [C + 1, h, w] (the extra
channel says which cells saw the reference) -> image feature F_n = Linear(Dropout(flatten e_n))
and pose feature P_n = [PE(t / scale), rot6d(R)] -> MLP_feat (pixelNeRF-style: the image feature
is injected before each of two residual blocks) -> per-reference feature f_n and weight w_n
(sigmoid) -> `pool_references`: weighted mean and unbiased variance over the N references of
each candidate (references with no co-visible cell left out) -> MLP_out(concat(mean, var)) ->
per-dimension logit mean mu and log-variance of the D-dim descriptor, predicted in units of the
labels' per-dimension spread (`UENetwork.init_output`; the standardised log-variance is
smoothly clamped to +-c as ``c tanh(x / c)``, c = ``logvar_clamp``). The output layer starts
at the unconditional fit of the labels, so training learns what the references add.

Input images are normalised as `ugna.vpr.data` documents (the trunk is the VPR network's).
"""
from __future__ import annotations

import copy

import torch
from torch import Tensor, nn

from ugna.errors import UgnaError
from ugna.ue.config import UEConfig
from ugna.ue.geometry import pose_feature_dim, warp_features
from ugna.vpr.backbones import Backbone


def pool_references(f: Tensor, w: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Paper eqs. 2-3 over the N references of each candidate (masked references left out):
    ``mean_k = 1/n sum_i f_ik w_ik``, ``var_k = 1/(n-1) sum_i (f_ik w_ik - mean_k)^2`` with n the
    candidate's valid references (var = 0 when n = 1).
    f, w: [B, N, d]; mask: [B, N] bool -> mean [B, d], var [B, d]."""
    g = f * w
    m = mask.to(g.dtype)[..., None]  # [B, N, 1]
    n = m.sum(dim=1)  # [B, 1]
    mean = (g * m).sum(dim=1) / n.clamp_min(1.0)
    var = ((g - mean[:, None]) ** 2 * m).sum(dim=1) / (n - 1.0).clamp_min(1.0)
    return mean, var


class ResBlock(nn.Module):
    """pixelNeRF's ResnetBlockFC: x + Linear(ReLU(Linear(ReLU(x))))."""

    def __init__(self, width: int):
        super().__init__()
        self.fc0 = nn.Linear(width, width)
        self.fc1 = nn.Linear(width, width)
        self.act = nn.ReLU()

    def forward(self, x: Tensor) -> Tensor:  # [..., width]
        return x + self.fc1(self.act(self.fc0(self.act(x))))


class MLPFeat(nn.Module):
    """Pose feature + image feature of one (candidate, reference) pair -> (f, w), each [.., d]."""

    def __init__(self, pose_dim: int, image_dim: int, width: int, blocks: int = 2):
        super().__init__()
        self.pose_in = nn.Linear(pose_dim, width)
        self.inject = nn.ModuleList(nn.Linear(image_dim, width) for _ in range(blocks))
        self.blocks = nn.ModuleList(ResBlock(width) for _ in range(blocks))
        self.head_f = nn.Linear(width, width)
        self.head_w = nn.Linear(width, width)

    def forward(self, pose: Tensor, image: Tensor) -> tuple[Tensor, Tensor]:
        # pose: [..., P], image: [..., image_dim] -> f, w: [..., width]
        h = torch.relu(self.pose_in(pose))
        for inject, block in zip(self.inject, self.blocks):
            h = block(h + inject(image))
        return torch.relu(self.head_f(h)), torch.sigmoid(self.head_w(h))


class MLPOut(nn.Module):
    """concat(mean, var) [B, 2 d] -> (mu, raw log-variance), each [B, D]."""

    def __init__(self, in_dim: int, width: int, descriptor_dim: int, blocks: int = 2):
        super().__init__()
        self.proj = nn.Identity() if in_dim == width else nn.Linear(in_dim, width)
        self.blocks = nn.Sequential(*(ResBlock(width) for _ in range(blocks)))
        self.head = nn.Linear(width, 2 * descriptor_dim)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        out = self.head(torch.relu(self.blocks(self.proj(x))))
        return out.chunk(2, dim=-1)


def make_encoder(trunk: Backbone, train_from: str) -> Backbone:
    """A trainable copy of the VPR trunk with the stages before `train_from` frozen (the VPR
    network itself is untouched)."""
    encoder = copy.deepcopy(trunk)
    encoder.requires_grad_(True)
    first = encoder.stage_names[-1] if train_from == "last" else train_from
    if first not in encoder.stage_names:
        raise UgnaError(f"UE config: train_from={train_from!r} is not a stage of the VPR trunk "
                        f"(its stages: {', '.join(encoder.stage_names)}, or 'last')")
    encoder.freeze_before(first)
    return encoder


class UENetwork(nn.Module):
    """Encoder + MLP_feat + pooling + MLP_out for a VPR trunk with feature maps [C, h, w]."""

    def __init__(self, cfg: UEConfig, trunk: Backbone, feature_hw: tuple[int, int],
                 descriptor_dim: int):
        super().__init__()
        self.cfg = cfg
        self.feature_hw = tuple(feature_hw)
        self.descriptor_dim = int(descriptor_dim)
        self.encoder = make_encoder(trunk, cfg.train_from)
        h, w = self.feature_hw
        flat = (trunk.out_channels + 1) * h * w
        self.image_feature = nn.Sequential(nn.Flatten(), nn.Dropout(cfg.dropout),
                                           nn.Linear(flat, cfg.image_feature_width))
        self.mlp_feat = MLPFeat(pose_feature_dim(cfg.pe_frequencies), cfg.image_feature_width,
                                cfg.feat_width)
        self.mlp_out = MLPOut(2 * cfg.feat_width, cfg.out_width, descriptor_dim)
        self.register_buffer("label_mean", torch.zeros(descriptor_dim))
        self.register_buffer("label_logstd", torch.zeros(descriptor_dim))

    def encode(self, images: Tensor) -> Tensor:  # [B, 3, H, W] normalised -> [B, C, h, w]
        return self.encoder(images)

    def init_output(self, label_logits: Tensor) -> None:
        """Fix the label standardisation and start at the unconditional fit.

        MLP_out predicts every dimension in units of the labels' own spread: mu = m + s z_mu,
        log s2 = 2 log s + z_logvar, with m, s the per-dimension logit mean and std of the
        training labels (buffers, saved with the weights). The model is the paper's
        (a Gaussian per logit); only its parametrisation is standardised. Without it the
        targets' spread (~0.05 in logit units for a 512-d descriptor) is far below the output
        layer's initial noise and the NLL's gradient ~1 / s2 is huge: training then learned
        nothing but the per-dimension mean, or diverged (measured). The head starts at z = 0
        (the unconditional fit) with small weights. label_logits: [T, D]."""
        head = self.mlp_out.head
        with torch.no_grad():
            self.label_mean.copy_(label_logits.mean(dim=0))
            self.label_logstd.copy_(0.5 * label_logits.var(dim=0).clamp_min(1e-12).log())
            head.weight.mul_(0.1)
            head.bias.zero_()

    def forward(self, warped: Tensor, pose: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
        """warped: [B, N, C + 1, h, w] warped reference maps (last channel: validity); pose:
        [B, N, P] pose features; mask: [B, N] existing references -> mu [B, D], log-variance
        [B, D] (clamped).

        A reference none of whose samples lands in its view (no co-visibility under the plane
        assumption) is left out of the pooling; a candidate that no reference sees carries no
        information to fuse and gets the maximal log-variance, ``+logvar_clamp`` above the labels'.
        """
        b, n = mask.shape
        covisible = mask & (warped[:, :, -1].flatten(2).amax(dim=-1) > 0)  # [B, N]
        image = self.image_feature(warped.flatten(0, 1)).view(b, n, -1)  # [B, N, image_dim]
        f, w = self.mlp_feat(pose, image)  # [B, N, d] each
        mean, var = pool_references(f, w, covisible)  # [B, d] each
        z_mu, z_logvar = self.mlp_out(torch.cat([mean, var], dim=-1))
        mu = self.label_mean + self.label_logstd.exp() * z_mu
        c = self.cfg.logvar_clamp
        z_logvar = c * torch.tanh(z_logvar / c)
        unseen = ~covisible.any(dim=1, keepdim=True)  # [B, 1]
        z_logvar = torch.where(unseen, torch.full_like(z_logvar, c), z_logvar)
        return mu, 2.0 * self.label_logstd + z_logvar

    def warp(self, maps: Tensor, grid: Tensor, valid: Tensor) -> Tensor:
        """maps: [B, N, C, h, w], grid: [B, N, h, w, 2], valid: [B, N, h, w] -> [B, N, C+1, h, w]."""
        b, n = valid.shape[:2]
        out = warp_features(maps.flatten(0, 1), grid.flatten(0, 1), valid.flatten(0, 1))
        return out.view(b, n, *out.shape[1:])
