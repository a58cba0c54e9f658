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

    comparisons:                        # optional: paired differences "a - b" of test R@1
      - [ours, regular]

Runs go to ``OUT/<row>/seed<k>/``: a finished run (it has ``eval-test.json``) is read, not
run again; a killed one is resumed; so a killed experiment continues where it stopped. The
table (``OUT/table.md``, ``.json``, ``.csv``, ``recall.png``, ``val-curves.png``, ``comparisons.json``) gives, per row, the mean and the
sample standard deviation over seeds of test Recall@1/5 for every query group, and for each
comparison ``[a, b]`` the paired difference of test Recall@1 (all queries), a - b: per test
query, its R@1 hit averaged over the seeds both rows ran, minus the same for b; the mean over
queries with a 95% percentile bootstrap interval over the test queries (`BOOTSTRAP` resamples,
seeded), so an interval that excludes 0 says the rows differ on these test places.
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

SPEC_KEYS = {"network", "size", "preset", "seeds", "base", "rows", "title", "comparisons"}
BOOTSTRAP = 10_000
"""Bootstrap resamples of the test queries for a paired difference's interval."""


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
    comparisons = spec.setdefault("comparisons", [])
    for c in comparisons:
        if not (isinstance(c, list) and len(c) == 2 and all(x in labels for x in c)):
            raise UgnaError(f"{path}: each comparison must be a pair [row label, row label] of "
                            f"this spec's rows; got {c!r}")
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
                   progress: bool = True, renderer: str | None = None) -> list[dict]:
    """Run (or continue) every row x seed of the spec; returns the table rows. `data` and
    `renderer` (synthesis.renderer) replace the spec's for every run. Every row's config is
    checked before anything is made; `out` is locked while the experiment runs (one writer)."""
    from ugna.data.locking import hold

    spec = load_spec(spec_path)
    seeds = seeds if seeds is not None else [int(s) for s in spec["seeds"]]
    rows = [r for r in spec["rows"] if not only or r["label"] in only]
    if only and len(rows) != len(only):
        known = ", ".join(r["label"] for r in spec["rows"])
        raise UgnaError(f"--only names a row the spec lacks; rows: {known}")
    for seed in seeds:
        for row in rows:
            row_config(spec, row, seed, data, renderer)
    with hold(Path(out), "experiment directory", create=True):
        return _run_rows(spec, Path(spec_path), Path(out), seeds, rows, data, progress, renderer)


def row_config(spec: dict, row: dict, seed: int, data: str | None, renderer: str | None):
    """The RunConfig of one row x seed (the spec's base, the row's overrides, the options)."""
    from ugna.vpr.config import resolve_config

    overrides = {k: v for k, v in row.items() if k != "label"}
    extra = {"seed": seed, **({"data": data} if data else {}),
             **({"synthesis": {"renderer": renderer}} if renderer else {})}
    return resolve_config(spec.get("network", "mixvpr"), spec.get("size", "default"),
                          spec.get("preset", "default"), _merge(_merge(spec["base"], overrides), extra))


def _run_rows(spec: dict, spec_path: Path, out: Path, seeds: list[int], rows: list[dict],
              data: str | None, progress: bool, renderer: str | None) -> list[dict]:
    from ugna.train import resume, train

    title = spec.get("title") or spec_path.stem
    for seed in seeds:  # seeds outermost: a stopped experiment has whole seeds of every row
        for row in rows:
            run_dir = out / slug(row["label"]) / f"seed{seed}"
            if (run_dir / "eval-test.json").is_file():
                continue
            if progress:
                print(f"== {row['label']} seed {seed} -> {run_dir}", flush=True)
            if (run_dir / "config.yaml").is_file():
                resume(run_dir, progress=progress)
                write_table(out, collect(out, spec, seeds, rows), title, seeds)
                continue
            train(row_config(spec, row, seed, data, renderer), run_dir, progress=progress)
            write_table(out, collect(out, spec, seeds, rows), title, seeds)  # partial so far
    table = collect(out, spec, seeds, rows)
    write_table(out, table, title, seeds, paired_differences(out, spec, seeds))
    return table


