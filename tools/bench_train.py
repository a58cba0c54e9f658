"""Wall time of whole `ugna train` runs (a benchmark script, not a test).

Runs `ugna train` once per given preset as a child process (so each starts cold, as a user's
does) and prints the wall time with its parts read back from the run directory: renderer fit
(0 when the cached fit was reused; `--fresh-renderer` fits it again into the run's own folder),
UE training, epochs, and the test Recall@1. Example (the issue's two targets, 30 and 5 min):

    .venv/bin/python tools/bench_train.py --out /tmp/bench-train -- --renderer nerf-h
    .venv/bin/python tools/bench_train.py --out /tmp/bench-train --preset quick -- --renderer nerf-h
    .venv/bin/python tools/bench_train.py --out /tmp/bench-train --device cuda -- --renderer nerf-h
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="folder for the benchmark's run directories")
    ap.add_argument("--preset", action="append", default=None,
                    help="run preset(s) to time (repeatable; default: default)")
    ap.add_argument("--fresh-renderer", action="store_true",
                    help="fit the renderer again (into OUT/renderer-PRESET) instead of reusing the cache")
    ap.add_argument("--device", help="`ugna train --device` of every run: auto | cpu | cuda | "
                    "cuda:N (default: ugna's, auto)")
    ap.add_argument("args", nargs="*", help="further `ugna train` options, after --")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for preset in a.preset or ["default"]:
        run = out / f"run-{preset}"
        shutil.rmtree(run, ignore_errors=True)
        cmd = [str(Path(sys.executable).parent / "ugna"), "train", "--preset", preset, "--out", str(run),
               "--quiet", *(["--device", a.device] if a.device else []), *a.args]
        if a.fresh_renderer:
            rdir = out / f"renderer-{preset}"
            shutil.rmtree(rdir, ignore_errors=True)
            cmd += ["--renderer-dir", str(rdir)]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env={**os.environ}, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode:
            print(proc.stderr[-3000:], file=sys.stderr)
            raise SystemExit(f"ugna train --preset {preset} failed ({proc.returncode})")
        rows.append(summarise(run, preset, wall))
    print(f"{'preset':<9}{'wall min':>9}{'renderer fit s':>16}{'UE s':>7}{'epochs':>7}"
          f"{'epoch s (mean)':>16}{'test R@1':>9}")
    for r in rows:
        print(f"{r['preset']:<9}{r['wall_min']:>9.1f}{r['fit_s']:>16.0f}{r['ue_s']:>7.0f}"
              f"{r['epochs']:>7}{r['epoch_s']:>16.1f}{r['r1']:>9.1f}")


def summarise(run: Path, preset: str, wall: float) -> dict:
    info = json.loads((run / "run-info.json").read_text())
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    result = json.loads((run / "eval-test.json").read_text())
    ue = run / "ue" / "ue.json"
    ue_s = json.loads(ue.read_text())["training"].get("seconds", 0.0) if ue.is_file() else 0.0
    fitted_now = info.get("renderer_fit_s") if "renderer_dir" in info else 0.0
    epochs = [r["time_s"] for r in rows[1:]]
    return {"preset": preset, "wall_min": wall / 60, "fit_s": fitted_now or 0.0, "ue_s": ue_s,
            "epochs": len(epochs), "epoch_s": sum(epochs) / max(1, len(epochs)),
            "r1": result["groups"]["all"]["recall"]["1"]}


if __name__ == "__main__":
    main()
