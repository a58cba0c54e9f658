"""`ugna experiment`: a grid of runs, resumable, and its mean +- std table."""
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from ugna.cli import main
from ugna.errors import UgnaError
from ugna.run.experiment import bootstrap_interval, hierarchical_interval, load_spec


def _spec(tmp_path, renderer_dir, rows, **extra):
    spec = {"title": "grid", "network": "mixvpr", "size": "tiny", "seeds": [0, 1],
            "base": {"train": {"epochs": 1},
                     "synthesis": {"renderer": "oracle", "renderer_preset": "tiny",
                                   "renderer_dir": str(renderer_dir), "failures": 2, "M": 4,
                                   "K": 1, "selection": "random"}},
            "rows": rows, **extra}
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def test_grid_runs_once_and_tabulates_mean_and_std(tiny_world, tmp_path, capsys):
    spec = _spec(tmp_path, tmp_path / "oracle", [{"label": "regular", "paradigm": "regular"},
                                                  {"label": "feldmann", "paradigm": "feldmann"}],
                 comparisons=[["feldmann", "regular"]])
    out = tmp_path / "exp"
    assert main(["experiment", str(spec), "--out", str(out), "--data", str(tiny_world),
                 "--quiet"]) == 0
    assert "| regular | 2 |" in capsys.readouterr().out
    table = json.loads((out / "table.json").read_text())
    assert [e["label"] for e in table] == ["regular", "feldmann"]
    for e in table:
        vals = e["all R@1 values"]
        assert len(vals) == 2 and e["all R@1"] == pytest.approx(sum(vals) / 2)
    assert (out / "recall.png").is_file() and (out / "table.csv").is_file()
    assert (out / "val-curves.png").is_file()
    # the paired difference is the per-query R@1 hits of feldmann minus regular's
    (cmp,) = json.loads((out / "comparisons.json").read_text())
    hits = {}
    for row in ("feldmann", "regular"):
        per = [json.loads((out / row / f"seed{s}" / "eval-test.json").read_text())["per_query"]
               for s in (0, 1)]
        hits[row] = np.mean([np.array(p["first_positive_rank"]) == 1 for p in per], axis=0)
    assert cmp["seeds"] == [0, 1] and cmp["queries"] == len(hits["regular"])
    assert cmp["difference"] == pytest.approx(100 * np.mean(hits["feldmann"] - hits["regular"]))
    assert cmp["ci95"][0] <= cmp["difference"] <= cmp["ci95"][1]
    # the interval over seeds and queries adds the seeds' spread: no narrower (to MC noise)
    lo, hi = cmp["ci95_seeds_queries"]
    assert lo <= cmp["difference"] <= hi and hi - lo >= 0.9 * (cmp["ci95"][1] - cmp["ci95"][0])
    per_seed = {row: [100 * np.mean(np.array(json.loads(
        (out / row / f"seed{s}" / "eval-test.json").read_text())["per_query"]
        ["first_positive_rank"]) == 1) for s in (0, 1)] for row in ("feldmann", "regular")}
    assert cmp["seed_wins"] == sum(f > r for f, r in zip(per_seed["feldmann"], per_seed["regular"]))
    assert table[1]["all R@1"] - table[0]["all R@1"] == pytest.approx(cmp["difference"])
    md = (out / "table.md").read_text()
    assert "feldmann - regular" in md and "(seeds + queries)" in md and "(queries only)" in md
    stamp = (out / "regular" / "seed0" / "eval-test.json").stat().st_mtime_ns
    assert main(["experiment", str(spec), "--out", str(out), "--data", str(tiny_world),
                 "--quiet", "--only", "regular"]) == 0  # finished runs are read, not redone
    assert (out / "regular" / "seed0" / "eval-test.json").stat().st_mtime_ns == stamp


def test_spec_errors_are_clear(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"rows": [{"label": "a"}, {"label": "a"}]}))
    with pytest.raises(UgnaError, match="unique string 'label'"):
        load_spec(bad)
    bad.write_text(yaml.safe_dump({"rowz": []}))
    with pytest.raises(UgnaError, match="unknown experiment key 'rowz'"):
        load_spec(bad)
    bad.write_text(yaml.safe_dump({"rows": [{"label": "a"}], "comparisons": [["a", "b"]]}))
    with pytest.raises(UgnaError, match="pair \\[row label, row label\\]"):
        load_spec(bad)


def test_bootstrap_interval_covers_the_mean_and_shrinks_with_more_queries():
    rng = np.random.default_rng(0)
    small = rng.choice([0.0, 100.0], size=50)
    large = rng.choice([0.0, 100.0], size=5000)
    lo, hi = bootstrap_interval(small, 2000)
    assert lo < small.mean() < hi and hi - lo > 15
    lo2, hi2 = bootstrap_interval(large, 2000)
    assert lo2 < large.mean() < hi2 and hi2 - lo2 < 5
    assert bootstrap_interval(np.full(30, 7.0), 100) == (7.0, 7.0)


