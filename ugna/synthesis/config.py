"""View-synthesis configuration: which renderer, how many views, how candidates are drawn
and chosen, which data organisation (no torch imported here). Every default once, on its field.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import ClassVar

from ugna.presets import Range, require

_check = partial(require, family="synthesis config")


AUTO_ORGANISATION = "auto"
"""``synthesis.organisation: auto``: ugna for the ugna paradigm, else regular (`RunConfig`)."""


@dataclass(frozen=True)
class CandidateConfig:
    """Candidate poses around a failing query (paper section III-C), in the query camera's own
    axes (x right, y down, z forward); distances are multiples of the dataset's positive radius
    ``pos_dist`` so that one setting fits every dataset (the embedded world: 6 m)."""

    lateral: float = 0.4
    """Sideways offset drawn uniformly in +-lateral x pos_dist."""
    forward: float = 0.4
    """Offset along the viewing direction, uniformly in +-forward x pos_dist."""
    vertical: float = 0.02
    """Up/down offset, uniformly in +-vertical x pos_dist."""
    yaw_deg: float = 45.0
    """Turn left/right, uniformly in +-yaw_deg degrees."""
    pitch_deg: float = 3.0
    """Tilt up/down, uniformly in +-pitch_deg degrees."""
    roll_deg: float = 2.0
    """Roll, uniformly in +-roll_deg degrees."""
    max_from_train: float = 0.5
    """Valid region: a candidate's centre must lie within max_from_train x pos_dist of a real
    training camera of its scene (drawn again until it does)."""
    RANGES: ClassVar[dict[str, Range]] = {
        **{k: Range(0)
           for k in ("lateral", "forward", "vertical", "yaw_deg", "pitch_deg", "roll_deg")},
        "max_from_train": Range(0, low_open=True)}


@dataclass(frozen=True)
class SynthesisConfig:
    """View synthesis during training: renderer, budget, candidate selection, organisation."""

    renderer: str = "nerf-h"
    """Synthesis backend (`ugna renderers` lists them); fitted on the real training frames
    once and cached (see renderer_dir)."""
    renderer_preset: str = "default"
    """Preset of the renderer (configs/renderers/NAME.yaml)."""
    renderer_dir: str = ""
    """Where the fitted renderer is kept ('' = $UGNA_CACHE or ~/.cache/ugna, under
    renderers/, keyed by the dataset path; reused by later runs on the same data)."""
    organisation: str = AUTO_ORGANISATION
    """Data organisation: regular (real queries vs the real database plus the synthetic views)
    | ugna (every real training image is a query; the database holds only synthetic views -
    renders at the training poses plus the paradigm's views - drawn in another session's
    appearance; no query is paired with a view of its own pose or, nearby, of its own session)
    | ugna-literal (the paper read literally: the same, every view in its own frame's
    appearance, no pair excluded) | auto (ugna for the ugna paradigm, else regular)."""
    failures: int = 20
    """Failing queries handled per epoch; the per-epoch synthetic budget of every paradigm is
    failures x K views (fewer failures: some are used more than once; none: random queries)."""
    M: int = 20
    """Candidate poses sampled per failure (the paper's best: 20)."""
    K: int = 3
    """Most uncertain candidates rendered per failure (the paper: 3)."""
    selection: str = "ue"
    """ue (rank the M candidates by the UE network's uncertainty) | random (the paper's
    'without UE' ablation: K of the M at random) | ue-confidence (the uncertainty weighted by
    the renderer's confidence that it draws the view well) | confidence (the renderer's
    confidence alone, no UE network); `ugna.synthesis.selection` states the rules."""
    confidence_weight: float = 1.0
    """ue-confidence: the exponent of the renderer's confidence in the score (0 = ue)."""
    retain: bool = False
    """Keep earlier epochs' synthetic views (the paper's Table II: not keeping them is as good)."""
    ue_epoch: int = 1
    """The UE network is trained after this epoch, against a frozen copy of the VPR network of
    that moment (cached in RUN_DIR/ue; the first failures are handled after the same epoch)."""
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    """How candidate poses are drawn around a failure."""
    RANGES: ClassVar[dict[str, Range]] = {**{k: Range(1) for k in ("failures", "M", "K", "ue_epoch")},
                                          "confidence_weight": Range(0)}

    def validate(self) -> None:
        """Rules across fields and the registered names (each field's own bounds are its
        `RANGES`, checked where the config is built)."""
        _check(self.K <= self.M, f"synthesis.K={self.K} exceeds synthesis.M={self.M}: cannot "
               "select more candidates than are sampled")
        from ugna.synthesis.organisation import ORGANISATIONS  # the registries: names live there
        from ugna.synthesis.selection import SELECTIONS

        ORGANISATIONS.check(self.organisation, "synthesis.organisation", (AUTO_ORGANISATION,))
        SELECTIONS.check(self.selection, "synthesis.selection")

    @property
    def budget(self) -> int:
        """Synthetic views each paradigm adds per epoch (failures x K)."""
        return self.failures * self.K
