"""`ugna train`: the whole pipeline of one run, wired together.

1. the dataset (`--data`, else the embedded default world, generated and cached once);
2. the renderer, when the paradigm or the data organisation synthesises views: fitted on the
   real training frames once and cached outside the run (`SynthesisConfig.renderer_dir`), so
   every later run on the same data and preset reuses it; it fits and renders on the run's
   device (``train.device``), as the VPR and UE networks train there;
3. the paradigm (`ugna.synthesis.paradigms`) with the run's own store of synthetic views
   (``RUN_DIR/views``, overlaid on the dataset: `ugna.synthesis.views.RunStore`);
4. the VPR epoch loop (`ugna.run.loop`): early stopping, checkpoints, exact resume; the UE
   network is trained inside the loop when the ugna paradigm first needs it (``RUN_DIR/ue``);
5. the test evaluation and ``report.md`` (config, timings, Recall@N table, plot, views made).

Several processes (issue 18): ``train(..., nproc=N)`` (``ugna train --nproc N``) checks the
inputs and fits the renderer in this process, then starts N ranks on this machine with
`ugna.distributed.launch_local` (torch.multiprocessing spawn, gloo on the CPU, NCCL with one
GPU per rank on CUDA) and reads the result the run directory holds when they finish. Under
torchrun each process is already a rank: ``train(..., world=World.from_env())``. Either way
rank 0 holds the run directory's lock and writes everything; the run records its world size
in ``run-info.json`` (``world_size``, and ``world_sizes`` of every invocation) and report.md.
`resume` continues with the world size the run last ran with unless told otherwise.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import replace
from pathlib import Path

from ugna.distributed import (World, destroy_process_group, init_process_group,
                              launch_local)
from ugna.errors import UgnaError
from ugna.render import Renderer
from ugna.synthesis.paradigms import Synthesis, paradigm_class
from ugna.synthesis.views import RunStore, SyntheticViews
from ugna.run.config import RunConfig, load_run_config
from ugna.run.loop import (check_new_run_dir, check_run_inputs, main_lock, resolve_data,
                           resume_run, run_device, run_dir_lock, start_run)

REPORT = "report.md"
RUN_INFO = "run-info.json"
VIEWS_QUALITY = "views-quality.json"


def needs_renderer(cfg: RunConfig) -> bool:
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


def prepare_synthesis(cfg: RunConfig, progress: bool = True) -> tuple[Synthesis, dict]:
    """Fit or load the renderer the run needs (none for regular/yu with regular organisation),
    and on an embedded world the oracle that scores its views (`quality_oracle`)."""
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
                                      device=cfg.train.device)
        oracle = renderer if cfg.synthesis.renderer == "oracle" else quality_oracle(cfg, store)
    return (Synthesis(renderer, cfg.synthesis.renderer, out, oracle=oracle),
            {"renderer_dir": str(out), "renderer_fit_s": fit_s})


def _run_store_opener(info: dict, world: World):
    """How the loop opens its store: the dataset with the run's views overlaid (and the run's
    renderer facts and world size recorded in RUN_DIR/run-info.json, once the directory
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
    _write_info(run_dir, {**info, "world_size": size, "world_sizes": [*sizes, size]})


def check_inputs(cfg: RunConfig) -> None:
    """Everything a run reads, checked before it makes anything: the dataset, the trunk
    weights, and the renderer (its name, preset, and a cached fit's renderer.json)."""
    check_run_inputs(cfg)
    if needs_renderer(cfg):
        from ugna.render import fitted_info, get_renderer, renderer_config

        get_renderer(cfg.synthesis.renderer)
        renderer_config(cfg.synthesis.renderer, cfg.synthesis.renderer_preset)
        fitted_info(renderer_cache_dir(cfg))


def _checked(cfg: RunConfig, out: Path, progress: bool) -> RunConfig:
    """A new run's inputs, checked before anything is made; `cfg` with its dataset resolved."""
    check_new_run_dir(out)
    run_device(cfg)  # a device this machine lacks fails before the default world is made
    cfg = resolve_data(cfg, progress)
    check_inputs(cfg)
    return cfg


