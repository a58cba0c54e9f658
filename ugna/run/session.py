"""One run's set-up, done once: `RunSession`.

A session is a new run (`RunSession.create`) or a run continued from its directory
(`RunSession.resume`). Entering it (``with session:``) takes the run directory's lock on rank 0
(one writer per run; the lock refuses a directory that is not new or empty, and removes a new
one again when anything fails before its config is saved), then validates every input of a
new run exactly once, on rank 0, before anything is fitted or written: the device exists, the
dataset (resolved to an absolute path; empty = the embedded default world) can be trained and
evaluated, the trunk weights load, and the renderer's name, preset and any cached fit are
sound. Then it fits or loads the renderer the paradigm needs (`prepare_synthesis`, cached
outside the run), builds the paradigm and, for a new run, saves its config. `RunSession.run` hands the run to the
`ugna.run.loop.Trainer` and returns its test result.

`ugna.run.pipeline` composes session -> trainer -> report; `start_run` / `resume_run` are the
same session for callers that bring their own `EpochHooks` (no renderer).
"""
from __future__ import annotations

import hashlib
import os
from contextlib import nullcontext
from dataclasses import replace
from pathlib import Path

from ugna.distributed import World
from ugna.errors import UgnaError
from ugna.render import Renderer
from ugna.run.config import RunConfig, load_run_config, save_run_config
from ugna.run.loop import (EpochHooks, Trainer, check_new_run_dir, check_run_inputs,
                           resolve_data, run_device, run_dir_lock)
from ugna.synthesis.paradigms import Synthesis, paradigm_class
from ugna.synthesis.views import RunStore, SyntheticViews
from ugna.vpr.checkpoint import checkpoint_path

RUN_INFO = "run-info.json"


def needs_renderer(cfg: RunConfig) -> bool:
    """Whether the run's paradigm or data organisation renders views."""
    from ugna.synthesis.organisation import ORGANISATIONS

    return paradigm_class(cfg.paradigm).renders or ORGANISATIONS[cfg.organisation()].base_renders


def renderer_cache_dir(cfg: RunConfig) -> Path:
    """Where the run's fitted renderer lives: ``renderer_dir`` if set, else the cache, keyed
    by the dataset path, the renderer and its preset."""
    s = cfg.synthesis
    if s.renderer_dir:
        return Path(s.renderer_dir)
    root = Path(os.environ.get("UGNA_CACHE") or Path.home() / ".cache" / "ugna")
    key = hashlib.sha256(str(Path(cfg.data).resolve()).encode()).hexdigest()[:12]
    return root / "renderers" / key / f"{s.renderer}-{s.renderer_preset}"


def quality_oracle(cfg: RunConfig, store) -> Renderer | None:
    """The oracle that scores a run's views: fitted once per dataset into the renderer cache
    (its default preset), None where the dataset is not an embedded world."""
    from ugna.render import fit_or_load

    oracle_cfg = replace(cfg, synthesis=replace(cfg.synthesis, renderer="oracle",
                                                renderer_preset="default", renderer_dir=""))
    try:
        return fit_or_load("oracle", store, renderer_cache_dir(oracle_cfg), "default",
                           refit=False, progress=False, device="cpu")[0]
    except UgnaError:  # no world/ folder: nothing to score against
        return None


def prepare_synthesis(cfg: RunConfig, progress: bool = True,
                      renderer_cfg=None) -> tuple[Synthesis, dict]:
    """Fit or load the renderer the run needs (none for regular/yu with regular organisation),
    and on an embedded world the oracle that scores its views (`quality_oracle`).
    `renderer_cfg`: its config as `check_new_run` resolved it (None: read from its preset)."""
    if not needs_renderer(cfg):
        return Synthesis(), {}
    from ugna.data.store import FrameStore
    from ugna.render import fit_or_load

    out = renderer_cache_dir(cfg)
    with FrameStore.open(cfg.data) as store:
        if progress:
            print(f"renderer {cfg.synthesis.renderer} ({cfg.synthesis.renderer_preset}): {out}",
                  flush=True)
        renderer, fit_s = fit_or_load(cfg.synthesis.renderer, store, out,
                                      cfg.synthesis.renderer_preset, refit=False, progress=progress,
                                      device=cfg.train.device, config=renderer_cfg)
        oracle = renderer if renderer.spec.exact else quality_oracle(cfg, store)
    return (Synthesis(renderer, cfg.synthesis.renderer, out, oracle=oracle),
            {"renderer_dir": str(out), "renderer_fit_s": fit_s})


def check_new_run(cfg: RunConfig, run_dir: Path | None, progress: bool,
                  renderer: bool = True) -> tuple[RunConfig, object]:
    """A new run's inputs, checked before anything is fitted or written (module docstring):
    (`cfg` with its dataset resolved, the renderer's config resolved from its preset, or None
    where the run renders nothing). `run_dir`: also check that it is new or empty (None: the
    caller's lock checks it); `renderer`: also check the renderer the run would fit or load."""
    if run_dir is not None:
        check_new_run_dir(run_dir)
    run_device(cfg)  # a device this machine lacks fails before the default world is made
    cfg = resolve_data(cfg, progress)
    check_run_inputs(cfg)
    if not (renderer and needs_renderer(cfg)):
        return cfg, None
    from ugna.render import fitted_info, renderer_config

    renderer_cfg = renderer_config(cfg.synthesis.renderer, cfg.synthesis.renderer_preset)
    fitted_info(renderer_cache_dir(cfg))
    return cfg, renderer_cfg


