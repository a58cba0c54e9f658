"""`UncertaintyModel`: a trained UE network with its reference frames, scoring candidate poses.

Scoring renders nothing: for each candidate camera the N nearest real training frames of its
scene (or of an `anchor` pose, e.g. the failing query, as the paper does) are looked up, their
feature maps - computed once by the trained encoder, in eval mode, and kept per frame - are
warped to the candidate and the network predicts the logit-space mean mu and variance s2 of
every descriptor dimension. The uncertainty scalar is the mean over dimensions of
std(sigmoid(N(mu, s2))) (`ugna.ue.loss.uncertainty_scalar`: delta method by default,
Monte-Carlo with a generator seeded from the config when ``uncertainty = mc``).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from ugna.cameras import Camera
from ugna.devices import autocast
from ugna.errors import UgnaError
from ugna.ue.config import UEConfig
from ugna.ue.geometry import feature_intrinsics, pair_geometry
from ugna.ue.loss import uncertainty_scalar
from ugna.ue.network import UENetwork
from ugna.ue.references import ReferenceBank, camera_arrays


class UncertaintyModel:
    """A trained UE network, its reference bank and the geometry constants it was trained with."""

    def __init__(self, cfg: UEConfig, network: UENetwork, bank: ReferenceBank, plane_depth: float,
                 scene_scale: float, signature: str = "", stats: dict | None = None):
        if bank.features is None:
            raise UgnaError("UncertaintyModel needs the reference feature maps (bank.features)")
        self.cfg = cfg
        self.network = network.eval()
        self.bank = bank
        self.plane_depth = float(plane_depth)
        self.scene_scale = float(scene_scale)
        self.signature = signature
        self.stats = dict(stats or {})

    @property
    def scenes(self) -> list[str]:
        return self.bank.scene_names

    @property
    def descriptor_dim(self) -> int:
        return self.network.descriptor_dim

    def references(self, candidates: list[Camera], scene: str,
                   anchor: Camera | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Bank indices [M, N] of each candidate's references, nearest first, and their mask."""
        if not candidates:
            raise UgnaError("no candidate cameras to score")
        centres, forwards = camera_arrays([anchor] * len(candidates) if anchor is not None
                                          else candidates)
        return self.bank.select(centres, forwards, [scene] * len(candidates),
                                self.cfg.references, self.cfg.rotation_weight, self.scene_scale)

    @property
    def device(self) -> torch.device:
        """Where the network runs (the device of the VPR network it was trained or loaded for)."""
        return next(self.network.parameters()).device

    @torch.no_grad()
    def predict_tensors(self, candidates: list[Camera], scene: str,
                        anchor: Camera | None = None) -> tuple[Tensor, Tensor]:
        """Per-dimension logit mean mu [M, D] and variance s2 [M, D] (float32 CPU tensors;
        the network runs on its device, in mixed precision on CUDA)."""
        idx, mask = self.references(candidates, scene, anchor)
        hw = self.network.feature_hw
        cand_c2w = torch.from_numpy(np.stack([c.c2w for c in candidates]))
        cand_k = torch.from_numpy(feature_intrinsics(candidates, hw))
        mus, variances = [], []
        for rows in np.array_split(np.arange(len(candidates)),
                                   -(-len(candidates) // self.cfg.score_batch)):
            mu, logvar = self._forward(cand_c2w[rows], cand_k[rows], idx[rows], mask[rows])
            mus.append(mu.float().cpu())
            variances.append(logvar.float().exp().cpu())
        return torch.cat(mus), torch.cat(variances)

    def _forward(self, cand_c2w: Tensor, cand_k: Tensor, idx: np.ndarray,
                 mask: np.ndarray) -> tuple[Tensor, Tensor]:
        """One batch: cand_c2w [b, 4, 4], cand_k [b, 3, 3], idx / mask [b, N] -> mu, logvar
        [b, D] on the network's device (the geometry is float64 on the CPU)."""
        self.network.eval()
        dev = self.device
        pose, grid, valid = (t.to(dev) for t in pair_geometry(
            cand_c2w, cand_k, torch.from_numpy(self.bank.c2w[idx]),
            torch.from_numpy(self.bank.k_feat[idx]), self.plane_depth, self.network.feature_hw,
            self.scene_scale, self.cfg.pe_frequencies))
        maps = self.bank.features[torch.from_numpy(idx).to(self.bank.features.device)]
        warped = self.network.warp(maps.to(dev), grid, valid)  # maps: [b, N, C, h, w]
        with autocast(dev):
            return self.network(warped, pose, torch.from_numpy(mask).to(dev))

    def predict(self, candidates: list[Camera], scene: str,
                anchor: Camera | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Per-dimension logit mean mu and variance s2 of each candidate's descriptor: float64
        [M, D] each (the logistic-normal model of y = (d + 1) / 2)."""
        mu, var = self.predict_tensors(candidates, scene, anchor)
        return mu.double().numpy(), var.double().numpy()

    def score(self, candidates: list[Camera], scene: str,
              anchor: Camera | None = None) -> np.ndarray:
        """Uncertainty of each candidate (module docstring): float64 [M]; higher = more uncertain.
        `anchor`: choose every candidate's references near this pose instead of near itself."""
        return self.uncertainty(*self.predict_tensors(candidates, scene, anchor))

    def uncertainty(self, mu: Tensor, var: Tensor) -> np.ndarray:
        """The uncertainty scalar of predictions mu, var [M, D] (`score` without the forward
        pass, for callers that need the predictions too): float64 [M]."""
        gen = torch.Generator().manual_seed(self.cfg.seed)
        return uncertainty_scalar(mu.double(), var.double(), self.cfg.uncertainty,
                                  self.cfg.mc_samples, gen).numpy()
