"""`ugna eval RUN`: evaluate a finished (or killed) run's checkpoint on a split."""
from __future__ import annotations

from pathlib import Path

from ugna.data.store import FrameStore
from ugna.devices import DEFAULT_DEVICE, resolve_device
from ugna.run.config import load_run_config
from ugna.run.loop import run_dir_lock, run_summary, set_determinism
from ugna.vpr.checkpoint import checkpoint_path, load_checkpoint
from ugna.vpr.evaluate import evaluate_split, write_result
from ugna.vpr.model import build_model


def evaluate_run(run_dir: str | Path, split: str = "test", checkpoint: str = "best",
                 data: str | None = None, progress: bool = False, device: str = DEFAULT_DEVICE) -> dict:
    """Evaluate a run's `checkpoint` (best | last) on `split`; writes its JSON and PNG into the
    run directory, holding its lock (a run still training there is refused, naming its PID).

    `data` replaces the dataset path saved in the run (e.g. a moved or imported store);
    `device` (`ugna.devices`: auto | cpu | cuda | cuda:N) is where the network runs, whatever
    device trained it (checkpoints load onto any device).
    """
    run_dir = Path(run_dir)
    where = resolve_device(device)
    with run_dir_lock(run_dir, new=False):
        cfg = load_run_config(run_dir)
        ckpt = load_checkpoint(checkpoint_path(run_dir, checkpoint))
        set_determinism(cfg.seed, cfg.train.num_threads, where)
        model = build_model(cfg.model, load_weights=False, device=where)
        model.load_state_dict(ckpt["model"])
        history = []
        if checkpoint_path(run_dir, "last").is_file():
            history = load_checkpoint(checkpoint_path(run_dir, "last"))["history"]
        with FrameStore.open(data or cfg.data) as store:
            result = evaluate_split(model, store, split, cfg.train.eval_batch, progress=progress)
        result.update(run_summary(cfg, history, int(ckpt["epoch"]), checkpoint))
        write_result(result, run_dir)
    return result
