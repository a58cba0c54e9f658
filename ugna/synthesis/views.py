"""Synthetic views of one training run: their own frame store inside the run directory, and
the dataset seen through it.

A run never writes into its dataset (the embedded world is shared by every run): the views a
paradigm synthesises go to ``RUN_DIR/views/``, a `FrameStore` of synthetic frames only, each
with its provenance (renderer, epoch, source query, uncertainty). `RunStore` overlays it on the
dataset's store: real frames come from the dataset, synthetic ones from the run, and frame
keys are ``(synthetic, id)`` so ids of the two stores never collide in the image cache.

Epoch bookkeeping: a view made by the paradigm's ``after_epoch(e)`` hook carries ``epoch=e``
(views made before training carry 0). A run killed while rendering resumes from the
checkpoint of epoch ``c``: the paradigm never trains on views of a later epoch
(`Paradigm._in_use`) and its next ``after_epoch`` removes them before it renders that epoch's
views again from the same seeded state.

A distributed run has one writer: rank 0 opens the views as their store's writer; every other
rank opens them with ``writer=False`` and reads what rank 0 adds (its `add` and `discard`
only keep the rank's image cache in step and store nothing).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ugna.cameras import Camera
from ugna.data.frame import Frame, Provenance
from ugna.data.store import MANIFEST, FrameStore
from ugna.render import Appearance, Renderer

VIEWS_DIR = "views"


@dataclass(frozen=True)
class ViewRequest:
    """One view to synthesise: where, in whose appearance, and why."""

    name: str  # unique frame name in the run's view store
    camera: Camera
    scene: str
    appearance_of: Frame  # the real frame whose appearance (image, session) is rendered
    provenance: Provenance


class SyntheticViews:
    """The run's store of synthetic frames (``RUN_DIR/views``)."""

    def __init__(self, run_dir: Path, meta: dict, folder: str = VIEWS_DIR, writer: bool = True):
        root = Path(run_dir) / folder
        self.writer = writer
        self.store = (FrameStore.open(root) if (root / MANIFEST).is_file() or not writer
                      else FrameStore.create(root, meta=_views_meta(meta)))

    def frames(self, split: str | None = None) -> list[Frame]:
        return self.store.frames(split=split)

    def names(self) -> set[str]:
        return {f.name for f in self.store.frames()}

    def add(self, items: Sequence[tuple[ViewRequest, np.ndarray]], role: str = "database") -> list[Frame]:
        """Store rendered images [H, W, 3] uint8 as synthetic train frames of `role`."""
        frames = [(Frame(name=r.name, camera=r.camera, scene=r.scene,
                         session=r.appearance_of.session, split="train", role=role,
                         synthetic=True, provenance=r.provenance), img) for r, img in items]
        return self.store.add(frames) if self.writer else [f for f, _ in frames]

    def discard(self, frames: Sequence[Frame], cache=None) -> int:
        """Remove views (and drop them from `cache`, an `ImageCache`, when given)."""
        if cache is not None:
            cache.forget(frames)
        return self.store.remove(frames) if self.writer else len(frames)

    def close(self) -> None:
        self.store.close()


def _views_meta(meta: dict) -> dict:
    keep = ("pos_dist", "neg_dist", "pos_angle", "scenes", "sessions", "viewpoint_groups")
    return {k: meta[k] for k in keep if k in meta}


class RenderCache(SyntheticViews):
    """Renders that depend only on the fitted renderer (the training poses), kept in a frame
    store beside it so that every run on the same renderer copies instead of rendering.

    Concurrent runs on one renderer (``ugna experiment --jobs``) share it: opening waits while
    another process holds it (it is filling it), then finds that one's renders."""

    def __init__(self, run_dir: Path, meta: dict, folder: str = VIEWS_DIR):
        from ugna.data.locking import wait_acquire

        self._wait_lock = wait_acquire(Path(run_dir) / folder, "training-pose render cache",
                                       create=True, reentrant=True)  # its frame store shares it
        try:
            super().__init__(run_dir, meta, folder)
        except BaseException:
            self._wait_lock.release()
            raise

    def close(self) -> None:
        super().close()
        self._wait_lock.release()

    def lookup(self, names: Sequence[str]) -> dict[str, bytes]:
        """name -> encoded image bytes of the cached renders among `names`."""
        wanted = set(names)
        return {f.name: self.store.image_path(f).read_bytes()
                for f in self.store.frames() if f.name in wanted}


class RunStore:
    """The dataset's store with the run's synthetic views overlaid (what the loop reads).

    Real frames (``synthetic=False``) come from `base`, synthetic ones from `views`; `meta`
    and `root` are the dataset's. Only the reading half of `FrameStore` is offered.
    """

    def __init__(self, base: FrameStore, views: SyntheticViews):
        self.base = base
        self.views = views

    @property
    def root(self) -> Path:
        return self.base.root

    @property
    def meta(self) -> dict:
        return self.base.meta

    def frames(self, split: str | None = None, role: str | None = None,
               session: str | None = None, scene: str | None = None,
               synthetic: bool | None = None) -> list[Frame]:
        out = []
        if synthetic in (None, False):
            out += self.base.frames(split, role, session, scene, synthetic=False)
        if synthetic in (None, True):
            out += self.views.store.frames(split, role, session, scene, synthetic=True)
        return out

    def image(self, frame: Frame) -> np.ndarray:
        return (self.views.store if frame.synthetic else self.base).image(frame)

    def close(self) -> None:
        self.views.close()
        self.base.close()

    def __enter__(self) -> "RunStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def render_views(renderer: Renderer, store, requests: Sequence[ViewRequest],
                 size: tuple[int, int]) -> list[np.ndarray]:
    """Render each request at `size` (H, W) with its source frame's appearance (image and
    session); requests sharing a source frame are rendered in one call."""
    h, w = size
    out: list[np.ndarray | None] = [None] * len(requests)
    groups: dict[object, list[int]] = {}
    for i, r in enumerate(requests):
        groups.setdefault((r.appearance_of.synthetic, r.appearance_of.id, r.appearance_of.name), []).append(i)
    for idx in groups.values():
        src = requests[idx[0]].appearance_of
        app = Appearance(image=store.image(src), session=src.session)
        cams = [requests[i].camera for i in idx]
        rgb = renderer.render(cams, appearance=app).rgb
        for j, i in enumerate(idx):
            out[i] = rgb[j]
    return out  # type: ignore[return-value]


def camera_at(camera: Camera, c2w: np.ndarray, size: tuple[int, int]) -> Camera:
    """`camera`'s intrinsics scaled to `size` (H, W), at pose `c2w`."""
    h, w = size
    return camera.scaled(w, h).with_pose(c2w)
