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
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

from ugna.errors import UgnaError
from ugna.synthesis.paradigms import Synthesis, paradigm_class
from ugna.synthesis.views import RunStore, SyntheticViews
from ugna.run.config import RunConfig, load_run_config
from ugna.run.loop import (check_new_run_dir, check_run_inputs, resolve_data, resume_run,
                           run_device, run_dir_lock, start_run)

REPORT = "report.md"
RUN_INFO = "run-info.json"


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
    """Fit or load the renderer the run needs (none for regular/yu with regular organisation)."""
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
    return (Synthesis(renderer, cfg.synthesis.renderer, out),
            {"renderer_dir": str(out), "renderer_fit_s": fit_s})


def _run_store_opener(info: dict):
    """How the loop opens its store: the dataset with the run's views overlaid (and the run's
    renderer facts recorded in RUN_DIR/run-info.json, once the directory exists)."""
    def open_store(data: str, run_dir: Path) -> RunStore:
        from ugna.data.store import FrameStore

        _write_info(Path(run_dir), info)
        base = FrameStore.open(data)
        return RunStore(base, SyntheticViews(run_dir, base.meta))
    return open_store


def check_inputs(cfg: RunConfig) -> None:
    """Everything a run reads, checked before it makes anything: the dataset, the trunk
    weights, and the renderer (its name, preset, and a cached fit's renderer.json)."""
    check_run_inputs(cfg)
    if needs_renderer(cfg):
        from ugna.render import fitted_info, get_renderer, renderer_config

        get_renderer(cfg.synthesis.renderer)
        renderer_config(cfg.synthesis.renderer, cfg.synthesis.renderer_preset)
        fitted_info(renderer_cache_dir(cfg))


def train(cfg: RunConfig, out: str | Path, progress: bool = True) -> dict:
    """Run `cfg` into the new run directory `out` (locked while it runs: one writer);
    returns the test result."""
    out = Path(out)
    check_new_run_dir(out)
    run_device(cfg)  # a device this machine lacks fails before the default world is made
    t0 = time.perf_counter()
    cfg = resolve_data(cfg, progress)
    check_inputs(cfg)
    with run_dir_lock(out, new=True):
        synthesis, info = prepare_synthesis(cfg, progress)
        paradigm = paradigm_class(cfg.paradigm)(synthesis)
        result = start_run(cfg, out, paradigm, progress, open_store=_run_store_opener(info))
        return _finish(out, cfg, result, time.perf_counter() - t0)


def resume(run_dir: str | Path, progress: bool = True) -> dict:
    """Continue a killed run (`ugna train --resume`); nothing finished is redone. A run that
    another process is running (or resuming) is refused, naming its PID."""
    run_dir = Path(run_dir)
    with run_dir_lock(run_dir, new=False):
        cfg = load_run_config(run_dir)
        t0 = time.perf_counter()
        synthesis, info = prepare_synthesis(cfg, progress)
        paradigm = paradigm_class(cfg.paradigm)(synthesis)
        result = resume_run(run_dir, paradigm, progress, open_store=_run_store_opener(info))
        return _finish(run_dir, cfg, result, time.perf_counter() - t0)


def _write_info(run_dir: Path, info: dict) -> dict:
    """Merge `info` into RUN_DIR/run-info.json (atomic); returns the merged record."""
    from ugna.data.files import read_json_object
    from ugna.data.imageio import atomic_write_bytes

    path = run_dir / RUN_INFO
    merged = {**(read_json_object(path, RUN_INFO) if path.is_file() else {}), **info}
    atomic_write_bytes(path, json.dumps(merged, indent=2).encode())
    return merged


def _finish(run_dir: Path, cfg: RunConfig, result: dict, seconds: float) -> dict:
    from ugna.data.imageio import atomic_write_bytes
    from ugna.report.run import run_report
    from ugna.vpr.evaluate import short_thresholds

    info = _write_info(run_dir, {"wall_s_last_invocation": seconds})
    history = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    text = run_report(run_dir.name, cfg, result, info, history,
                      short_thresholds(result["thresholds"]))
    atomic_write_bytes(run_dir / REPORT, text.encode())
    return result


def check_resume_args(given: list[str]) -> None:
    if given:
        raise UgnaError(f"--resume continues the run's saved config; drop {', '.join(given)}")
