"""`generate_world`: build, check and render the embedded world into a new frame store.

Steps: resolve the config; lay out every scene (meshes + textures); draw each session's
appearance and transient objects; place every session's cameras; check that every query has a
positive in its split's database; write ``world/`` (GLBs + world.json); render all frames
through `World` (the oracle's own code path) into the store, one transaction per batch. All of it
happens in ``OUT.partial-<pid>``, renamed to OUT at the end, so OUT is complete or absent.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from ugna.data.frame import Frame
from ugna.data.imageio import encode_png
from ugna.data.positives import Thresholds, positives
from ugna.data.store import MANIFEST, FrameStore
from ugna.data.synth.appearance import random_appearance
from ugna.data.synth.config import WorldConfig, load_world_config
from ugna.data.synth.layout import build_scene, rng_for, transient_objects
from ugna.data.synth.trajectories import session_views, view_camera
from ugna.data.synth.world import WORLD_DIR, WORLD_JSON, load_world, write_world
from ugna.errors import UgnaError
from ugna.presets import config_to_plain

GENERATOR_VERSION = 1
"""Bumped whenever the same (preset, seed) would give different images; cached worlds regenerate."""
FRAME_NAME = "<scene>/<session>/<index:04d>-<kind>.png"
VIEWPOINT_GROUPS = {"aligned": "aligned", "shifted": "shifted"}
"""Viewpoint group -> the query trajectory whose sessions form it (report Recall@1 per group)."""


@dataclass
class WorldPlan:
    """Everything the generator decided, before rendering."""

    cfg: WorldConfig
    seed: int
    scenes: list  # [SceneBuild]
    frames: list[Frame]  # without images, in render order (session-major)
    world_doc: dict


def plan_world(cfg: WorldConfig, seed: int) -> WorldPlan:
    """Lay out scenes, appearances, transients and cameras (deterministic in `seed`)."""
    scenes = [build_scene(cfg, seed, i) for i in range(cfg.n_scenes)]
    keys = list(dict.fromkeys(s.appearance_key for s in cfg.sessions))
    appearances = {k: random_appearance(rng_for(seed, "appearance", k), cfg).to_dict() for k in keys}
    transients = {k: {s.name: transient_objects(cfg, rng_for(seed, "transients", k, s.name))
                      for s in scenes} for k in keys}
    frames = [f for spec in cfg.sessions for s in scenes for f in _session_frames(cfg, seed, spec, s)]
    doc = {"render": {"zfar": cfg.zfar}, "seed": seed,
           "scenes": {s.name: s.summary for s in scenes}, "appearances": appearances,
           "sessions": {spec.name: spec.appearance_key for spec in cfg.sessions},
           "transients": transients}
    return WorldPlan(cfg, seed, scenes, frames, doc)


def _session_frames(cfg: WorldConfig, seed: int, spec, scene) -> list[Frame]:
    views = session_views(cfg, spec.trajectory, rng_for(seed, "trajectory", spec.name, scene.name))
    return [Frame(name=f"{scene.name}/{spec.name}/{i:04d}-{v.kind}.png",
                  camera=view_camera(cfg, v, scene.transform), scene=scene.name,
                  session=spec.name, split=spec.split, role=spec.role)
            for i, v in enumerate(views)]


def check_positives(frames: list[Frame], cfg: WorldConfig) -> None:
    """Raise `UgnaError` unless every query has a positive in its split's database."""
    th = Thresholds(cfg.pos_dist, cfg.neg_dist, cfg.pos_angle)
    for split in sorted({f.split for f in frames}):
        q = [f for f in frames if f.split == split and f.role == "query"]
        db = [f for f in frames if f.split == split and f.role == "database"]
        missing = [f.name for f, p in zip(q, positives(q, db, th)) if len(p) == 0]
        if missing:
            raise UgnaError(f"world config: {len(missing)} {split} queries have no positive "
                            f"({th.describe()}), e.g. {missing[0]}; densify the {split} database "
                            "(frame_spacing, test_db_spacing, test_db_yaws_deg) or widen pos_dist / "
                            "pos_angle")


