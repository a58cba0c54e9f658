"""`ugna report EXPERIMENT_DIR...`: the paper's tables and figures from finished experiments.

For each experiment folder (`ugna experiment ... --out DIR`; its ``spec.json`` says what the
rows are) the report holds, in the paper's layout:

* the experiment's table: one line per row, test Recall@1 (all queries, then each query group)
  and Recall@5 as mean ± sample std over the seeds that finished, n seeds, best in bold and
  second underlined per column, the thresholds and the dataset sizes stated under it; beside
  it, for rows that synthesised, the median PSNR and sharpness of their views against the
  oracle (training-pose renders and added views), the renderer's fit seconds and its render
  milliseconds per view;
* the pivot table, when the spec's rows carry ``group`` / ``column`` (Table I: paradigm x
  network; Table V: renderer x variant);
* the paired differences of the spec's comparisons, with the interval that resamples seeds and
  test queries, the query-only one, and the per-seed wins;
* for a spec with ``correlation: {baseline: ROW, column: COLUMN}``: the Spearman rank
  correlation across groups of the training-pose renders' PSNR with the recall gain of the
  group's COLUMN row over ROW, with an interval that resamples seeds and queries
  (`psnr_gain_correlation`);
* figures (PNG): Recall@N curves of every row (the paper's Fig. 3), the validation curves, a
  qualitative retrieval sheet (queries, each row's top-1, correct / incorrect: Fig. 4), a
  rendering sheet (the same test places drawn by every backend beside the real image, with
  PSNR: Fig. 5) and a top-down map of the real poses, the failing queries and the chosen
  candidates coloured by uncertainty.

Written into OUT: ``report.html`` (self-contained: figures inlined), ``report.md`` (figures
linked), one CSV per table and the PNGs. Everything is computed from the run folders, so a
report of a partly finished experiment shows what has finished.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ugna.data.imageio import atomic_write_bytes
from ugna.errors import UgnaError
from ugna.report.html import Figure, Section, page_html, page_markdown
from ugna.report.tables import Cell, Table, mark_best, table_csv
from ugna.run.experiment import (BOOTSTRAP, QUALITY_COLUMNS, SPEC_FILE, collect,
                                 paired_differences, row_hits, slug, validation_curves)

SHEET_QUERIES = 5
"""Queries on the qualitative retrieval sheet."""
SHEET_PLACES = 4
"""Test places on the rendering sheet."""
SHEET_SIZE = (96, 128)
"""(H, W) of the rendering sheet's images."""


def load_experiment(exp_dir: Path) -> dict:
    """The spec an experiment folder was run with (``spec.json``), checked to be one."""
    path = Path(exp_dir) / SPEC_FILE
    if not path.is_file():
        raise UgnaError(f"{exp_dir}: no {SPEC_FILE}; is this an `ugna experiment --out` folder? "
                        "(one made before ugna wrote it: run the same `ugna experiment` command "
                        "once more - finished runs are read, not redone - and it is written)")
    spec = json.loads(path.read_text())
    if not isinstance(spec, dict) or not isinstance(spec.get("rows"), list):
        raise UgnaError(f"{path}: not an experiment spec (no list of rows)")
    return spec


def _fmt(e: dict, key: str) -> str:
    return f"{e[key]:.1f} ± {e[key + ' std']:.1f}" if key in e else ""


def main_table(name: str, spec: dict, table: list[dict]) -> Table:
    """One line per row: test R@1 (all, then each group), all R@5, seeds, synthesis columns."""
    done = [e for e in table if e["runs"]]
    groups = [k[: -len(" R@1")] for k in (done[0] if done else {}) if k.endswith(" R@1")]
    keys = [f"{g} R@1" for g in groups] + (["all R@5"] if "all R@5" in (done[0] if done else {}) else [])
    synth = [c for c in [*QUALITY_COLUMNS, "fit s", "render ms"] if any(c in e for e in table)]
    header = ["row", "seeds", *keys, *synth, "train min"]
    marks = {k: mark_best([e.get(k) for e in table]) for k in keys}
    rows = []
    for i, e in enumerate(table):
        cells = [Cell(e["label"]), Cell(str(e["runs"]))]
        cells += [Cell(_fmt(e, k), marks[k][i]) for k in keys]
        cells += [Cell("" if c not in e else f"{e[c]:.2f}" if "sharpness" in c
                       else f"{e[c]:.0f}" if c == "fit s" else f"{e[c]:.1f}") for c in synth]
        cells.append(Cell(f"{e['minutes']:.1f}" if "minutes" in e else ""))
        rows.append(cells)
    notes = [f"Test Recall@N (%), mean ± sample std over the seeds that finished (of "
             f"{', '.join(map(str, spec.get('seeds', [])))}); the best in bold, the "
             "second underlined per column."]
    if done:
        notes.append(f"{done[0]['thresholds']}; test database {done[0].get('database', '?')} "
                     f"frames, {done[0].get('queries', '?')} queries.")
    if synth:
        notes.append("PSNR (dB) and sharpness (1 = the oracle's) are medians against the "
                     "oracle at the same pose and appearance: base = the renders at the "
                     "training poses, added = the paradigm's views; fit s: the renderer's fit; "
                     "render ms: per view, as the runs rendered them.")
    return Table(spec.get("title", name), header, rows, notes, name=f"{name}-table")


