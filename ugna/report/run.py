"""The Markdown report of one training run (``RUN_DIR/report.md``): formatting only."""
from __future__ import annotations

from ugna.metrics import RECALL_NS
from ugna.report.tables import markdown_table


def run_report(name: str, cfg, result: dict, info: dict, history: list[dict],
               thresholds: str, quality: dict | None = None) -> str:
    """A short Markdown report of a finished run `name` (`cfg`: its RunConfig; `result`: its
    test evaluation; `info`: run-info.json; `history`: metrics.jsonl's records; `quality`:
    views-quality.json, for a run that synthesised views)."""
    rows = [{"group": g, "queries": v["queries"],
             **{f"R@{n}": v["recall"][str(n)] for n in RECALL_NS}, "chance R@1": v["chance"]["1"]}
            for g, v in result["groups"].items()]
    epochs = [{"epoch": r["epoch"], "loss": r.get("loss"), "triplets": r.get("triplets"),
               "failing": r.get("failing_queries"), "pos. own session": r.get("positives_own_session"),
               "pos. shift m": r.get("positive_shift_m"), "pos. turn deg": r.get("positive_turn_deg"),
               "val R@1": r.get("val_recall@1"), "failures": r.get("failures"),
               "views added": r.get("views_added"), "synthetic in db": r.get("synthetic_views"),
               "s": r.get("time_s")}
              for r in history]
    s = cfg.synthesis
    lines = [
        f"# Run {name}", "",
        f"- paradigm **{cfg.paradigm}**, data organisation **{cfg.organisation()}**, network "
        f"**{cfg.model.network}** ({cfg.model.trunk.arch}, {cfg.model.image_size[0]}x"
        f"{cfg.model.image_size[1]}), seed {cfg.seed}",
        f"- data: `{cfg.data}`",
        (f"- renderer **{s.renderer}** ({s.renderer_preset}), cached at `{info.get('renderer_dir')}`"
         f" (fit {info.get('renderer_fit_s', float('nan')):.0f} s when it was made)"
         if info.get("renderer_dir") else "- renderer: none (this run synthesises nothing)"),
        f"- budget {s.budget} views per synthesis event (failures {s.failures} x K {s.K}), M {s.M}, "
        f"selection {s.selection}, retain {s.retain}",
        f"- best checkpoint: epoch {result['epoch']} of {result['epochs_run']} "
        f"(stopped: {result.get('stop_reason')}); training {result['train_seconds'] / 60:.1f} min",
        f"- processes: {_world_text(info)}",
        "",
        f"## Test Recall@N ({thresholds}, "
        f"{result['database']} database frames)", "",
        markdown_table(rows), "", "![Recall@N](recall-test.png)", "",
        *quality_lines(quality),
        "## Epochs", "",
        "triplets: (query, positive, negative) triplets trained; failing: queries whose top-1 "
        "was not a positive when the epoch was mined; pos. own session / shift / turn: of the "
        "mined positives, the share from the query's own session and the median camera shift "
        "and turn from the query; failures: the training queries failing after the epoch (the "
        "ugna paradigm's input).", "",
        markdown_table(epochs), "",
    ]
    return "\n".join(lines)


def _world_text(info: dict) -> str:
    """How many processes trained the run (run-info.json's ``world_size``; older runs: 1)."""
    n = int(info.get("world_size") or 1)
    if n == 1:
        return "1 (no distributed training)"
    sizes = info.get("world_sizes") or [n]
    return (f"{n} (DistributedDataParallel, rank 0 the writer)"
            + (f"; invocations ran with {', '.join(map(str, sizes))}" if len(set(sizes)) > 1 else ""))


def quality_lines(quality: dict | None) -> list[str]:
    """The report's section on the synthetic views (`ugna.synthesis.quality`), if any."""
    if not quality:
        return []
    ms = quality.get("render_ms_per_view")
    lines = ["## Synthetic views", "",
             f"Renderer {quality['renderer']} ({quality['renderer_preset']}): fit "
             f"{_num(quality.get('renderer_fit_s'), '.0f')} s; this run rendered "
             f"{quality.get('rendered', 0)} views, {_num(ms, '.1f')} ms each.", ""]
    rows = [{"views": kind, "scored": q["views"], "in store": q["of"],
             "PSNR median dB": q["psnr_median"], "PSNR mean dB": q["psnr_mean"],
             "sharpness (1 = oracle)": q["sharpness_median"],
             "turned > 25 deg": q.get("turned_gt_25deg")}
            for kind in ("base", "added") if (q := quality.get(kind))]
    if rows:
        lines += ["Against the oracle's render of the same pose in the same appearance (base: "
                  "the renders at the training poses; added: the paradigm's views left at the "
                  "end):", "", markdown_table(rows), ""]
    elif quality.get("quality"):
        lines += [quality["quality"], ""]
    return lines


def _num(v, fmt: str) -> str:
    return "?" if v is None else format(v, fmt)