def store_meta(plan: WorldPlan, preset: str) -> dict:
    cfg = plan.cfg
    return {"format": "synth", "generator_version": GENERATOR_VERSION, "preset": preset,
            "seed": plan.seed, "config": config_to_plain(cfg), "pos_dist": cfg.pos_dist,
            "neg_dist": cfg.neg_dist, "pos_angle": cfg.pos_angle,
            "world": f"{WORLD_DIR}/{WORLD_JSON}", "scenes": [s.name for s in plan.scenes],
            "sessions": {s.name: {"split": s.split, "role": s.role, "trajectory": s.trajectory,
                                  "appearance": s.appearance_key} for s in cfg.sessions},
            "viewpoint_groups": {g: [s.name for s in cfg.sessions if s.role == "query"
                                     and s.trajectory == traj] for g, traj in VIEWPOINT_GROUPS.items()},
            "frame_name": FRAME_NAME}


def generate_world(out: str | Path, preset: str = "default", seed: int = 0, progress: bool = True,
                   overrides: dict | None = None, force: bool = False) -> FrameStore:
    """Generate the embedded world into a new frame store at `out` and return it (open).

    Same (preset, overrides, seed) on the same machine and GL platform -> identical poses and
    images. Refuses an existing `out` unless `force`. Shows a progress bar, prints nothing else.
    """
    out = Path(out)
    if out.exists() and not force:
        raise UgnaError(f"{out} already exists; pass force=True (--force) to replace it")
    cfg = load_world_config(preset, overrides)
    plan = plan_world(cfg, seed)
    check_positives(plan.frames, cfg)
    tmp = out.with_name(f"{out.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        write_world(tmp / WORLD_DIR, plan.world_doc, {s.name: s.meshes for s in plan.scenes})
        with FrameStore.create(tmp, store_meta(plan, preset)) as store:
            render_into(store, plan.frames, cfg.write_batch, progress)
            store.set_meta({"gl_platform": os.environ.get("PYOPENGL_PLATFORM")})  # images match per platform
        _publish(tmp, out, force)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return FrameStore.open(out)


def render_into(store: FrameStore, frames: list[Frame], batch: int, progress: bool) -> None:
    """Render `frames` with the store's own world, adding them in batches (one transaction each).

    PNG encoding of one batch runs in a helper thread (zlib releases the GIL) while the next
    batch renders; the store writes stay in this thread.
    """
    from concurrent.futures import ThreadPoolExecutor

    from tqdm import tqdm

    def encode(chunk, rgb):
        return list(zip(chunk, [encode_png(img) for img in rgb]))

    with (tqdm(total=len(frames), desc="rendering world", unit="frame", disable=not progress) as bar,
          load_world(store.root) as world, ThreadPoolExecutor(1) as pool):
        pending = None
        for start in range(0, len(frames), batch):
            chunk = frames[start:start + batch]
            rgb = _render_grouped(world, chunk, bar)
            if pending is not None:
                store.add(pending.result())
            pending = pool.submit(encode, chunk, rgb)
        if pending is not None:
            store.add(pending.result())


def _render_grouped(world, frames: list[Frame], bar, step: int = 32) -> list:
    """Render frames session by session (frames arrive session-major), keeping their order."""
    images: list = [None] * len(frames)
    for session in dict.fromkeys(f.session for f in frames):
        idx = [i for i, f in enumerate(frames) if f.session == session]
        for j in range(0, len(idx), step):
            part = idx[j:j + step]
            rgb, _ = world.render([frames[i].camera for i in part], session=session, depth=False)
            for i, img in zip(part, rgb):
                images[i] = img
            bar.update(len(part))
    return images


def _publish(tmp: Path, out: Path, force: bool) -> None:
    """Move the finished dataset into place (replacing `out` only with `force`)."""
    old = None
    if out.exists():
        if not force:
            raise UgnaError(f"{out} appeared while generating; not replacing it")
        old = out.with_name(f"{out.name}.old-{os.getpid()}")
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def default_world(cache_dir: str | Path | None = None, progress: bool = True) -> Path:
    """The world ``ugna train`` uses without ``--data``: generated once into the cache, reused.

    Cache: `cache_dir`, else ``$UGNA_CACHE``, else ``~/.cache/ugna``; folder
    ``world-default-seed0``. A cached world from another generator version is regenerated.
    """
    root = Path(cache_dir or os.environ.get("UGNA_CACHE") or Path.home() / ".cache" / "ugna")
    path = root / "world-default-seed0"
    if _is_current(path):
        return path
    root.mkdir(parents=True, exist_ok=True)
    try:
        generate_world(path, "default", seed=0, progress=progress, force=path.exists()).close()
    except UgnaError:
        if not _is_current(path):  # another process may have just published it
            raise
    return path


def _is_current(path: Path) -> bool:
    if not (path / MANIFEST).is_file():
        return False
    with FrameStore.open(path) as store:
        return store.meta.get("generator_version") == GENERATOR_VERSION