def pivot_table(name: str, spec: dict, table: list[dict]) -> Table | None:
    """Groups as lines, columns as columns, test R@1 (all) mean ± std (n) in each cell; best
    and second per column marked (None when the rows carry no group)."""
    if not any("group" in e for e in table):
        return None
    groups = list(dict.fromkeys(e["group"] for e in table))
    columns = list(dict.fromkeys(e["column"] for e in table))
    cell = {(e["group"], e["column"]): e for e in table}
    marks = {c: mark_best([cell.get((g, c), {}).get("all R@1") for g in groups]) for c in columns}
    rows = []
    for i, g in enumerate(groups):
        line = [Cell(g)]
        for c in columns:
            e = cell.get((g, c))
            text = "" if e is None or "all R@1" not in e else f"{_fmt(e, 'all R@1')} ({e['runs']})"
            line.append(Cell(text, marks[c][i]))
        rows.append(line)
    return Table(f"{spec.get('title', name)}: test R@1 (%), mean ± std (seeds)", ["", *columns],
                 rows, ["Cells without runs are empty; best in bold, second underlined per "
                        "column."], name=f"{name}-pivot")


def comparisons_table(name: str, comparisons: list[dict]) -> Table | None:
    if not comparisons:
        return None
    rows = [[Cell(f"{c['a']} − {c['b']}"), Cell(", ".join(map(str, c["seeds"]))),
             Cell(str(c["queries"])), Cell(f"{c['difference']:+.1f}"),
             Cell(_interval(c.get("ci95_seeds_queries"))), Cell(_interval(c["ci95"])),
             Cell(f"{c['seed_wins']} of {len(c['seeds'])}" if "seed_wins" in c else "")]
            for c in comparisons]
    return Table("Paired differences of test R@1 (all queries, percentage points)",
                 ["a − b", "seeds", "queries", "difference", "95% interval (seeds + queries)",
                  "95% interval (queries only)", "a > b in seeds"], rows,
                 [f"Percentile bootstrap, {BOOTSTRAP} resamples: seeds + queries resamples the "
                  "seeds of each row and the test queries (shared, paired); queries only "
                  "resamples the test queries of the seed-averaged hits."],
                 name=f"{name}-comparisons")


def _interval(ci) -> str:
    return "" if ci is None else f"[{ci[0]:+.1f}, {ci[1]:+.1f}]"


