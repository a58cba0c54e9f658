"""The tables and figures of an experiment (`ugna.run.experiment`): formatting only, from the
numbers the run layer collected."""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from ugna.data.imageio import atomic_write_bytes
from ugna.report.figures import plot_validation


def write_table(out: Path, table: list[dict], title: str, seeds: list[int],
                comparisons: list[dict] | None = None,
                curves: dict[str, list[list[tuple[int, float]]]] | None = None) -> None:
    """``OUT/table.md/.json/.csv``, ``recall.png``, ``comparisons.json`` (when given) and
    ``val-curves.png`` (`curves`: row label -> per seed, (epoch, validation R@1) points)."""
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
        lines += ["", "Paired differences of test R@1 (all queries, percentage points), 95% bootstrap "
                  "intervals resampling seeds and test queries, and test queries only:", "",
                  "| a - b | seeds | queries | difference | 95% interval (seeds + queries) | "
                  "95% interval (queries only) | a > b in seeds |", "|---|---|---|---|---|---|---|"]
        lines += [f"| {c['a']} - {c['b']} | {', '.join(map(str, c['seeds']))} | {c['queries']} | "
                  f"{c['difference']:+.1f} | {_interval(c.get('ci95_seeds_queries'))} | "
                  f"{_interval(c['ci95'])} | {_wins(c)} |" for c in comparisons]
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
    plot_validation(out / "val-curves.png", curves or {}, title)


def _interval(ci) -> str:
    return "" if ci is None else f"[{ci[0]:+.1f}, {ci[1]:+.1f}]"


def _wins(c: dict) -> str:
    return "" if "seed_wins" not in c else f"{c['seed_wins']} of {len(c['seeds'])}"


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

