"""Kill a child process at a known point: the crash half of the resume tests."""
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path


def run_until_marker_then_kill(script: str, args: list, marker: Path, cwd: Path,
                               timeout: float = 180, what: str = "the marked point") -> None:
    """Run `script` (python -c) with `args`; SIGKILL it as soon as it writes `marker`."""
    with running_until_killed(script, args, marker, cwd, timeout, what) as proc:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)


@contextmanager
def running_until_killed(script: str, args: list, marker: Path, cwd: Path,
                         timeout: float = 180, what: str = "the marked point"):
    """Run `script` (python -c) with `args` until it writes `marker`; yield the process while it
    is still running (e.g. holding a lock), then SIGKILL it."""
    proc = subprocess.Popen([sys.executable, "-c", script, *map(str, args)], cwd=cwd,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + timeout
        while not marker.exists():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, f"the run never reached {what}"
            time.sleep(0.05)
        yield proc
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
