"""Wall time of the same `ugna train` run with 1 and with 2 processes (issue 18's overhead
target: `--nproc 2` within 5 % of one process on a 2-core machine). A benchmark script, not a
test.

Each run is a cold child process (`python -m ugna train ... --nproc N`) into its own folder
under OUT; the renderer fit and the default world are cached (UGNA_CACHE) and made by a
warm-up run first, so both timed runs only train. Every timed run uses the same total number
of threads (the 1-process run `--threads T`, each of N ranks T / N: `train.rank_threads`) and
the same global batch. Prints the wall time of each, the ratio, and test Recall@1. Timings on
a machine other jobs are using mean little: the script says when the load average was high.

    .venv/bin/python tools/bench_distributed.py --out /tmp/bench-ddp
    .venv/bin/python tools/bench_distributed.py --out /tmp/bench-ddp -- --renderer mesh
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


def train(run: Path, nproc: int, threads: int, preset: str, extra: list[str]) -> float:
    """Wall seconds of one cold `ugna train` into `run` (removed first)."""
    shutil.rmtree(run, ignore_errors=True)
    cmd = [sys.executable, "-m", "ugna", "train", "--preset", preset, "--out", str(run),
           "--quiet", *extra]
    cmd += (["--threads", str(threads)] if nproc == 1 else
            ["--nproc", str(nproc), "--set", f"train.rank_threads={max(1, threads // nproc)}"])
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def recall1(run: Path) -> float:
    return json.loads((run / "eval-test.json").read_text())["groups"]["all"]["recall"]["1"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="folder for the benchmark's run directories")
    ap.add_argument("--preset", default="quick", help="run preset (default: %(default)s)")
    ap.add_argument("--nproc", type=int, default=2, help="processes of the distributed run "
                    "(default: %(default)s)")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1,
                    help="total threads of each run (default: this machine's cores)")
    ap.add_argument("--paradigm", default="regular", help="paradigm (default: %(default)s; "
                    "ugna needs a renderer: add -- --renderer NAME)")
    ap.add_argument("--no-warmup", action="store_true",
                    help="skip the untimed run that fills the caches")
    ap.add_argument("args", nargs="*", help="further `ugna train` options, after --")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    extra = ["--paradigm", a.paradigm, *a.args]
    if not a.no_warmup:
        train(out / "warmup", 1, a.threads, a.preset, [*extra, "--epochs", "1"])
    load = os.getloadavg()[0]
    times = {n: train(out / f"nproc{n}", n, a.threads, a.preset, extra) for n in (1, a.nproc)}
    ratio = times[a.nproc] / times[1]
    print(f"{'processes':>10} {'wall s':>8} {'R@1':>6}")
    for n, s in times.items():
        print(f"{n:>10} {s:>8.1f} {recall1(out / f'nproc{n}'):>6.1f}")
    print(f"ratio {a.nproc} / 1 processes: {ratio:.3f} (target <= 1.05 on a 2-core machine)")
    cores = os.cpu_count() or 1
    if max(load, os.getloadavg()[0]) > 0.5 * cores:
        print(f"note: load average {max(load, os.getloadavg()[0]):.1f} on {cores} cores - other "
              "work shared the CPU; these times are not the overhead of distribution alone")


if __name__ == "__main__":
    main()
