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
from pathlib import Path
from typing import Any, Callable, ClassVar, Sequence

import numpy as np

from ugna.cameras import Camera
from ugna.devices import DEFAULT_DEVICE, resolve_device
from ugna.errors import UgnaError
from ugna.registry import Registry

ENTRY_POINT_GROUP = "ugna.renderers"


@dataclass(frozen=True)
class RendererSpec:
    """What a backend is, declared once on its class.

    `requires`: Python modules that must be importable; `system_check`: an optional callable
    returning (ok, reason) for non-Python needs (e.g. an off-screen GL platform).
    `depth` / `appearance` / `confidence`: declared capabilities, checked by the conformance
    suite (`confidence`: the backend implements `Renderer.confidence`). `exact`: it draws
    every camera as the scene truly looks (the oracle), so nothing about a view lowers the
    confidence selection gives it.
    """

    name: str
    description: str
    config: type
    requires: tuple[str, ...] = ()
    system_check: Callable[[], tuple[bool, str]] | None = None
    depth: bool = False
    appearance: bool = False
    confidence: bool = False
    exact: bool = False


@dataclass(frozen=True)
class Appearance:
    """Which appearance to render: an image to match and/or the capture session it came from.

    NeRF-H uses `image` (its luminance histogram picks the appearance code, as in the paper:
    the failing query's image); the oracle uses `session` (the embedded world's lighting).
    Backends without appearance control ignore it. `None` everywhere = the static scene.
    """

    image: np.ndarray | None = None  # [H, W, 3] uint8 RGB
    session: str | None = None


EVAL_APPEARANCES = ("own", "session", "none")
"""How an evaluation of held-out views chooses each view's `Appearance`: its own image and
session, the nearest other real frame of its session, or none (`ugna.render_eval`)."""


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
    def render(self, cameras: Sequence[Camera], appearance: Appearance | None = None) -> RenderOutput:
        """Render the cameras (all of one call share one image size) under `appearance`."""

    @abstractmethod
    def save(self, path: Path) -> None:
        """Write everything `load` needs into the directory `path`."""

    @classmethod
    @abstractmethod
    def load(cls, path: Path) -> "Renderer":
        """Rebuild a fitted renderer from `save`'s directory without fitting again (on the
        CPU; `to` moves it)."""

    def confidence(self, cameras: Sequence[Camera]) -> np.ndarray:
        """How well this backend can draw each camera's view, [B] float64 in [0, 1] (1: as
        well as anything it draws), without rendering it: a cheap look at its own geometry
        (a backend declaring ``RendererSpec.confidence`` implements it; most use
        `footprint_coverage`). Selection (`ugna.synthesis.selection.candidate_confidence`)
        multiplies it with the candidate's nearness to a training camera in position and
        viewing direction, which alone stands in for backends without one."""
        raise UgnaError(f"renderer {self.spec.name!r} declares no confidence "
                        "(RendererSpec.confidence)")

    def to(self, device) -> "Renderer":
        """Fit and render on the torch `device` from now on (a ``torch.device`` that
        `ugna.devices.resolve_device` gave); returns self. Backends that run no torch
        (OpenGL, numpy) keep this no-op: they render CPU numpy images either way, as every
        backend returns them."""
        return self


CONFIDENCE_GRID = (12, 16)
"""Rows x columns of image cells `footprint_coverage` counts (a low-resolution view)."""
CONFIDENCE_POINTS = 8192
"""Most geometry points a backend hands `footprint_coverage` per scene (an even subsample)."""