def paired_differences(out: Path, spec: dict, seeds: list[int]) -> list[dict]:
    """For each of the spec's comparisons [a, b] that both ran: the paired difference of test
    R@1 (all queries, percentage points) with its 95% bootstrap interval over test queries."""
    result = []
    for a, b in spec.get("comparisons", []):
        hits = {}
        for label in (a, b):
            per_seed = {}
            for seed in seeds:
                path = out / slug(label) / f"seed{seed}" / "eval-test.json"
                if path.is_file() and "per_query" in (doc := json.loads(path.read_text())):
                    pq = doc["per_query"]
                    per_seed[seed] = dict(zip(pq["names"], np.array(pq["first_positive_rank"]) == 1))
            hits[label] = per_seed
        common = sorted(set(hits[a]) & set(hits[b]))
        if not common:
            continue
        names = sorted(set.intersection(*(set(hits[x][s]) for x in (a, b) for s in common)))
        diff = np.array([np.mean([hits[a][s][n] for s in common]) -
                         np.mean([hits[b][s][n] for s in common]) for n in names]) * 100
        lo, hi = bootstrap_interval(diff, BOOTSTRAP, seed=0)
        result.append({"a": a, "b": b, "seeds": common, "queries": len(names),
                       "difference": float(diff.mean()), "ci95": [lo, hi]})
    return result


def bootstrap_interval(values: np.ndarray, resamples: int, seed: int = 0,
                       level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of `values` (resampled with replacement)."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(values), size=(resamples, len(values)))
    means = values[idx].mean(axis=1)
    tail = (1 - level) / 2 * 100
    return float(np.percentile(means, tail)), float(np.percentile(means, 100 - tail))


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


def write_table(out: Path, table: list[dict], title: str, seeds: list[int],
                comparisons: list[dict] | None = None) -> None:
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
    if comparisons:
        lines += ["", "Paired differences of test R@1 (all queries, points), 95% bootstrap "
                  "interval over test queries:", "",
                  "| a - b | seeds | queries | difference | 95% interval |", "|---|---|---|---|---|"]
        lines += [f"| {c['a']} - {c['b']} | {', '.join(map(str, c['seeds']))} | {c['queries']} | "
                  f"{c['difference']:+.1f} | [{c['ci95'][0]:+.1f}, {c['ci95'][1]:+.1f}] |"
                  for c in comparisons]
    lines += ["", "![Recall@1](recall.png)", ""]
    atomic_write_bytes(out / "table.md", "\n".join(lines).encode())
    atomic_write_bytes(out / "table.json", (json.dumps(table, indent=2) + "\n").encode())
    if comparisons:
        atomic_write_bytes(out / "comparisons.json",
                           (json.dumps(comparisons, indent=2) + "\n").encode())
    buf = io.StringIO()
    keys = list(dict.fromkeys(k for e in table for k in e if not k.endswith("values")))
    w = csv.DictWriter(buf, fieldnames=keys, restval="", extrasaction="ignore")
    w.writeheader()
    w.writerows(table)
    atomic_write_bytes(out / "table.csv", buf.getvalue().encode())
    _plot(out / "recall.png", table, groups, title)
    _plot_validation(out, table, title)


def _plot_validation(out: Path, table: list[dict], title: str) -> None:
    """``val-curves.png``: validation Recall@1 per epoch of every run (one colour per row, one
    line per seed), so a reader sees whether the schedule let each row converge."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    drawn = False
    for i, e in enumerate(table):
        for k, path in enumerate(sorted((out / slug(e["label"])).glob("seed*/metrics.jsonl"))):
            rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
            pts = [(r["epoch"], r["val_recall@1"]) for r in rows if "val_recall@1" in r]
            if pts:
                x, y = zip(*pts)
                ax.plot(x, y, color=f"C{i % 10}", lw=1, alpha=0.8, label=e["label"] if k == 0 else None)
                drawn = True
    if drawn:
        ax.set_xlabel("epoch")
        ax.set_ylabel("validation Recall@1 (%)")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7, ncol=2)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / "val-curves.png", dpi=100)
    plt.close(fig)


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