def psnr_gain_correlation(out: Path, spec: dict, table: list[dict],
                          resamples: int = 2000, seed: int = 0) -> dict | None:
    """Spearman's rank correlation, across the groups (renderers) whose ``column`` row has
    scored views, of the training-pose renders' median PSNR with that row's test R@1 gain over
    the ``baseline`` row (spec key ``correlation``), with a 95% percentile interval: each
    resample draws one resample of the test queries (shared) and, for every row, its seeds with
    replacement, so the interval carries the recall's seed and query variance (the PSNRs are
    held fixed). None without the key or with fewer than three such groups."""
    from scipy.stats import spearmanr

    how = spec.get("correlation")
    if not how:
        return None
    by_label = {e["label"]: e for e in table}
    rows = [e for e in table if e.get("column") == how["column"] and "base PSNR" in e and e["runs"]]
    base = row_hits(out, how["baseline"], spec.get("seeds", []))
    if len(rows) < 3 or not base or how["baseline"] not in by_label:
        return None
    hits = {e["label"]: row_hits(out, e["label"], spec.get("seeds", [])) for e in rows}
    names = sorted(set.intersection(*(set(h) for hh in [base, *hits.values()]
                                      for h in hh.values())))
    mat = {k: np.array([[h[n] for n in names] for h in hh.values()], float)
           for k, hh in [("__base__", base), *hits.items()]}
    psnr = np.array([e["base PSNR"] for e in rows])
    gain = np.array([mat[e["label"]].mean() - mat["__base__"].mean() for e in rows]) * 100
    if np.ptp(gain) == 0 or np.ptp(psnr) == 0:  # no order to correlate
        return {"rho": None, "ci95": None, "groups": [e.get("group") for e in rows],
                "psnr": psnr.tolist(), "gain": gain.tolist(), "baseline": how["baseline"],
                "column": how["column"], "queries": len(names), "resamples": 0}
    rho = float(spearmanr(psnr, gain).statistic)
    rng = np.random.default_rng(seed)
    stats = []
    for _ in range(resamples):
        q = rng.integers(0, len(names), len(names))

        def draw(m):
            return m[rng.integers(0, len(m), len(m))][:, q].mean()
        b = draw(mat["__base__"])
        g = np.array([draw(mat[e["label"]]) - b for e in rows])
        stats.append(0.0 if np.ptp(g) == 0 else spearmanr(psnr, g).statistic)  # ties: no order
    lo, hi = np.percentile(stats, [2.5, 97.5])
    return {"rho": rho, "ci95": [float(lo), float(hi)], "groups": [e.get("group") for e in rows],
            "psnr": psnr.tolist(), "gain": gain.tolist(), "baseline": how["baseline"],
            "column": how["column"], "queries": len(names), "resamples": resamples}


def correlation_text(c: dict | None) -> str | None:
    if c is None:
        return None
    pairs = ", ".join(f"{g} {p:.1f} dB / {d:+.1f}" for g, p, d in zip(c["groups"], c["psnr"], c["gain"]))
    if c["rho"] is None:
        return (f"Rank correlation (Spearman) of the training-pose renders' PSNR with the test "
                f"R@1 gain of '{c['column']}' over '{c['baseline']}', across "
                f"{len(c['groups'])} renderers: undefined (the gains or the PSNRs are all "
                f"equal). Per renderer: {pairs}.")
    return (f"Rank correlation (Spearman) of the training-pose renders' PSNR with the test R@1 "
            f"gain of '{c['column']}' over '{c['baseline']}', across {len(c['groups'])} "
            f"renderers: rho = {c['rho']:+.2f}, 95% interval [{c['ci95'][0]:+.2f}, "
            f"{c['ci95'][1]:+.2f}] (seeds and {c['queries']} queries resampled, "
            f"{c['resamples']} resamples; PSNRs fixed). Per renderer: {pairs}.")


def recall_curves(out: Path, spec: dict) -> dict[str, tuple[np.ndarray, np.ndarray, int]]:
    """Row label -> (mean, std, seeds) of its test Recall@1..20 curve (all queries)."""
    curves = {}
    for row in spec["rows"]:
        runs = [json.loads(p.read_text())["groups"]["all"]["curve"]
                for s in spec.get("seeds", [])
                if (p := out / slug(row["label"]) / f"seed{s}" / "eval-test.json").is_file()]
        if runs:
            a = np.array(runs, float)
            curves[row["label"]] = (a.mean(0), a.std(0), len(runs))
    return curves


def _first_run(out: Path, label: str, spec: dict) -> Path | None:
    for s in spec.get("seeds", []):
        run = out / slug(label) / f"seed{s}"
        if (run / "eval-test.json").is_file():
            return run
    return None


def _dataset(run: Path, data: str | None):
    from ugna.data.store import FrameStore
    from ugna.run.config import load_run_config

    path = data or load_run_config(run).data
    if not Path(path, "manifest.sqlite").is_file():
        return None
    return FrameStore.open(path)