def footprint_coverage(cameras: Sequence[Camera], points: np.ndarray,
                       weights: np.ndarray | None = None, min_weight: float = 1.0,
                       grid: tuple[int, int] = CONFIDENCE_GRID) -> np.ndarray:
    """Share of each camera's image, [B] in [0, 1], that a backend's geometry covers: the
    image split into `grid` cells, a cell covered where the `points` [N, 3] (world; with
    `weights` [N], e.g. opacities, default 1) projecting into it in front of the camera sum to
    at least `min_weight`. A view turned towards what no training camera reconstructed covers
    little; one inside the reconstruction covers all. Projection only: no occlusion, no
    render (microseconds per camera for a few thousand points)."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    w = np.ones(len(pts)) if weights is None else np.asarray(weights, np.float64).reshape(-1)
    rows, cols = grid
    out = np.zeros(len(cameras))
    if not len(pts):
        return out
    for i, cam in enumerate(cameras):
        uv, z = cam.project(pts)
        ok = (z > 0) & np.isfinite(uv).all(1)
        u = np.floor(uv[ok, 0] / cam.width * cols)
        v = np.floor(uv[ok, 1] / cam.height * rows)
        inside = (u >= 0) & (u < cols) & (v >= 0) & (v < rows)
        cell = (v[inside] * cols + u[inside]).astype(np.int64)
        mass = np.bincount(cell, w[ok][inside], minlength=rows * cols)
        out[i] = float(np.mean(mass >= min_weight))
    return out


def even_subsample(n: int, most: int = CONFIDENCE_POINTS) -> np.ndarray:
    """Indices of at most `most` of `n` items, evenly spread (deterministic)."""
    if n <= most:
        return np.arange(n)
    return np.linspace(0, n - 1, most).round().astype(np.int64)


# -- registry ----------------------------------------------------------------------------------
def renderers() -> Registry:
    """The installed renderers: the ``ugna.renderers`` entry points (read anew each call, so a
    plug-in installed meanwhile is found; nothing is imported until one is asked for)."""
    return Registry.from_entry_points("renderer", ENTRY_POINT_GROUP)


def renderer_names() -> list[str]:
    return renderers().names()


def get_renderer(name: str) -> type[Renderer]:
    """The renderer class registered as `name` (imports its module now, not before)."""
    eps = renderers()
    if name not in eps:
        known = ", ".join(eps) or "none (is the package installed? run tools/setup.sh)"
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


def renderer_config(name: str, preset: str = "default", overrides: dict | None = None):
    """The config of renderer `name` at `preset` (``configs/renderers/<name>.yaml``)."""
    from ugna.presets import apply_overrides, load_preset

    cfg = load_preset(get_renderer(name).spec.config, "renderers", preset, component=name)
    return apply_overrides(cfg, overrides or {}, f"overrides for {name}")


def create_renderer(name: str, config: Any = None, preset: str = "default") -> Renderer:
    cls = get_renderer(name)
    ok, why = availability(cls)
    if not ok:
        raise UgnaError(f"renderer {name!r} cannot run here: {why}")
    return cls(config if config is not None else renderer_config(name, preset))


# -- fitted renderer directories ------------------------------------------------------------
RENDERER_INFO = "renderer.json"


def save_fitted(renderer: Renderer, path: Path, info: dict) -> None:
    """Save a fitted renderer with a ``renderer.json`` naming it (written last, atomically)."""
    import json

    from ugna.data.imageio import atomic_write_bytes
    from ugna.presets import config_to_plain

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    renderer.save(path)
    doc = {"renderer": renderer.spec.name, "config": config_to_plain(renderer.config), **info}
    atomic_write_bytes(path / RENDERER_INFO, json.dumps(doc, indent=2).encode())


def fitted_info(path: Path) -> dict | None:
    """The ``renderer.json`` of a fitted renderer directory (None if it has none); a damaged
    one is an error naming it."""
    from ugna.data.files import read_json_object

    p = Path(path) / RENDERER_INFO
    if not p.is_file():
        return None
    info = read_json_object(p, RENDERER_INFO)
    if not isinstance(info.get("renderer"), str):
        raise UgnaError(f"{p}: {RENDERER_INFO} names no renderer (its 'renderer' key); refit "
                        "with `ugna fit`")
    return info


def load_fitted(path: Path) -> Renderer:
    """Load a renderer directory written by `save_fitted` (`ugna fit`). Whatever a backend's
    loader trips over in a damaged directory is one error naming the directory."""
    info = fitted_info(path)
    if info is None:
        raise UgnaError(f"{path}: not a fitted renderer directory (no {RENDERER_INFO}); "
                        "make one with `ugna fit`")
    cls = get_renderer(info["renderer"])
    try:
        return cls.load(Path(path))
    except UgnaError:
        raise
    except Exception as e:  # a backend's own KeyError/RuntimeError on a damaged file
        raise UgnaError(f"{path}: the fitted {info['renderer']} renderer is damaged "
                        f"({type(e).__name__} loading it); refit it with `ugna fit`") from None


def fit_or_load(name: str, store, out: Path, preset: str, refit: bool = False,
                progress: bool = True, overrides: dict | None = None,
                device: str = DEFAULT_DEVICE, config: Any = None) -> tuple[Renderer, float]:
    """(renderer, fit seconds): `name` fitted on the real train frames of `store` (a frame
    store) and saved into `out`, unless a matching fit is there (same data, preset and config
    `overrides`), which is loaded; either way on `device` (auto | cpu | cuda | cuda:N, see
    `Renderer.to`; where it was fitted does not matter). `config`: the config of `preset` with
    `overrides` already resolved by the caller (default: `renderer_config` reads it). Fitting
    holds `out`'s lock: a second process fitting into it is refused at once, naming the first
    one's PID."""
    import time

    from ugna.data.locking import hold

    where = resolve_device(device)
    info = fitted_info(out)
    overrides = dict(overrides or {})
    same = (info and info.get("data") == str(store.root.resolve())
            and info.get("preset") == preset and info.get("overrides", {}) == overrides)
    if same and not refit:
        return load_fitted(out).to(where), float(info.get("fit_seconds", float("nan")))
    if config is None:
        config = renderer_config(name, preset, overrides)
    renderer = create_renderer(name, config).to(where)
    train = store.frames(split="train", synthetic=False)
    with hold(out, "renderer directory", create=True):
        t0 = time.perf_counter()
        report = renderer.fit(train, store, out, progress=progress)
        seconds = time.perf_counter() - t0
        save_fitted(renderer, out, {"data": str(store.root.resolve()), "preset": preset,
                                    "overrides": overrides,
                                    "fit_seconds": seconds, "fit_frames": report.frames,
                                    "details": report.details})
    return renderer, seconds


def read_saved_state(path: Path, state_file: str, schema_version: int, name: str) -> dict:
    """The JSON state a backend's `save` wrote into directory `path` (`state_file`), checked
    for its schema version; one `UgnaError` naming the file otherwise."""
    from ugna.data.files import read_json_object

    state = Path(path) / state_file
    if not state.is_file():
        raise UgnaError(f"{path}: no {state_file}; not a saved {name} renderer")
    doc = read_json_object(state, state_file)
    if doc.get("schema_version") != schema_version:
        raise UgnaError(f"{state}: schema version {doc.get('schema_version')!r}, "
                        f"expected {schema_version}")
    return doc
