"""`ugna experiment SPEC.yaml`: a grid of training runs (rows x seeds) and its paper-style table.

A spec (plain YAML, read with ``safe_load``; see ``configs/experiments/``)::

    network: mixvpr          # the VPR network of every run
    size: default            # its preset (configs/vpr/NETWORK.yaml)
    preset: default          # run preset (configs/runs/)
    seeds: [0, 1, 2]
    base: {train: {epochs: 6}}          # RunConfig overrides for every run
    rows:                               # one table row each: a label and its overrides
      - {label: regular, paradigm: regular}
      - {label: ours, paradigm: ugna, synthesis: {organisation: ugna}}

Runs go to ``OUT/<row>/seed<k>/``: a finished run (it has ``eval-test.json``) is read, not
run again; a killed one is resumed; so a killed experiment continues where it stopped. The
table (``OUT/table.md``, ``.json``, ``.csv``, ``recall.png``) gives, per row, the mean and the
sample standard deviation over seeds of test Recall@1/5 for every query group.
"""
from __future__ import annotations

import csv
import io
import json
import re
from pathlib import Path

import numpy as np

from ugna.errors import UgnaError
from ugna.presets import load_yaml

SPEC_KEYS = {"network", "size", "preset", "seeds", "base", "rows", "title"}


def load_spec(path: str | Path) -> dict:
    path = Path(path)
    spec = load_yaml(path)
    unknown = sorted(set(spec) - SPEC_KEYS)
    if unknown:
        raise UgnaError(f"{path}: unknown experiment key {unknown[0]!r}; known: "
                        f"{', '.join(sorted(SPEC_KEYS))}")
    rows = spec.get("rows")
    if not isinstance(rows, list) or not rows:
        raise UgnaError(f"{path}: 'rows' must be a non-empty list of {{label: ..., ...overrides}}")
    labels = [r.get("label") if isinstance(r, dict) else None for r in rows]
    if any(not isinstance(lb, str) or not lb for lb in labels) or len(set(labels)) != len(labels):
        raise UgnaError(f"{path}: every row needs a unique string 'label'")
    spec.setdefault("seeds", [0])
    spec.setdefault("base", {})
    return spec


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", label).strip("-").lower() or "row"


def run_experiment(spec_path: str | Path, out: str | Path, seeds: list[int] | None = None,
                   only: list[str] | None = None, data: str | None = None,
                   progress: bool = True) -> list[dict]:
    """Run (or continue) every row x seed of the spec; returns the table rows."""
    from ugna.train import resume, train
    from ugna.vpr.config import resolve_config

    spec = load_spec(spec_path)
    out = Path(out)
    seeds = seeds if seeds is not None else [int(s) for s in spec["seeds"]]
    rows = [r for r in spec["rows"] if not only or r["label"] in only]
    if only and len(rows) != len(only):
        known = ", ".join(r["label"] for r in spec["rows"])
        raise UgnaError(f"--only names a row the spec lacks; rows: {known}")
    network = spec.get("network", "mixvpr")
    title = spec.get("title") or Path(spec_path).stem
    for seed in seeds:  # seeds outermost: a stopped experiment has whole seeds of every row
        for row in rows:
            overrides = {k: v for k, v in row.items() if k != "label"}
            run_dir = out / slug(row["label"]) / f"seed{seed}"
            if (run_dir / "eval-test.json").is_file():
                continue
            if progress:
                print(f"== {row['label']} seed {seed} -> {run_dir}", flush=True)
            if (run_dir / "config.yaml").is_file():
                resume(run_dir, progress=progress)
                write_table(out, collect(out, spec, seeds, rows), title, seeds)
                continue
            extra = {"seed": seed, **({"data": data} if data else {})}
            cfg = resolve_config(network, spec.get("size", "default"), spec.get("preset", "default"),
                                 _merge(_merge(spec["base"], overrides), extra))
            train(cfg, run_dir, progress=progress)
            write_table(out, collect(out, spec, seeds, rows), title, seeds)  # partial so far
    table = collect(out, spec, seeds, rows)
    write_table(out, table, title, seeds)
    return table


def collect(out: Path, spec: dict, seeds: list[int], rows: list[dict]) -> list[dict]:
    """Per row: mean / std over seeds of test Recall@N per query group, and the runs' times."""
    table = []
    for row in rows:
        results = []
        for seed in seeds:
            path = out / slug(row["label"]) / f"seed{seed}" / "eval-test.json"
            if path.is_file():
                results.append(json.loads(path.read_text()))
        entry = {"label": row["label"], "runs": len(results)}
        if results:
            for group in results[0]["groups"]:
                for n in (1, 5):
                    vals = np.array([r["groups"][group]["recall"][str(n)] for r in results])
                    entry[f"{group} R@{n}"] = float(vals.mean())
                    entry[f"{group} R@{n} std"] = float(vals.std(ddof=1)) if len(vals) > 1 else 0.0
                    entry[f"{group} R@{n} values"] = vals.tolist()
            entry["minutes"] = float(np.mean([r["train_seconds"] for r in results]) / 60)
            entry["thresholds"] = results[0]["thresholds"]["text"]
        table.append(entry)
    return table


def write_table(out: Path, table: list[dict], title: str, seeds: list[int]) -> None:
    from ugna.data.imageio import atomic_write_bytes

    out.mkdir(parents=True, exist_ok=True)
    groups = [k[: -len(" R@1")] for k in (table[0] if table else {}) if k.endswith(" R@1")]
    head = ["row", "runs", *[f"{g} R@{n}" for g in groups for n in (1, 5)], "train min"]
    lines = [f"# {title}", "",
             f"Test Recall@N (%), mean ± sample std over seeds {', '.join(map(str, seeds))}; "
             + (table[0].get("thresholds", "") if table else ""), "",
             "| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for e in table:
        cells = [e["label"], str(e["runs"])]
        for g in groups:
            for n in (1, 5):
                key = f"{g} R@{n}"
                cells.append(f"{e[key]:.1f} ± {e[key + ' std']:.1f}" if key in e else "")
        cells.append(f"{e['minutes']:.1f}" if "minutes" in e else "")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "![Recall@1](recall.png)", ""]
    atomic_write_bytes(out / "table.md", "\n".join(lines).encode())
    atomic_write_bytes(out / "table.json", (json.dumps(table, indent=2) + "\n").encode())
    buf = io.StringIO()
    keys = list(dict.fromkeys(k for e in table for k in e if not k.endswith("values")))
    w = csv.DictWriter(buf, fieldnames=keys, restval="", extrasaction="ignore")
    w.writeheader()
    w.writerows(table)
    atomic_write_bytes(out / "table.csv", buf.getvalue().encode())
    _plot(out / "recall.png", table, groups, title)


def _plot(path: Path, table: list[dict], groups: list[str], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [e for e in table if e["runs"]]
    if not rows or not groups:
        return
    fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(rows)), 3.8))
    width = 0.8 / len(groups)
    x = np.arange(len(rows))
    for i, g in enumerate(groups):
        means = [e[f"{g} R@1"] for e in rows]
        stds = [e[f"{g} R@1 std"] for e in rows]
        ax.bar(x + (i - (len(groups) - 1) / 2) * width, means, width, yerr=stds, capsize=3, label=g)
    ax.set_xticks(x)
    ax.set_xticklabels([e["label"] for e in rows], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("test Recall@1 (%)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)

