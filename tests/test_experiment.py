"""`ugna experiment`: a grid of runs, resumable, and its mean +- std table."""
import json

import pytest
import yaml

from ugna.cli import main
from ugna.errors import UgnaError
from ugna.experiment import load_spec


def _spec(tmp_path, renderer_dir, rows):
    spec = {"title": "grid", "network": "mixvpr", "size": "tiny", "seeds": [0, 1],
            "base": {"train": {"epochs": 1},
                     "synthesis": {"renderer": "oracle", "renderer_preset": "tiny",
                                   "renderer_dir": str(renderer_dir), "failures": 2, "M": 4,
                                   "K": 1, "selection": "random"}},
            "rows": rows}
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def test_grid_runs_once_and_tabulates_mean_and_std(tiny_world, tmp_path, capsys):
    spec = _spec(tmp_path, tmp_path / "oracle", [{"label": "regular", "paradigm": "regular"},
                                                  {"label": "feldmann", "paradigm": "feldmann"}])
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