def retrieval_figure(out: Path, spec: dict, data: str | None, path: Path) -> Figure | None:
    """The qualitative sheet: the test queries on which the rows disagree most (then evenly
    spread), each row's top-1 (its first finished seed)."""
    runs = {r["label"]: run for r in spec["rows"] if (run := _first_run(out, r["label"], spec))}
    docs = {k: json.loads((v / "eval-test.json").read_text())["per_query"] for k, v in runs.items()}
    docs = {k: d for k, d in docs.items() if "top1" in d}
    if not docs:
        return None
    store = _dataset(next(iter(runs.values())), data)
    if store is None:
        return None
    with store:
        frames = {f.name: f for f in store.frames(split="test", synthetic=False)}
        first = next(iter(docs.values()))
        hits = np.array([[r == 1 for r in d["first_positive_rank"]] for d in docs.values()])
        spread = hits.mean(0)
        disagreement = np.minimum(spread, 1 - spread)
        order = np.argsort(-disagreement, kind="stable")[:SHEET_QUERIES]
        queries = [store.image(frames[first["names"][i]]) for i in order]
        cols = {k: [(store.image(frames[d["top1"][i]]), bool(d["first_positive_rank"][i] == 1))
                    for i in order] for k, d in docs.items()}
    from ugna.report.figures import retrieval_sheet

    return Figure(retrieval_sheet(queries, cols, path, spec.get("title", "")),
                  "Qualitative retrieval (paper Fig. 4): test queries (blue) where the rows "
                  "disagree most, and each row's top-1 database image (first finished seed): "
                  "green a positive, red not.")


def rendering_figure(out: Path, spec: dict, data: str | None, path: Path,
                     progress: bool = False) -> tuple[Figure | None, list[str]]:
    """The same test places drawn by every fitted renderer the rows used (their cached fits),
    at `SHEET_SIZE`, in each place's own appearance, beside the real image; with the notes of
    renderers whose fit is not on this machine."""
    from ugna.data.files import read_json_object
    from ugna.metrics import psnr
    from ugna.render import Appearance, load_fitted
    from ugna.report.figures import image_sheet

    dirs: dict[str, Path] = {}
    any_run = None
    for row in spec["rows"]:
        run = _first_run(out, row["label"], spec)
        if run is None:
            continue
        any_run = any_run or run
        info_path = run / "run-info.json"
        info = read_json_object(info_path, "run-info.json") if info_path.is_file() else {}
        if info.get("renderer_dir"):
            q = run / "views-quality.json"
            name = json.loads(q.read_text())["renderer"] if q.is_file() else Path(info["renderer_dir"]).name
            dirs.setdefault(name, Path(info["renderer_dir"]))
    if not dirs or any_run is None:
        return None, []
    store = _dataset(any_run, data)
    if store is None:
        return None, [f"rendering sheet: the dataset of {any_run} is not on this machine"]
    notes = []
    h, w = SHEET_SIZE
    with store:
        test = store.frames(split="test", role="query", synthetic=False)
        places = [test[i] for i in np.linspace(0, len(test) - 1, SHEET_PLACES).round().astype(int)]
        real = [_resized(store.image(f), w, h) for f in places]
        cols: dict[str, list] = {"real": [(im, None) for im in real]}
        for name, d in dirs.items():
            if not (d / "renderer.json").is_file():
                notes.append(f"rendering sheet: {name}'s fit ({d}) is not on this machine")
                continue
            renderer = load_fitted(d)
            col = []
            for f, gt in zip(places, real):
                app = Appearance(image=store.image(f), session=f.session)
                img = renderer.render([f.camera.scaled(w, h)], app).rgb[0]
                col.append((img, psnr(img, gt)))
            cols[name] = col
            if progress:
                print(f"rendering sheet: {name} drawn", flush=True)
    if len(cols) < 2:
        return None, notes
    return Figure(image_sheet(cols, path, spec.get("title", "")),
                  f"Rendering (paper Fig. 5): {SHEET_PLACES} test places as the real image and "
                  "as each backend the rows used draws them, in the place's own appearance, "
                  "with PSNR against the real image."), notes


def _resized(img: np.ndarray, w: int, h: int) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.fromarray(img).resize((w, h), Image.BILINEAR))


