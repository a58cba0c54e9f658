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
seeded), so an interval that excludes 0 says the rows differ on these test places; beside it
the interval that resamples the seeds too (`hierarchical_interval`: an interval that excludes
0 says the rows differ beyond the seed-to-seed spread as well) and the per-seed wins.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from ugna.data.imageio import atomic_write_bytes
from ugna.errors import UgnaError
from ugna.presets import load_yaml, preset_path
from ugna.report.experiment import write_table

SPEC_KEYS = {"network", "size", "preset", "seeds", "base", "rows", "title", "comparisons",
             "correlation"}
SPEC_FILE = "spec.json"
"""The spec an experiment folder was last run with (with its ``name``), for `ugna report`."""
ROW_KEYS = {"label", "network", "size", "group", "column"}
"""Row keys that are not RunConfig overrides: the row's label, its VPR network and size preset
(default: the spec's), and where the report's pivot table puts it (``group``: its line,
``column``: its column; e.g. Table I's paradigm x network, Table V's renderer x variant)."""
BOOTSTRAP = 10_000
"""Bootstrap resamples of the test queries for a paired difference's interval."""


def spec_path(spec: str | Path) -> Path:
    """An experiment spec: a YAML file, or the name of one shipped in ``configs/experiments/``
    (``ugna experiment claims``)."""
    if Path(spec).is_file():
        return Path(spec)
    return preset_path("experiments", str(spec))


def load_spec(path: str | Path) -> dict:
    path = spec_path(path)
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
    for r in rows:
        for key in ("group", "column", "network", "size"):
            if key in r and (not isinstance(r[key], str) or not r[key]):
                raise UgnaError(f"{path}: row {r['label']!r}: {key!r} must be a non-empty string")
    if any("group" in r for r in rows) != all("group" in r and "column" in r for r in rows):
        raise UgnaError(f"{path}: give every row both 'group' and 'column', or none of them")
    cells = [(r["group"], r["column"]) for r in rows if "group" in r]
    if len(set(cells)) != len(cells):
        raise UgnaError(f"{path}: two rows share a (group, column) cell of the pivot table")
    corr = spec.get("correlation")
    if corr is not None and not (isinstance(corr, dict) and set(corr) == {"baseline", "column"}
                                 and corr["baseline"] in labels
                                 and any(r.get("column") == corr["column"] for r in rows)):
        raise UgnaError(f"{path}: 'correlation' must be {{baseline: ROW LABEL, column: a rows' "
                        f"column}}; got {corr!r}")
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


def run_experiment(spec: str | Path, out: str | Path, seeds: list[int] | None = None,
                   only: list[str] | None = None, data: str | None = None,
                   progress: bool = True, renderer: str | None = None,
                   jobs: int = 1, device: str | None = None) -> list[dict]:
    """Run (or continue) every row x seed of the spec; returns the table rows. `data`,
    `renderer` (synthesis.renderer) and `device` (train.device) replace the spec's for every
    new run (a killed run resumes with its saved config); `jobs` > 1 runs that many cells at
    once in worker processes. Every row's config is checked before anything is made; `out` is
    locked while the experiment runs (one writer)."""
    from ugna.data.locking import hold

    path = spec_path(spec)
    spec = load_spec(path)
    seeds = seeds if seeds is not None else [int(s) for s in spec["seeds"]]
    rows = [r for r in spec["rows"] if not only or r["label"] in only]
    if only and len(rows) != len(only):
        known = ", ".join(r["label"] for r in spec["rows"])
        raise UgnaError(f"--only names a row the spec lacks; rows: {known}")
    configs = {(row["label"], seed): row_config(spec, row, seed, data, renderer, device)
               for seed in seeds for row in rows}  # built once: checked here, run below
    with hold(Path(out), "experiment directory", create=True):
        old = Path(out) / SPEC_FILE  # seeds run by earlier commands into `out` stay reported
        done = json.loads(old.read_text()).get("seeds", []) if old.is_file() else []
        record = {**spec, "name": path.stem, "seeds": sorted({*map(int, done), *seeds})}
        atomic_write_bytes(Path(out) / SPEC_FILE, (json.dumps(record, indent=2) + "\n").encode())
        return _run_rows(spec, path, Path(out), seeds, rows, configs, progress, jobs)