class RunSession:
    """One run, set up once (module docstring). Use ``with RunSession.create(...) as s:
    result = s.run()``; every rank of a distributed run makes the same session (rank 0 checks,
    locks and writes)."""

    def __init__(self, run_dir: Path, cfg: RunConfig, new: bool, progress: bool, world: World,
                 hooks: EpochHooks | None = None, checked: bool = False):
        self.run_dir, self.cfg, self.new, self.checked = Path(run_dir), cfg, new, checked
        self.progress, self.world = progress, world
        self.hooks = hooks
        self.own_hooks = hooks is None  # the session builds the paradigm and its renderer
        self.synthesis, self.info = Synthesis(), {}
        self._lock = nullcontext()

    @classmethod
    def create(cls, cfg: RunConfig, run_dir: str | Path, progress: bool = True,
               world: World | None = None, hooks: EpochHooks | None = None,
               checked: bool = False) -> "RunSession":
        """A new run of `cfg` into `run_dir`; its inputs are checked on entering, under the
        lock (`checked`: they were, by the launcher of a multi-process run, and `cfg` is
        resolved)."""
        return cls(Path(run_dir), cfg, True, progress, world or World(), hooks, checked)

    @classmethod
    def resume(cls, run_dir: str | Path, progress: bool = True, world: World | None = None,
               hooks: EpochHooks | None = None) -> "RunSession":
        """The run in `run_dir`, continued from its last checkpoint (or started, without one)."""
        run_dir = Path(run_dir)  # every rank reads the saved config (no collective yet)
        return cls(run_dir, load_run_config(run_dir), False, progress, world or World(), hooks)

    def __enter__(self) -> "RunSession":
        world = self.world
        self._lock = run_dir_lock(self.run_dir, new=self.new) if world.is_main else nullcontext()
        self._lock.__enter__()
        try:
            renderer_cfg = None
            if self.new and not self.checked:  # the lock checked that the directory is free
                self.cfg, renderer_cfg = world.on_main(
                    lambda: check_new_run(self.cfg, None, self.progress, self.own_hooks))
            if self.own_hooks:
                self.synthesis, self.info = world.rank0_first(
                    lambda: prepare_synthesis(self.cfg, self.progress and world.is_main,
                                              renderer_cfg))
                self.hooks = paradigm_class(self.cfg.paradigm)(self.synthesis)
            if self.new and world.is_main:
                save_run_config(self.cfg, self.run_dir)
        except BaseException as e:
            if not self._lock.__exit__(type(e), e, e.__traceback__):
                raise
        return self

    def __exit__(self, *exc) -> bool | None:
        return self._lock.__exit__(*exc)

    def run(self) -> dict:
        """Train (or continue) to the end and evaluate the best checkpoint on the test split."""
        resume = not self.new and self.world.on_main(
            lambda: checkpoint_path(self.run_dir, "last").is_file())
        opener = _run_store_opener(self.info, self.world) if self.own_hooks else None
        trainer = Trainer(self.cfg, self.run_dir, self.hooks, self.progress, opener, self.world)
        return trainer.run(resume)


def start_run(cfg: RunConfig, run_dir: str | Path, hooks: EpochHooks, progress: bool = True,
              world: World | None = None) -> dict:
    """Train a new run of `cfg` with `hooks` into `run_dir` (new or empty); the test result."""
    with RunSession.create(cfg, run_dir, progress, world, hooks) as session:
        return session.run()


def resume_run(run_dir: str | Path, hooks: EpochHooks, progress: bool = True,
               world: World | None = None) -> dict:
    """Continue the run in `run_dir` with `hooks` from its last checkpoint; the test result."""
    with RunSession.resume(run_dir, progress, world, hooks) as session:
        return session.run()


def _run_store_opener(info: dict, world: World):
    """How the trainer opens its store: the dataset with the run's views overlaid (and the
    run's renderer facts and world size recorded in RUN_DIR/run-info.json, once the directory
    exists; by rank 0, the views' writer)."""
    def open_store(data: str, run_dir: Path) -> RunStore:
        from ugna.data.store import FrameStore

        if world.is_main:
            _record_world(Path(run_dir), info, world.size)
        base = FrameStore.open(data)
        return RunStore(base, SyntheticViews(run_dir, base.meta, writer=world.is_main))
    return open_store


def _record_world(run_dir: Path, info: dict, size: int) -> None:
    from ugna.data.files import read_json_object

    path = run_dir / RUN_INFO
    sizes = (read_json_object(path, RUN_INFO) if path.is_file() else {}).get("world_sizes", [])
    write_info(run_dir, {**info, "world_size": size, "world_sizes": [*sizes, size]})


def write_info(run_dir: Path, info: dict) -> dict:
    """Merge `info` into RUN_DIR/run-info.json (atomic); returns the merged record."""
    import json

    from ugna.data.files import read_json_object
    from ugna.data.imageio import atomic_write_bytes

    path = run_dir / RUN_INFO
    merged = {**(read_json_object(path, RUN_INFO) if path.is_file() else {}), **info}
    atomic_write_bytes(path, json.dumps(merged, indent=2).encode())
    return merged