def train(cfg: RunConfig, out: str | Path, progress: bool = True, nproc: int = 1,
          world: World | None = None) -> dict:
    """Run `cfg` into the new run directory `out` (locked while it runs: one writer);
    returns the test result. `nproc` > 1: that many ranks on this machine; `world`: this
    process's rank of a run started by torchrun (see the module docstring)."""
    out, world = Path(out), world or World()
    if nproc > 1 and not world.distributed:
        cfg = _checked(cfg, out, progress)
        prepare_synthesis(cfg, progress)  # fit the renderer once, here; the ranks load it
        return _launch(_train_rank, (cfg, str(out), progress), nproc, out)
    with _process_group(world, cfg):
        t0 = time.perf_counter()
        cfg = world.on_main(lambda: _checked(cfg, out, progress))
        with main_lock(out, True, world):
            synthesis, info = world.rank0_first(lambda: prepare_synthesis(cfg, progress
                                                                          and world.is_main))
            paradigm = paradigm_class(cfg.paradigm)(synthesis)
            result = start_run(cfg, out, paradigm, progress,
                               open_store=_run_store_opener(info, world), world=world)
            return _finish(out, cfg, result, time.perf_counter() - t0, world, synthesis)


def resume(run_dir: str | Path, progress: bool = True, nproc: int | None = None,
           world: World | None = None) -> dict:
    """Continue a killed run (`ugna train --resume`); nothing finished is redone. A run that
    another process is running (or resuming) is refused, naming its PID. `nproc`: ranks on
    this machine (None = the world size the run last ran with); `world`: as `train`'s."""
    run_dir, world = Path(run_dir), world or World()
    cfg = load_run_config(run_dir)
    nproc = recorded_world_size(run_dir) if nproc is None else nproc
    if nproc > 1 and not world.distributed:
        _check_free(run_dir)
        prepare_synthesis(cfg, progress)
        return _launch(_resume_rank, (str(run_dir), progress), nproc, run_dir)
    with _process_group(world, cfg), main_lock(run_dir, False, world):
        t0 = time.perf_counter()
        synthesis, info = world.rank0_first(lambda: prepare_synthesis(cfg, progress
                                                                      and world.is_main))
        paradigm = paradigm_class(cfg.paradigm)(synthesis)
        result = resume_run(run_dir, paradigm, progress,
                            open_store=_run_store_opener(info, world), world=world)
        return _finish(run_dir, cfg, result, time.perf_counter() - t0, world, synthesis)


def recorded_world_size(run_dir: Path) -> int:
    """The world size a run last ran with (run-info.json; 1 for runs without it)."""
    from ugna.data.files import read_json_object

    path = Path(run_dir) / RUN_INFO
    return int((read_json_object(path, RUN_INFO) if path.is_file() else {}).get("world_size", 1))


def _check_free(run_dir: Path) -> None:
    """Refuse at once (naming the holder's PID) a run another process is running."""
    with run_dir_lock(run_dir, new=False):
        pass


class _process_group:
    """Join the run's process group for the block (a no-op for one process)."""

    def __init__(self, world: World, cfg: RunConfig):
        self.world, self.cfg = world, cfg

    def __enter__(self) -> None:
        if self.world.distributed:
            init_process_group(self.world, run_device(self.cfg, self.world).type)

    def __exit__(self, *exc) -> None:
        if self.world.distributed:
            destroy_process_group()


def _launch(fn, args: tuple, nproc: int, run_dir: Path) -> dict:
    """`fn(*args)` on `nproc` local ranks; the run's test result from its directory."""
    from ugna.data.files import read_json_object

    launch_local(fn, args, nproc)
    return read_json_object(run_dir / "eval-test.json", "eval-test.json")


def _train_rank(cfg: RunConfig, out: str, progress: bool) -> None:
    train(cfg, out, progress, world=World.from_env())


