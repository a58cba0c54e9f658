"""Data organisation: who is a query and who is the database while training (paper III-D).

Strategy objects, separate from the paradigms (`ugna.synthesis.paradigms`): a paradigm says which views
to make and when; an organisation says which frames each epoch matches against which, which
pairs a query must not be matched with (`ugna.data.positives.PairRule`), and in whose
appearance a view is rendered.

=============  ===============================================================================
regular        queries: the real training queries; database: the real training database plus
               the paradigm's views (rendered in their source frame's own appearance)
ugna           (default of the ugna paradigm) queries: every real training image; database:
               synthetic only - a render at every real training pose plus the paradigm's views,
               each drawn with the appearance of the nearest training frame of *another*
               session; a query is never paired with a view of its own pose, nor (within
               ``neg_dist``) with a frame of its own session, so its positives are other
               places' viewpoints under other lighting - no easier than regular's cross-session
               pairs, and not a copy of itself even with a perfect renderer
ugna-literal   the paper read literally: the same queries and synthetic-only database, every
               view drawn with its own source frame's appearance, no pair excluded (with an
               exact renderer each query's nearest positive is a copy of itself: no triplet,
               no failure; kept for comparison)
=============  ===============================================================================

In every organisation a query is never paired with a view at its own pose (Yu's augmented
copies, renders of its camera). With a single training session per scene (most imported
captures) ``ugna`` cannot draw another session's appearance: it renders each view in its source
frame's appearance and only the own-pose exclusion applies.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ugna.data.frame import Frame
from ugna.data.positives import PairRule
from ugna.errors import UgnaError
from ugna.registry import Registry
from ugna.vpr.hooks import TrainingSets

BASE_PREFIX = "base/"
"""Names of the organisation's renders at the real training poses."""


@dataclass
class Organisation:
    """A data organisation; `training_frames` are the dataset's real training frames."""

    training_frames: list[Frame]
    name: ClassVar[str]
    description: ClassVar[str]
    base_renders: ClassVar[bool] = False
    """Whether the database needs a render at every real training pose (made once)."""

    def training_sets(self, store, views: list[Frame]) -> TrainingSets:
        """The coming epoch's queries and database, given the views now in use."""
        raise NotImplementedError

    def appearance_for(self, frame: Frame) -> Frame:
        """The real frame whose appearance a view made for `frame` is drawn with."""
        return frame

    def base_cache_name(self, size: tuple[int, int]) -> str:
        """Name of the cache of training-pose renders beside the fitted renderer."""
        return f"training-poses-{size[0]}x{size[1]}"


@dataclass
class RegularOrganisation(Organisation):
    name = "regular"
    description = "real queries vs the real database plus the paradigm's views"

    def training_sets(self, store, views):
        extra = [f for f in views if not f.name.startswith(BASE_PREFIX)]
        return TrainingSets(store.frames(split="train", role="query", synthetic=False),
                            store.frames(split="train", role="database", synthetic=False) + extra,
                            PairRule(exclude_own_pose=True))


@dataclass
class UgnaLiteralOrganisation(Organisation):
    name = "ugna-literal"
    description = "every real image a query; synthetic-only database in own appearance (paper)"
    base_renders = True

    def training_sets(self, store, views):
        return TrainingSets(store.frames(split="train", synthetic=False), views, PairRule())


@dataclass
class UgnaOrganisation(Organisation):
    name = "ugna"
    description = ("every real image a query; synthetic-only database drawn in another "
                   "session's appearance; no own-pose or own-session pairs")
    base_renders = True
    _partner: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        self.cross_session = _every_scene_has_sessions(self.training_frames, 2)
        self._partner = other_session_partners(self.training_frames) if self.cross_session else {}

    def training_sets(self, store, views):
        return TrainingSets(store.frames(split="train", synthetic=False), views,
                            PairRule(exclude_own_pose=True, cross_session=self.cross_session))

    def appearance_for(self, frame: Frame) -> Frame:
        if not self.cross_session:
            return frame
        return self._partner.get(frame.name) or nearest_other_session(frame, self.training_frames)

    def base_cache_name(self, size):
        tag = "cross-session-" if self.cross_session else ""
        return f"training-poses-{tag}{size[0]}x{size[1]}"


def _every_scene_has_sessions(frames: list[Frame], n: int) -> bool:
    sessions: dict[str, set[str]] = {}
    for f in frames:
        sessions.setdefault(f.scene, set()).add(f.session)
    return bool(sessions) and all(len(s) >= n for s in sessions.values())


def nearest_other_session(frame: Frame, frames: list[Frame]) -> Frame:
    """The frame of `frames` nearest to `frame`'s camera centre (same scene, another session;
    ties: the first in `frames`); `frame` itself when there is none."""
    pool = [f for f in frames if f.scene == frame.scene and f.session != frame.session]
    if not pool:
        return frame
    d = np.linalg.norm(np.array([f.camera.center for f in pool]) - frame.camera.center, axis=1)
    return pool[int(np.argmin(d))]


def other_session_partners(frames: list[Frame]) -> dict[str, Frame]:
    """frame name -> `nearest_other_session` partner, for every frame of `frames`."""
    return {f.name: nearest_other_session(f, frames) for f in frames}


ORGANISATIONS = Registry.of("data organisation", RegularOrganisation, UgnaOrganisation,
                            UgnaLiteralOrganisation)
"""Every data organisation by name (``synthesis.organisation``; ``auto`` picks one of these)."""


def create_organisation(name: str, training_frames: list[Frame]) -> Organisation:
    """The organisation `name` over the dataset's real training frames."""
    return ORGANISATIONS.lookup(name)(list(training_frames))
