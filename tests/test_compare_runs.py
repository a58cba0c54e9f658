"""`tools/compare_runs.py`: test R@1 of two sets of runs read from their eval-test.json, the
difference with its seeds-and-queries interval, and the training signal of metrics.jsonl."""
import json
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

from ugna.errors import UgnaError

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run

TOOL = Path(__file__).resolve().parents[1] / "tools" / "compare_runs.py"


def fake_run(root: Path, name: str, hits: np.ndarray, triplets: int) -> Path:
    """A run directory as `ugna train` leaves it: per-query ranks and two epochs' metrics."""
    run = root / name
    run.mkdir()
    names = [f"q{i:03d}" for i in range(len(hits))]
    ranks = np.where(hits, 1, 7).tolist()
    (run / "eval-test.json").write_text(json.dumps(
        {"groups": {}, "per_query": {"names": names, "first_positive_rank": ranks}}))
    recs = [{"epoch": 0, "val_recall@1": 10.0, "time_s": 5.0},
            {"epoch": 1, "triplets": triplets, "failing_queries": 9, "views_added": 3,
             "val_recall@1": 40.0, "time_s": 7.0}]
    (run / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in recs) + "\n")
    return run


def run_tool(args, capsys) -> str:
    old = sys.argv
    sys.argv = [str(TOOL), *map(str, args)]
    try:
        with pytest.raises(SystemExit) as done:
            runpy.run_path(str(TOOL), run_name="__main__")
    finally:
        sys.argv = old
    assert done.value.code == 0
    return capsys.readouterr().out


def test_compare_runs_reports_recall_difference_and_training_signal(tmp_path, capsys):
    rng = np.random.default_rng(0)
    q = 200
    hits_a = [rng.random(q) < 0.7 for _ in range(3)]
    a = [fake_run(tmp_path, f"a{s}", h, 100 + s) for s, h in enumerate(hits_a)]
    b = [fake_run(tmp_path, f"b{s}", rng.random(q) < 0.3, 50) for s in range(3)]
    out = run_tool(["--a", *a, "--b", *b, "--label-a", "ours", "--label-b", "regular",
                    "--resamples", "500"], capsys)
    ours = next(line for line in out.splitlines() if line.startswith("ours: test R@1"))
    assert f"mean {100 * np.mean(hits_a):.1f}" in ours
    diff_line = next(line for line in out.splitlines() if line.startswith("ours - regular"))
    diff = float(diff_line.split(":")[1].split("points")[0])
    assert 30 < diff < 50  # about 70 % against 30 %
    lo, hi = (float(x) for x in diff_line.split("[")[1].split("]")[0].split(","))
    assert 0 < lo < diff < hi
    assert "higher in 9 of 9 seed pairs" in diff_line
    assert "triplets 100" in out and "failing queries 9" in out  # what each run trained on


def test_compare_runs_names_the_run_that_did_not_finish(tmp_path):
    from importlib.util import module_from_spec, spec_from_file_location

    spec = spec_from_file_location("compare_runs", TOOL)
    mod = module_from_spec(spec)
    spec.loader.exec_module(mod)
    (tmp_path / "unfinished").mkdir()
    with pytest.raises(UgnaError, match="unfinished: no eval-test.json"):
        mod.test_hits(tmp_path / "unfinished")
