"""The renderer interface every synthesis backend implements, and their discovery.

Owns: `Renderer` (an enforced abstract base), `RendererSpec` (name, description, config class,
requirements, capabilities), `RenderOutput`, `FitReport`, and the registry built from the
``ugna.renderers`` entry-point group (built-ins are registered there too, in pyproject.toml).
Does not own: any backend. Nothing here imports a backend module until it is asked for by name,
and backend modules keep heavy imports (torch, pyrender, open3d) inside functions.
"""
from __future__ import annotations

import importlib.util
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Callable, ClassVar, Sequence

import numpy as np

from ugna.cameras import Camera
from ugna.errors import UgnaError

ENTRY_POINT_GROUP = "ugna.renderers"


@dataclass(frozen=True)
class RendererSpec:
    """What a backend is, declared once on its class.

    `requires`: Python modules that must be importable; `system_check`: an optional callable
    returning (ok, reason) for non-Python needs (e.g. an off-screen GL platform).
    `depth` / `appearance`: declared capabilities, checked by the conformance suite.
    """

    name: str
    description: str
    config: type
    requires: tuple[str, ...] = ()
    system_check: Callable[[], tuple[bool, str]] | None = None
    depth: bool = False
    appearance: bool = False


@dataclass
class RenderOutput:
    rgb: np.ndarray  # [B, H, W, 3] uint8
    depth: np.ndarray | None = None  # [B, H, W] float32 metric z-depth, 0 = nothing hit

    def __post_init__(self) -> None:
        if self.rgb.dtype != np.uint8 or self.rgb.ndim != 4 or self.rgb.shape[-1] != 3:
            raise ValueError(f"rgb must be uint8 [B,H,W,3], got {self.rgb.dtype} {self.rgb.shape}")
        if self.depth is not None and (self.depth.dtype != np.float32
                                       or self.depth.shape != self.rgb.shape[:3]):
            raise ValueError(f"depth must be float32 {self.rgb.shape[:3]}, got "
                             f"{self.depth.dtype} {self.depth.shape}")


@dataclass
class FitReport:
    seconds: float
    frames: int
    details: dict[str, Any] = field(default_factory=dict)


class Renderer(ABC):
    """A view-synthesis backend: fit on posed frames, render any camera, save and load."""

    spec: ClassVar[RendererSpec]

    def __init__(self, config: Any = None):
        if not isinstance(getattr(type(self), "spec", None), RendererSpec):
            raise TypeError(f"renderer {type(self).__name__} must declare `spec: RendererSpec`")
        self.config = config if config is not None else self.spec.config()

    @abstractmethod
    def fit(self, frames: Sequence, store, workdir: Path, progress: bool = True) -> FitReport:
        """Reconstruct or train from the posed `frames` of `store`; artefacts go in `workdir`."""

    @abstractmethod
    def render(self, cameras: Sequence[Camera], appearance: np.ndarray | None = None) -> RenderOutput:
        """Render each camera at its own resolution (all cameras of one call share a size).

        `appearance`: an RGB uint8 [H, W, 3] image whose appearance to reproduce (NeRF-H uses
        its luminance histogram); backends without appearance control ignore it.
        """

    @abstractmethod
    def save(self, path: Path) -> None:
        """Write everything `load` needs into the directory `path`."""

    @classmethod
    @abstractmethod
    def load(cls, path: Path) -> "Renderer":
        """Rebuild a fitted renderer from `save`'s directory without fitting again."""


# -- registry ----------------------------------------------------------------------------------
def _entry_points() -> dict[str, Any]:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def renderer_names() -> list[str]:
    return sorted(_entry_points())


def get_renderer(name: str) -> type[Renderer]:
    """The renderer class registered as `name` (imports its module now, not before)."""
    eps = _entry_points()
    if name not in eps:
        known = ", ".join(sorted(eps)) or "none (is the package installed? run tools/setup.sh)"
        raise UgnaError(f"unknown renderer {name!r}; known renderers: {known}")
    cls = eps[name].load()
    if not (isinstance(cls, type) and issubclass(cls, Renderer)):
        raise UgnaError(f"entry point {name!r} ({eps[name].value}) is not a Renderer subclass")
    return cls


def availability(cls: type[Renderer]) -> tuple[bool, str]:
    """(can it run here, why not) without importing its heavy dependencies."""
    missing = [m for m in cls.spec.requires if importlib.util.find_spec(m) is None]
    if missing:
        return False, f"missing Python package(s): {', '.join(missing)} (run tools/setup.sh)"
    if cls.spec.system_check is not None:
        return cls.spec.system_check()
    return True, ""


def create_renderer(name: str, config: Any = None) -> Renderer:
    cls = get_renderer(name)
    ok, why = availability(cls)
    if not ok:
        raise UgnaError(f"renderer {name!r} cannot run here: {why}")
    return cls(config)
