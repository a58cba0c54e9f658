"""Which K of a failure's M candidate poses are rendered (`SynthesisConfig.selection`).

Modes:

================  ==============================================================================
ue                the K most uncertain by the UE network (the paper)
random            K at random (the paper's "without UE" ablation)
ue-confidence     the K with the largest `confidence_weighted` score: the UE's uncertainty
                  weighted by the renderer's confidence that it can draw the view
confidence        the K the renderer is most confident of (no UE network)
================  ==============================================================================

The renderer's confidence (`candidate_confidence`) is `pose_confidence` - how near the
candidate is to a real training camera of its scene in position and viewing direction, since
every reconstruction draws worst far from the cameras it was fitted on - times the backend's
own `Renderer.confidence` where it declares one (``RendererSpec.confidence``: e.g. how much of
the view its geometry covers); 1 for an exact renderer (the oracle). Measured on the embedded
world (RESULTS.md, `tools/bench_confidence.py`): the product ranks candidates by the PSNR of
their renders better than either factor alone for most backends.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ugna.cameras import Camera, viewing_angle_deg
from ugna.registry import Registry
from ugna.render import Renderer

CONFIDENCE_FLOOR = 0.01
"""Added to every confidence before it weighs an uncertainty, so that a view the renderer gives
up on still ranks by its uncertainty among others like it (and a constant confidence, even 0,
leaves the UE's order unchanged)."""
POSE_DISTANCE = 1.0
"""`pose_confidence`'s length scale: the median spacing of the scene's training cameras."""
POSE_TURN_DEG = 30.0
"""`pose_confidence`'s angle scale (degrees)."""


def pose_confidence(cameras: Sequence[Camera], train: Sequence[Camera]) -> np.ndarray:
    """Backend-agnostic confidence [B] in (0, 1]: the best, over the training cameras `train`
    (one scene's), of exp(-d^2 / 2 s^2 - a^2 / 2 t^2) with d the distance between the centres
    over the training cameras' median nearest-neighbour spacing (s = `POSE_DISTANCE`) and a the
    angle between the viewing directions (t = `POSE_TURN_DEG`). A training pose scores 1."""
    centres = np.stack([c.center for c in train])
    fwd = np.stack([c.forward for c in train])
    if len(train) > 1:
        gaps = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
        np.fill_diagonal(gaps, np.inf)
        spacing = max(float(np.median(gaps.min(1))), 1e-9)
    else:
        spacing = 1.0
    out = np.zeros(len(cameras))
    for i, cam in enumerate(cameras):
        d = np.linalg.norm(centres - cam.center, axis=1) / (spacing * POSE_DISTANCE)
        a = viewing_angle_deg(np.broadcast_to(cam.forward, fwd.shape), fwd) / POSE_TURN_DEG
        out[i] = float(np.max(np.exp(-0.5 * (d ** 2 + a ** 2))))
    return out


def candidate_confidence(renderer: Renderer | None, cameras: Sequence[Camera],
                         train: Sequence[Camera]) -> np.ndarray:
    """The confidence [B] in [0, 1] that `renderer` draws each camera well: 1 for an exact
    renderer (``RendererSpec.exact``), else `pose_confidence` against the training cameras
    `train` of the cameras' scene, times the renderer's own `Renderer.confidence` where its
    spec declares one."""
    if renderer is not None and renderer.spec.exact:
        return np.ones(len(cameras))
    pose = pose_confidence(cameras, train)
    if renderer is None or not renderer.spec.confidence:
        return pose
    own = np.asarray(renderer.confidence(list(cameras)), np.float64)
    if own.shape != (len(cameras),) or not np.all((own >= 0) & (own <= 1)):
        raise ValueError(f"renderer {renderer.spec.name!r}: confidence must be [B] in [0, 1], "
                         f"got shape {own.shape}")
    return own * pose


def confidence_weighted(uncertainty: np.ndarray, confidence: np.ndarray,
                        weight: float) -> np.ndarray:
    """The ue-confidence score of each candidate: u' x (c + `CONFIDENCE_FLOOR`) ^ weight, with
    u' the uncertainty rescaled to [0, 1] over the M candidates (min -> 0, max -> 1; all 1 when
    they are equal) and c the renderer's confidence.

    Why a product: a rendered view teaches the network what its uncertainty says only if it is
    drawn well enough to show the place, so its worth is (what it would teach) x (the chance
    it is drawn well); the rescaling makes the rule independent of the UE's units, and
    `weight` (`SynthesisConfig.confidence_weight`) how strongly doubt about the drawing counts
    (0: the UE's order). A constant confidence leaves the UE's order unchanged."""
    u = np.asarray(uncertainty, np.float64)
    span = float(u.max() - u.min()) if len(u) else 0.0
    unit = (u - u.min()) / span if span > 0 else np.ones_like(u)
    return unit * (np.asarray(confidence, np.float64) + CONFIDENCE_FLOOR) ** weight


def select_candidates(mode: str, uncertainty: np.ndarray | None,
                      confidence: np.ndarray | None, k: int, rng: np.random.Generator, m: int,
                      weight: float = 1.0) -> np.ndarray:
    """Indices of the K of M candidates to render under `mode` (module docstring): the highest
    scores first (ties: the earlier candidate); `random` draws K from `rng`, in index order.
    `uncertainty` is needed by ue and ue-confidence, `confidence` by ue-confidence and
    confidence."""
    if mode == "random":
        return np.sort(rng.choice(m, size=k, replace=False))
    score = SELECTIONS.lookup(mode)(uncertainty, confidence, weight)
    return np.argsort(-score, kind="stable")[:k]


SELECTIONS = Registry("selection mode", [
    ("ue", lambda u, c, w: np.asarray(u, np.float64)),
    ("random", None),  # no score: K of M drawn at random (`select_candidates`)
    ("ue-confidence", confidence_weighted),
    ("confidence", lambda u, c, w: np.asarray(c, np.float64)),
])
"""Every selection mode by name (``synthesis.selection``) -> its score of the M candidates
from (uncertainty, confidence, weight); higher is chosen first."""