def test_hierarchical_interval_carries_the_seeds_variance():
    """Seeds that disagree widen the interval beyond what resampling queries alone gives;
    identical seeds give the query-only width; a row against itself straddles 0; a row
    better on every query and seed lies above 0."""
    rng = np.random.default_rng(1)
    q = 400
    agree = np.tile(rng.random(q) < 0.5, (3, 1)).astype(float)
    disagree = np.stack([rng.random(q) < p for p in (0.2, 0.5, 0.8)]).astype(float)
    lo_a, hi_a = hierarchical_interval(agree, resamples=2000)
    lo_d, hi_d = hierarchical_interval(disagree, resamples=2000)
    qlo, qhi = bootstrap_interval(agree[0] * 100, 2000)
    assert abs((hi_a - lo_a) - (qhi - qlo)) < 2.0
    assert hi_d - lo_d > 3 * (hi_a - lo_a)
    assert lo_d < disagree.mean() * 100 < hi_d
    lo, hi = hierarchical_interval(disagree, disagree, resamples=2000)
    assert lo < 0 < hi
    better = np.maximum(agree, (rng.random((3, q)) < 0.3).astype(float))
    better[:, 0] = 1.0
    agree[:, 0] = 0.0
    lo, hi = hierarchical_interval(better, agree, resamples=2000)
    assert 0 < lo < hi


def test_parallel_cells_give_the_serial_numbers(tiny_world, tmp_path, capsys):
    """--jobs 2: two runs at once in worker processes (one fits nothing, one shares the
    training-pose render cache) write the same metrics and table as one after the other."""
    rows = [{"label": "regular", "paradigm": "regular"},
            {"label": "ours", "paradigm": "ugna", "synthesis": {"organisation": "ugna"}}]
    spec = _spec(tmp_path, tmp_path / "oracle", rows)
    for jobs, out in ((1, tmp_path / "serial"), (2, tmp_path / "parallel")):
        assert main(["experiment", str(spec), "--out", str(out), "--data", str(tiny_world),
                     "--quiet", "--seeds", "0", "--jobs", str(jobs)]) == 0
    capsys.readouterr()

    def metrics(out, row):
        lines = (out / row / "seed0" / "metrics.jsonl").read_text().splitlines()
        return [{k: v for k, v in json.loads(x).items()  # render costs: who found the cache
                 if k not in ("time_s", "render_s", "rendered")}
                for x in lines]

    for row in ("regular", "ours"):
        assert metrics(tmp_path / "parallel", row) == metrics(tmp_path / "serial", row)
    serial, parallel = (json.loads((tmp_path / o / "table.json").read_text())
                        for o in ("serial", "parallel"))
    timing = ("minutes", "render ms", "fit s")
    strip = lambda t: [{k: v for k, v in e.items() if k not in timing} for e in t]  # noqa: E731
    assert strip(parallel) == strip(serial)


SHIPPED = sorted((Path(__file__).resolve().parents[1] / "ugna" / "configs" / "experiments")
                 .glob("*.yaml"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_spec_resolves_each_row(path):
    """A typo in a shipped spec's overrides fails here, not hours into a grid."""
    from ugna.run.experiment import row_config

    spec = load_spec(path)
    for row in spec["rows"]:
        for seed in spec["seeds"]:
            row_config(spec, row, int(seed), None, None)
    assert path.stem.endswith("-tiny") or (path.parent / f"{path.stem}-tiny.yaml").is_file() \
        or path.stem in ("claims", "paradigms", "recipe")  # each paper table has a test-size twin


def test_table3_tiny_runs_every_M(tiny_world, tmp_path, monkeypatch):
    """The Table III grid at test size: M = 0 trains without synthetic views, every other row
    samples its own M candidates per failure and adds views."""
    monkeypatch.setenv("UGNA_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "t3"
    assert main(["experiment", "table3-tiny", "--out", str(out), "--data", str(tiny_world),
                 "--quiet"]) == 0
    table = json.loads((out / "table.json").read_text())
    assert [e["label"] for e in table] == ["M=0", "M=2", "M=4", "M=6"]
    for label, m in (("m-2", 2), ("m-4", 4), ("m-6", 6)):
        cfg = yaml.safe_load((out / label / "seed0" / "config.yaml").read_text())
        assert cfg["synthesis"]["M"] == m
        recs = [json.loads(x) for x in (out / label / "seed0" / "metrics.jsonl").read_text()
                .splitlines() if x.strip()]
        assert any(r.get("views_added", 0) > 0 for r in recs), label
    recs = [json.loads(x) for x in (out / "m-0" / "seed0" / "metrics.jsonl").read_text()
            .splitlines() if x.strip()]
    assert not any(r.get("views_added", 0) for r in recs)
    assert len(json.loads((out / "comparisons.json").read_text())) == 5