def _resume_rank(run_dir: str, progress: bool) -> None:
    resume(run_dir, progress, world=World.from_env())


def _write_info(run_dir: Path, info: dict) -> dict:
    """Merge `info` into RUN_DIR/run-info.json (atomic); returns the merged record."""
    from ugna.data.files import read_json_object
    from ugna.data.imageio import atomic_write_bytes

    path = run_dir / RUN_INFO
    merged = {**(read_json_object(path, RUN_INFO) if path.is_file() else {}), **info}
    atomic_write_bytes(path, json.dumps(merged, indent=2).encode())
    return merged


def quality_oracle(cfg: RunConfig, store) -> Renderer | None:
    """The oracle that scores a run's views (`synthesis_record`): fitted once per dataset into
    the renderer cache (its default preset), None where the dataset is not an embedded world."""
    from ugna.render import fit_or_load

    oracle_cfg = replace(cfg, synthesis=replace(cfg.synthesis, renderer="oracle",
                                                renderer_preset="default", renderer_dir=""))
    try:
        return fit_or_load("oracle", store, renderer_cache_dir(oracle_cfg), "default",
                           refit=False, progress=False, device="cpu")[0]
    except UgnaError:  # no world/ folder: nothing to score against
        return None


def synthesis_record(run_dir: Path, cfg: RunConfig, history: list[dict], info: dict,
                     synthesis: Synthesis | None = None) -> dict | None:
    """``RUN_DIR/views-quality.json`` of a run that synthesised views (None for one that did
    not): the renderer, its fit seconds, what rendering cost the run (``render_ms_per_view``
    over every view it rendered, from metrics.jsonl) and, on a dataset the oracle can draw
    (the embedded world), `views_quality` of the views its store holds."""
    from ugna.data.imageio import atomic_write_bytes
    from ugna.data.store import FrameStore
    from ugna.synthesis.quality import views_quality
    from ugna.synthesis.views import VIEWS_DIR

    views_dir = run_dir / VIEWS_DIR
    if not needs_renderer(cfg) or not views_dir.is_dir():
        return None
    rendered = sum(r.get("rendered", 0) for r in history)
    seconds = sum(r.get("render_s", 0.0) for r in history)
    record = {"renderer": cfg.synthesis.renderer, "renderer_preset": cfg.synthesis.renderer_preset,
              "renderer_fit_s": info.get("renderer_fit_s"), "rendered": rendered,
              "render_ms_per_view": round(1000 * seconds / rendered, 2) if rendered else None}
    with FrameStore.open(cfg.data) as store, FrameStore.open(views_dir) as views:
        oracle = (synthesis.oracle if synthesis is not None and synthesis.oracle is not None
                  else quality_oracle(cfg, store))
        if oracle is None:
            record["quality"] = "not scored: the oracle draws only embedded-world datasets"
        else:
            record.update(views_quality(views, store, oracle))
    atomic_write_bytes(run_dir / VIEWS_QUALITY, (json.dumps(record, indent=2) + "\n").encode())
    return record


def _finish(run_dir: Path, cfg: RunConfig, result: dict, seconds: float,
            world: World | None = None, synthesis: Synthesis | None = None) -> dict:
    """Rank 0: the invocation's wall time into run-info.json, views-quality.json
    (`synthesis_record`) and report.md."""
    if world is not None and not world.is_main:
        return result
    from ugna.data.imageio import atomic_write_bytes
    from ugna.report.run import run_report
    from ugna.vpr.evaluate import short_thresholds

    info = _write_info(run_dir, {"wall_s_last_invocation": seconds})
    history = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    quality = synthesis_record(run_dir, cfg, history, info, synthesis)
    text = run_report(run_dir.name, cfg, result, info, history,
                      short_thresholds(result["thresholds"]), quality)
    atomic_write_bytes(run_dir / REPORT, text.encode())
    return result


def check_resume_args(given: list[str]) -> None:
    if given:
        raise UgnaError(f"--resume continues the run's saved config; drop {', '.join(given)}")