def row_config(spec: dict, row: dict, seed: int, data: str | None, renderer: str | None,
               device: str | None = None):
    """The RunConfig of one row x seed (the spec's base, the row's overrides, the options)."""
    from ugna.run.config import resolve_config

    overrides = {k: v for k, v in row.items() if k not in ROW_KEYS}
    extra = {"seed": seed, **({"data": data} if data else {}),
             **({"synthesis": {"renderer": renderer}} if renderer else {}),
             **({"train": {"device": device}} if device else {})}
    return resolve_config(row.get("network", spec.get("network", "mixvpr")),
                          row.get("size", spec.get("size", "default")),
                          spec.get("preset", "default"), _merge(_merge(spec["base"], overrides), extra))


def _run_rows(spec: dict, path: Path, out: Path, seeds: list[int], rows: list[dict],
              configs: dict, progress: bool, jobs: int = 1) -> list[dict]:
    """Every cell not finished yet: a new one with its config from `configs` ((label, seed)
    -> RunConfig), a killed one resumed with its saved config."""
    title = spec.get("title") or path.stem
    cells = []  # seeds outermost: a stopped serial experiment has whole seeds of every row
    for seed in seeds:
        for row in rows:
            run_dir = out / slug(row["label"]) / f"seed{seed}"
            if not (run_dir / "eval-test.json").is_file():
                resumed = (run_dir / "config.yaml").is_file()
                cells.append((row["label"], seed, run_dir,
                              None if resumed else configs[(row["label"], seed)]))
    if jobs <= 1:
        for label, seed, run_dir, cfg in cells:
            if progress:
                print(f"== {label} seed {seed} -> {run_dir}", flush=True)
            run_cell(run_dir, cfg, progress)
            write_table(out, collect(out, spec, seeds, rows), title, seeds)  # partial so far
    else:
        _run_parallel(cells, jobs, progress,
                      lambda: write_table(out, collect(out, spec, seeds, rows), title, seeds))
    table = collect(out, spec, seeds, rows)
    write_table(out, table, title, seeds, paired_differences(out, spec, seeds),
                validation_curves(out, rows))
    return table


def run_cell(run_dir: Path, cfg, progress: bool = False) -> None:
    """One cell: train `cfg` into `run_dir`, or resume the run there when `cfg` is None."""
    from ugna.run.pipeline import resume, train

    if cfg is None:
        resume(run_dir, progress=progress)
    else:
        train(cfg, run_dir, progress=progress)


def _cell_in_child(run_dir: Path, cfg) -> str:
    """`run_cell` in a worker process -> '' or the one-line error (exceptions stay here: ours
    carry arguments a pickled copy would lose)."""
    from ugna.errors import UgnaError

    try:
        run_cell(run_dir, cfg, progress=False)
        return ""
    except UgnaError as e:
        return str(e)