def map_figure(out: Path, spec: dict, data: str | None, path: Path) -> Figure | None:
    """Top-down map of the first row (spec order) whose first finished run kept views made
    for failing queries: its real training poses, those queries and the chosen candidates."""
    from ugna.data.store import FrameStore
    from ugna.report.figures import pose_map
    from ugna.synthesis.organisation import BASE_PREFIX
    from ugna.synthesis.views import VIEWS_DIR

    for row in spec["rows"]:
        run = _first_run(out, row["label"], spec)
        if run is None or not (run / VIEWS_DIR / "manifest.sqlite").is_file():
            continue
        with FrameStore.open(run / VIEWS_DIR) as views:
            added = [f for f in views.frames() if not f.name.startswith(BASE_PREFIX)
                     and f.provenance and f.provenance.extra.get("kind", "").startswith("ugna")]
        if not added:
            continue
        store = _dataset(run, data)
        if store is None:
            return None
        with store:
            real = store.frames(split="train", synthetic=False)
        by_name = {f.name: f for f in real}
        scenes = {}
        for scene in sorted({f.scene for f in real}):
            mine = [f for f in added if f.scene == scene]
            failing = {f.provenance.extra["source"] for f in mine}
            scenes[scene] = {
                "real": np.array([f.camera.center for f in real if f.scene == scene]).reshape(-1, 3),
                "failing": np.array([by_name[n].camera.center for n in sorted(failing)]).reshape(-1, 3),
                "chosen": np.array([f.camera.center for f in mine]).reshape(-1, 3),
                "uncertainty": np.array([np.nan if f.provenance.uncertainty is None
                                         else f.provenance.uncertainty for f in mine], float)}
        return Figure(pose_map(scenes, path, f"{row['label']} ({run.name})"),
                      f"Top-down map of '{row['label']}' ({run.name}): the real training poses, "
                      "the failing queries views were made for, and the chosen candidate poses "
                      "coloured by the UE's uncertainty (the views the run's store kept).")
    return None


def experiment_sections(exp_dir: Path, out: Path, data: str | None = None,
                        progress: bool = False) -> tuple[list[Section], list[Table]]:
    """The report's sections for one experiment folder, and its tables (for the CSVs)."""
    from ugna.report.figures import plot_recall_rows, plot_validation

    exp_dir = Path(exp_dir)
    spec = load_experiment(exp_dir)
    name = slug(spec.get("name") or exp_dir.name)
    seeds = [int(s) for s in spec.get("seeds", [])]
    table = collect(exp_dir, spec, seeds, spec["rows"])
    if not any(e["runs"] for e in table):
        raise UgnaError(f"{exp_dir}: no run has finished yet (no ROW/seedK/eval-test.json)")
    comparisons = paired_differences(exp_dir, spec, seeds)
    tables = [t for t in (main_table(name, spec, table), pivot_table(name, spec, table),
                          comparisons_table(name, comparisons)) if t is not None]
    items: list = list(tables)
    if (text := correlation_text(psnr_gain_correlation(exp_dir, spec, table))):
        items.append(text)
    figures = []
    curves = recall_curves(exp_dir, spec)
    if curves:
        figures.append(Figure(plot_recall_rows(curves, out / f"{name}-recall-n.png",
                                               spec.get("title", "")),
                              "Test Recall@N of every row (paper Fig. 3): mean over seeds, "
                              "band ± 1 std."))
    val = plot_validation(out / f"{name}-val-curves.png", validation_curves(exp_dir, spec["rows"]),
                          spec.get("title", ""))
    if val:
        figures.append(Figure(val, "Validation Recall@1 per epoch of every run (one line per "
                                   "seed): whether each row converged under the schedule."))
    if (fig := retrieval_figure(exp_dir, spec, data, out / f"{name}-retrieval.png")):
        figures.append(fig)
    fig, notes = rendering_figure(exp_dir, spec, data, out / f"{name}-rendering.png", progress)
    if fig:
        figures.append(fig)
    if (fig := map_figure(exp_dir, spec, data, out / f"{name}-map.png")):
        figures.append(fig)
    return [Section(spec.get("title", name), [*items, *figures, *notes])], tables


def write_report(exp_dirs: list[Path], out: Path, data: str | None = None,
                 progress: bool = False) -> Path:
    """``OUT/report.html`` (self-contained), ``report.md``, a CSV per table and the figures of
    the experiments in `exp_dirs`; returns the HTML's path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sections, tables = [], []
    for d in exp_dirs:
        s, t = experiment_sections(Path(d), out, data, progress)
        sections += s
        tables += t
    title = "ugna report: " + ", ".join(Path(d).name for d in exp_dirs)
    for t in tables:
        atomic_write_bytes(out / f"{t.name}.csv", table_csv(t).encode())
    atomic_write_bytes(out / "report.md", page_markdown(title, sections, out).encode())
    atomic_write_bytes(out / "report.html", page_html(title, sections).encode())
    return out / "report.html"
