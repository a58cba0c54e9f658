"""`Frame`: one posed image of a dataset, real or synthetic."""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal, get_args

from ugna.cameras import Camera

Split = Literal["train", "val", "test"]
Role = Literal["database", "query"]
SPLITS: tuple[str, ...] = get_args(Split)
ROLES: tuple[str, ...] = get_args(Role)


@dataclass(frozen=True)
class Provenance:
    """Where a synthetic frame came from (None fields are unknown / not applicable)."""

    renderer: str
    epoch: int | None = None
    source_id: int | None = None  # id of the failing query it was rendered for
    uncertainty: float | None = None
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"renderer": self.renderer, "epoch": self.epoch, "source_id": self.source_id,
                "uncertainty": self.uncertainty, "extra": dict(self.extra)}

    @classmethod
    def from_dict(cls, d: dict) -> "Provenance":
        return cls(d["renderer"], d.get("epoch"), d.get("source_id"), d.get("uncertainty"),
                   dict(d.get("extra") or {}))


@dataclass(frozen=True)
class Frame:
    """A posed image. `name` is unique in its store; `path` is relative to the store root.

    `id` is assigned by the store (None before the frame is added). `scene` groups frames that
    share a world (Cambridge scene, one embedded-world street); positives never cross scenes.
    """

    name: str
    camera: Camera
    scene: str = "scene"
    session: str = "session0"
    split: str = "train"
    role: str = "database"
    synthetic: bool = False
    provenance: Provenance | None = None
    path: str | None = None
    id: int | None = None

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"frame {self.name!r}: split must be one of {SPLITS}, got {self.split!r}")
        if self.role not in ROLES:
            raise ValueError(f"frame {self.name!r}: role must be one of {ROLES}, got {self.role!r}")
        if self.synthetic and self.provenance is None:
            raise ValueError(f"frame {self.name!r}: a synthetic frame needs its provenance")

    def replace(self, **changes) -> "Frame":
        return replace(self, **changes)