def _run_parallel(cells: list, jobs: int, progress: bool, on_done) -> None:
    """Cells in `jobs` worker processes (spawned: each sets its own torch threads and seeds).
    The renderers they need are fitted (or loaded) here first, one at a time, so that no two
    cells fit the same one; the training-pose render cache they share waits for its writer."""
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from multiprocessing import get_context

    from ugna.run.config import load_run_config
    from ugna.run.loop import resolve_data
    from ugna.data.store import FrameStore
    from ugna.run.session import (needs_renderer, prepare_synthesis, quality_oracle,
                                  renderer_cache_dir)

    prepared = set()
    resolved = []
    for label, seed, run_dir, cfg in cells:
        full = resolve_data(cfg, progress) if cfg is not None else load_run_config(run_dir)
        if needs_renderer(full) and renderer_cache_dir(full) not in prepared:
            prepare_synthesis(full, progress)  # fits once (or loads a finished fit)
            prepared.add(renderer_cache_dir(full))
            with FrameStore.open(full.data) as store:
                quality_oracle(full, store)  # the views' scorer, also fitted once, here
        resolved.append((label, seed, run_dir, full if cfg is not None else None))
    failed = []
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(_cell_in_child, run_dir, cfg): (label, seed, run_dir)
                   for label, seed, run_dir, cfg in resolved}
        if progress:
            print(f"== {len(futures)} runs in {jobs} processes", flush=True)
        for fut in as_completed(futures):
            label, seed, run_dir = futures[fut]
            error = fut.result()
            if error:
                failed.append(f"{label} seed {seed}: {error}")
            elif progress:
                print(f"== done: {label} seed {seed} -> {run_dir}", flush=True)
            on_done()
    if failed:
        raise UgnaError("experiment runs failed (the others are kept): " + "; ".join(failed))


def validation_curves(out: Path, rows: list[dict]) -> dict[str, list[list[tuple[int, float]]]]:
    """Row label -> per finished or running seed, its (epoch, validation R@1) points."""
    curves = {}
    for row in rows:
        runs = []
        for path in sorted((out / slug(row["label"])).glob("seed*/metrics.jsonl")):
            recs = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
            runs.append([(r["epoch"], r["val_recall@1"]) for r in recs if "val_recall@1" in r])
        curves[row["label"]] = runs
    return curves


def query_hits(eval_doc: dict) -> dict[str, bool] | None:
    """Per test query name of an eval-test.json document: whether its first positive is at
    rank 1 (None where the document has no per-query results: written by an older ugna)."""
    pq = eval_doc.get("per_query")
    if pq is None:
        return None
    return dict(zip(pq["names"], (np.array(pq["first_positive_rank"]) == 1).tolist()))


def row_hits(out: Path, label: str, seeds: list[int]) -> dict[int, dict[str, bool]]:
    """Seed -> `query_hits` of one row's finished runs (seeds without per-query results are
    left out)."""
    hits = {}
    for seed in seeds:
        path = out / slug(label) / f"seed{seed}" / "eval-test.json"
        if path.is_file() and (h := query_hits(json.loads(path.read_text()))):
            hits[seed] = h
    return hits


def paired_differences(out: Path, spec: dict, seeds: list[int]) -> list[dict]:
    """For each of the spec's comparisons [a, b] that both ran: the paired difference of test
    R@1 (all queries, percentage points) over the seeds both ran, with its 95% bootstrap
    interval over test queries (``ci95``: the seeds' hits averaged first), the interval that
    resamples seeds as well (``ci95_seeds_queries``, `hierarchical_interval`) and in how many
    of those seeds a's R@1 beat b's (``seed_wins``)."""
    result = []
    for a, b in spec.get("comparisons", []):
        hits = {label: row_hits(out, label, seeds) for label in (a, b)}
        common = sorted(set(hits[a]) & set(hits[b]))
        if not common:
            continue
        names = sorted(set.intersection(*(set(hits[x][s]) for x in (a, b) for s in common)))
        mats = {x: np.array([[hits[x][s][n] for n in names] for s in common], dtype=float)
                for x in (a, b)}
        diff = (mats[a].mean(0) - mats[b].mean(0)) * 100
        lo, hi = bootstrap_interval(diff, BOOTSTRAP, seed=0)
        hlo, hhi = hierarchical_interval(mats[a], mats[b], BOOTSTRAP, seed=0)
        wins = int((mats[a].mean(1) > mats[b].mean(1)).sum())
        result.append({"a": a, "b": b, "seeds": common, "queries": len(names),
                       "difference": float(diff.mean()), "ci95": [lo, hi],
                       "ci95_seeds_queries": [hlo, hhi], "seed_wins": wins})
    return result


