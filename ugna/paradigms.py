"""Training paradigms: strategy objects that the VPR epoch loop calls (`ugna.vpr.train.EpochHooks`).

Owns: the `Paradigm` base, the registry of paradigms by name (`PARADIGMS`, `create_paradigm`)
and the paradigms themselves. So far only ``regular`` (the baseline: real training frames
only); the synthesis paradigms of the paper (``yu``, ``zhou``, ``chen``, ``feldmann``, ``ugna``)
add views to the store from their hooks (`before_training` / `after_epoch`) and change the
frames an epoch trains on (`training_sets`).
Does not own: the epoch loop, mining or evaluation (`ugna.vpr`), renderers, the UE network.
"""
from __future__ import annotations

from typing import ClassVar

from ugna.errors import UgnaError
from ugna.vpr.hooks import EpochHooks


class Paradigm(EpochHooks):
    """A training paradigm: named epoch hooks. Subclasses must set `name` and `description`."""

    name: ClassVar[str]
    description: ClassVar[str]

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        for attr in ("name", "description"):
            if not isinstance(getattr(cls, attr, None), str):
                raise TypeError(f"paradigm {cls.__name__} must define the class attribute {attr!r}")


class Regular(Paradigm):
    """Train on the real training frames only: the defaults of every hook."""

    name = "regular"
    description = "real training queries and database only (the baseline)"


PARADIGMS: dict[str, type[Paradigm]] = {cls.name: cls for cls in (Regular,)}


def paradigm_names() -> list[str]:
    return sorted(PARADIGMS)


def create_paradigm(name: str) -> Paradigm:
    """A new paradigm object by name; an unknown name lists the known ones."""
    if name not in PARADIGMS:
        raise UgnaError(f"unknown paradigm {name!r}; known: {', '.join(paradigm_names())}")
    return PARADIGMS[name]()
