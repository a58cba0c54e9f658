"""`ugna train`: the whole pipeline of one run, composed of its parts.

`ugna.run.session.RunSession` sets the run up once (lock, every input checked, the dataset
resolved - else the embedded default world, generated and cached once - and the renderer the
paradigm needs fitted or loaded from its cache outside the run, on the run's device), then
`ugna.run.loop.Trainer` runs the epoch loop (the paradigm's hooks, early stopping,
checkpoints, exact resume; the UE network is trained inside it when the ugna paradigm first
needs it, ``RUN_DIR/ue``) and evaluates on the test split, and `_finish` writes
``views-quality.json`` and ``report.md`` (config, timings, Recall@N table, plot, views made).

Several processes: ``train(..., nproc=N)`` (``ugna train --nproc N``) checks the
inputs and fits the renderer in this process, then starts N ranks on this machine with
`ugna.distributed.launch_local` (torch.multiprocessing spawn, gloo on the CPU, NCCL with one
GPU per rank on CUDA) and reads the result the run directory holds when they finish. Under
torchrun each process is already a rank: ``train(..., world=World.from_env())``. Either way
rank 0 holds the run directory's lock and writes everything; the run records its world size
in ``run-info.json`` (``world_size``, and ``world_sizes`` of every invocation) and report.md.
`resume` continues with the world size the run last ran with unless told otherwise.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from ugna.distributed import (World, destroy_process_group, init_process_group,
                              launch_local)
from ugna.errors import UgnaError
from ugna.synthesis.paradigms import Synthesis
from ugna.run.config import RunConfig, load_run_config
from ugna.run.loop import run_device, run_dir_lock
from ugna.run.session import (RUN_INFO, RunSession, check_new_run, needs_renderer,
                              prepare_synthesis, quality_oracle, renderer_cache_dir, write_info)

__all__ = ["train", "resume", "needs_renderer", "prepare_synthesis", "quality_oracle",
           "renderer_cache_dir", "synthesis_record"]

REPORT = "report.md"
VIEWS_QUALITY = "views-quality.json"


def train(cfg: RunConfig, out: str | Path, progress: bool = True, nproc: int = 1,
          world: World | None = None) -> dict:
    """Run `cfg` into the new run directory `out` (locked while it runs: one writer);
    returns the test result. `nproc` > 1: that many ranks on this machine; `world`: this
    process's rank of a run started by torchrun (see the module docstring)."""
    out, world = Path(out), world or World()
    if nproc > 1 and not world.distributed:
        cfg, renderer_cfg = check_new_run(cfg, out, progress)  # once, here; the ranks trust it
        prepare_synthesis(cfg, progress, renderer_cfg)  # fit once, here; the ranks load it
        return _launch(_train_rank, (cfg, str(out), progress), nproc, out)
    return _run(RunSession.create(cfg, out, progress, world), world)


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
    return _run(RunSession.resume(run_dir, progress, world), world)


def _run(session: RunSession, world: World) -> dict:
    """The session's run inside the run's process group, then its report (rank 0)."""
    with _process_group(world, session.cfg):
        t0 = time.perf_counter()
        with session:
            result = session.run()
            return _finish(session.run_dir, session.cfg, result, time.perf_counter() - t0,
                           world, session.synthesis)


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
    world = World.from_env()
    _run(RunSession.create(cfg, out, progress, world, checked=True), world)


def _resume_rank(run_dir: str, progress: bool) -> None:
    resume(run_dir, progress, world=World.from_env())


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

    info = write_info(run_dir, {"wall_s_last_invocation": seconds})
    history = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    quality = synthesis_record(run_dir, cfg, history, info, synthesis)
    text = run_report(run_dir.name, cfg, result, info, history,
                      short_thresholds(result["thresholds"]), quality)
    atomic_write_bytes(run_dir / REPORT, text.encode())
    return result


def check_resume_args(given: list[str]) -> None:
    if given:
        raise UgnaError(f"--resume continues the run's saved config; drop {', '.join(given)}")
