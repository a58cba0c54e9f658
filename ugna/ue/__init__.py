"""The uncertainty-estimation (UE) network: self-supervised training and candidate scoring.

Owns: `UEConfig` (``config``; presets in ``configs/ue/``), the candidate <- reference geometry
(``geometry``: relative pose, pose features, the perspective feature-map warp), reference
selection and the warp's plane depth (``references``), the network (``network``: encoder copy
of the VPR trunk, MLP_feat, pooling over references, MLP_out), the logistic-normal loss and the
uncertainty scalar (``loss``), training with checkpoints / resume / caching (``train``:
`train_ue`, `load_ue`) and scoring (``model``: `UncertaintyModel.score`).
Does not own: the VPR network (`ugna.vpr`, used frozen), candidate pose sampling and top-K
selection (`ugna.synthesis.paradigms`), rendering.

Importing this package imports nothing heavy; `train_ue`, `load_ue` and `UncertaintyModel` load
torch on first use.
"""
from ugna.ue.config import UEConfig, resolve_ue_config

_LAZY = {"train_ue": "ugna.ue.train", "load_ue": "ugna.ue.train",
         "UncertaintyModel": "ugna.ue.model"}

__all__ = ["UEConfig", "resolve_ue_config", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'ugna.ue' has no attribute {name!r}")