def bootstrap_interval(values: np.ndarray, resamples: int, seed: int = 0,
                       level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of `values` (resampled with replacement)."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(values), size=(resamples, len(values)))
    means = values[idx].mean(axis=1)
    tail = (1 - level) / 2 * 100
    return float(np.percentile(means, tail)), float(np.percentile(means, 100 - tail))


def hierarchical_interval(hits_a: np.ndarray, hits_b: np.ndarray | None = None,
                          resamples: int = BOOTSTRAP, seed: int = 0,
                          level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of mean R@1 (percent) carrying both sources of variance: each
    resample draws as many seeds as there are (with replacement) and one resample of the test
    queries (with replacement), shared by the drawn seeds because every seed is tested on the
    same places (so identical seeds give the query-only interval). `hits_a` [seeds, queries]
    holds one row's 0/1 R@1 hits; with `hits_b` (another row's, over the same queries, any
    number of seeds) the interval is of the difference a - b: b's seeds drawn independently
    of a's, the queries paired."""
    rng = np.random.default_rng(seed)
    hits_a = np.asarray(hits_a, dtype=float)
    n_seeds, n_q = hits_a.shape
    if hits_b is not None:
        hits_b = np.asarray(hits_b, dtype=float)
        n_seeds = max(n_seeds, len(hits_b))
    q = rng.integers(0, n_q, size=(resamples, 1, n_q))
    sa = rng.integers(0, len(hits_a), size=(resamples, n_seeds, 1))
    stat = hits_a[sa, q].mean(axis=(1, 2))
    if hits_b is not None:
        sb = rng.integers(0, len(hits_b), size=(resamples, n_seeds, 1))
        stat = stat - hits_b[sb, q].mean(axis=(1, 2))
    tail = (1 - level) / 2 * 100
    return float(np.percentile(stat, tail) * 100), float(np.percentile(stat, 100 - tail) * 100)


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
            entry["database"] = results[0]["database"]
            entry["queries"] = results[0]["groups"]["all"]["queries"]
            entry.update(synthesis_summary(out / slug(row["label"]), seeds))
        for key in ("group", "column"):
            if key in row:
                entry[key] = row[key]
        table.append(entry)
    return table


QUALITY_COLUMNS = {"base PSNR": ("base", "psnr_median"), "added PSNR": ("added", "psnr_median"),
                   "base sharpness": ("base", "sharpness_median"),
                   "added sharpness": ("added", "sharpness_median")}
"""Table columns from each run's views-quality.json: median PSNR (dB) against the oracle and
median sharpness (1 = the oracle's) of the training-pose renders and of the added views."""


def synthesis_summary(row_dir: Path, seeds: list[int]) -> dict:
    """Of one row's finished runs that synthesised: the renderer, the mean over seeds of the
    `QUALITY_COLUMNS`, the fit seconds and the render milliseconds per view (nothing for a
    row that renders nothing)."""
    docs = []
    for seed in seeds:
        path = row_dir / f"seed{seed}" / "views-quality.json"
        if path.is_file() and (row_dir / f"seed{seed}" / "eval-test.json").is_file():
            docs.append(json.loads(path.read_text()))
    if not docs:
        return {}
    out = {"renderer": docs[0]["renderer"]}
    for name, (kind, key) in QUALITY_COLUMNS.items():
        vals = [d[kind][key] for d in docs if kind in d]
        if vals:
            out[name] = float(np.mean(vals))
    fits = [d["renderer_fit_s"] for d in docs if d.get("renderer_fit_s") is not None]
    if fits:
        out["fit s"] = float(max(fits))  # one fit shared by the seeds
    ms = [d["render_ms_per_view"] for d in docs if d.get("render_ms_per_view") is not None]
    if ms:
        out["render ms"] = float(np.mean(ms))
    return out
