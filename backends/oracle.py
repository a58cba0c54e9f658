"""`oracle`: the embedded world's ground-truth meshes, the ceiling of synthesis quality.

Renders with the lighting, exposure and transient objects of the session named by the
`Appearance` (the held-out frame's or the failing query's session); without one it renders the
config's `session` (default: the neutral static world). Available only for stores made by
`ugna data synth`; fitting copies the kept world (``DATA/world/``) into the renderer directory,
so a saved oracle renders without the dataset.
"""
from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from backends import gl_system_check
from ugna.cameras import Camera
from ugna.errors import UgnaError
from ugna.render import Appearance, FitReport, Renderer, RendererSpec, RenderOutput

WORLD = "world"


@dataclass
class OracleConfig:
    session: str | None = None
    """Session rendered when the appearance names none (None = neutral, no transients)."""


class OracleRenderer(Renderer):
    spec = RendererSpec(
        name="oracle",
        description="ground-truth meshes of the embedded world (upper bound of synthesis quality)",
        config=OracleConfig, requires=("pyrender", "trimesh"), system_check=gl_system_check,
        depth=True, appearance=True, confidence=True, exact=True)

    def __init__(self, config: OracleConfig | None = None):
        super().__init__(config)
        self._world = None
        self._world_dir: Path | None = None

    def fit(self, frames, store, workdir: Path, progress: bool = True) -> FitReport:
        from ugna.data.synth import load_world

        t0 = time.perf_counter()
        src = Path(store.root) / WORLD
        if not src.is_dir():
            raise UgnaError(f"the oracle renderer is available only for embedded-world datasets "
                            f"(made by `ugna data synth`); {store.root} has no {WORLD}/ folder")
        dst = Path(workdir) / WORLD
        if dst.resolve() != src.resolve():
            if dst.exists():
                shutil.rmtree(dst)
            shutil.copytree(src, dst)
        self._world_dir = dst
        self._world = load_world(dst)
        return FitReport(time.perf_counter() - t0, frames=0, details={"world": str(src)})

    def render(self, cameras: Sequence[Camera], appearance: Appearance | None = None) -> RenderOutput:
        if self._world is None:
            raise UgnaError("oracle renderer is not fitted: call fit() or load()")
        session = self.config.session
        if appearance is not None and appearance.session in self._world.sessions:
            session = appearance.session
        rgb, depth = self._world.render(list(cameras), session=session)
        return RenderOutput(rgb=rgb, depth=depth)

    def confidence(self, cameras: Sequence[Camera]) -> np.ndarray:
        """1 everywhere: the ground truth draws every view exactly."""
        return np.ones(len(cameras))

    def save(self, path: Path) -> None:
        dst = Path(path) / WORLD
        if self._world_dir is None:
            raise UgnaError("oracle renderer is not fitted: nothing to save")
        if dst.resolve() != self._world_dir.resolve():
            if dst.exists():
                shutil.rmtree(dst)
            shutil.copytree(self._world_dir, dst)

    @classmethod
    def load(cls, path: Path) -> "OracleRenderer":
        from ugna.data.files import read_json_object
        from ugna.data.synth import load_world
        from ugna.render import RENDERER_INFO

        info_path = Path(path) / RENDERER_INFO
        cfg = (OracleConfig(**read_json_object(info_path, RENDERER_INFO)["config"])
               if info_path.is_file() else None)
        self = cls(cfg)
        self._world_dir = Path(path) / WORLD
        self._world = load_world(self._world_dir)
        return self
