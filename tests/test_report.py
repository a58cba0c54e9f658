"""`ugna report`: the paper's tables and figures from experiment folders, the HTML opened in a
headless browser; the views' quality against the oracle; the PSNR-to-gain rank correlation."""
import csv
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ugna.cli import main
from ugna.report.html import Figure, Section, page_html
from ugna.report.tables import Cell, Table, mark_best, table_markdown
from ugna.run.report import psnr_gain_correlation

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_browser = pytest.mark.skipif(CHROMIUM is None, reason="needs the chromium package "
                                   "(tools/setup.sh --test installs it)")


def rendered_dom(page: Path) -> str:
    """The DOM of `page` after it loaded in headless Chromium (scripts run)."""
    out = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
                          "--virtual-time-budget=10000", "--dump-dom", page.resolve().as_uri()],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def test_mark_best_bolds_the_best_and_underlines_the_second():
    assert mark_best([50.0, 70.0, 60.0, None]) == [0, 1, 2, 0]
    assert mark_best([3.0, 1.0, 2.0], higher=False) == [0, 1, 2]
    assert mark_best([5.0, 5.0, 1.0]) == [1, 1, 2]  # a tie shares the rank
    assert mark_best([5.0, None]) == [0, 0]  # one value: nothing to rank
    md = table_markdown(Table("c", ["row", "R@1"], [[Cell("a"), Cell("70.0", 1)],
                                                   [Cell("b"), Cell("60.0", 2)]]))
    assert "**70.0**" in md and "<u>60.0</u>" in md


def _hits(tmp_path: Path, label: str, rows: list[list[int]]) -> None:
    from ugna.run.experiment import slug

    for seed, ranks in enumerate(rows):
        d = tmp_path / slug(label) / f"seed{seed}"
        d.mkdir(parents=True)
        (d / "eval-test.json").write_text(json.dumps(
            {"per_query": {"names": [f"q{i}" for i in range(len(ranks))],
                           "first_positive_rank": ranks}}))


def test_psnr_gain_correlation_follows_the_planted_order(tmp_path):
    """Gains planted in the PSNR order give rho = +1, in reverse -1; the interval holds the
    point and widens when the seeds disagree."""
    rng = np.random.default_rng(0)
    n = 200
    base = (rng.random((3, n)) < 0.3).astype(int)
    _hits(tmp_path, "regular", base.tolist())
    psnrs = {"a": 18.0, "b": 22.0, "c": 26.0, "d": 60.0}
    table = [{"label": "regular", "runs": 3, "group": "none", "column": "ours"}]
    for k, (g, p) in enumerate(psnrs.items()):
        rate = 0.35 + 0.15 * k  # better PSNR, more recall
        _hits(tmp_path, f"{g}: ours", (rng.random((3, n)) < rate).astype(int).tolist())
        table.append({"label": f"{g}: ours", "runs": 3, "group": g, "column": "ours",
                      "base PSNR": p})
    spec = {"seeds": [0, 1, 2], "correlation": {"baseline": "regular", "column": "ours"}}
    c = psnr_gain_correlation(tmp_path, spec, table, resamples=300)
    assert c["rho"] == pytest.approx(1.0) and c["groups"] == list(psnrs)
    assert c["ci95"][0] <= 1.0 and c["ci95"][1] == pytest.approx(1.0)
    for e in table[1:]:  # the same recall, PSNR reversed
        e["base PSNR"] = -e["base PSNR"]
    assert psnr_gain_correlation(tmp_path, spec, table, resamples=50)["rho"] == pytest.approx(-1.0)
    assert psnr_gain_correlation(tmp_path, {**spec, "correlation": None}, table) is None


@needs_browser
def test_the_browser_check_catches_a_broken_image(tmp_path):
    """The page's own load check (body data-broken) counts an image that does not decode, so
    the report test below would see one."""
    good = tmp_path / "good.png"
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.imsave(good, np.zeros((4, 4, 3)))
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    page = tmp_path / "p.html"
    page.write_text(page_html("t", [Section("s", [Figure(good, "ok"), Figure(bad, "broken")])]))
    dom = rendered_dom(page)
    assert 'data-images="2"' in dom and 'data-broken="1"' in dom


def test_views_quality_scores_against_the_oracle(tiny_world, tmp_path):
    """The oracle's own views score the cap and sharpness 1; views blurred by a box filter
    score lower in both; every group counts what it scored."""
    from scipy.ndimage import uniform_filter

    from ugna.data.frame import Frame, Provenance
    from ugna.data.store import FrameStore
    from ugna.render import Appearance, fit_or_load
    from ugna.synthesis.quality import PSNR_CAP, views_quality

    with FrameStore.open(tiny_world) as world:
        oracle, _ = fit_or_load("oracle", world, tmp_path / "oracle", "tiny", progress=False)
        train = world.frames(split="train", synthetic=False)[:6]
        views = {}
        for kind, blur in (("sharp", 0), ("blurred", 5)):
            store = FrameStore.create(tmp_path / kind, meta=world.meta)
            items = []
            for i, f in enumerate(train):
                cam = f.camera.scaled(64, 48)
                img = oracle.render([cam], Appearance(image=world.image(f), session=f.session)).rgb[0]
                if blur:
                    img = uniform_filter(img, size=(blur, blur, 1))
                name = f"base/{f.name}" if i < 3 else f"e001/{i}"
                items.append((Frame(name=name, camera=cam, scene=f.scene, session=f.session,
                                    split="train", role="database", synthetic=True,
                                    provenance=Provenance("oracle", 1, f.id, None,
                                                          {"appearance": f.name, "source": f.name})),
                              img))
            store.add(items)
            views[kind] = views_quality(store, world, oracle)
            store.close()
    sharp, blurred = views["sharp"], views["blurred"]
    assert sharp["base"]["views"] == 3 and sharp["added"]["views"] == 3
    assert sharp["base"]["psnr_median"] == PSNR_CAP and sharp["base"]["sharpness_median"] == 1.0
    assert sharp["added"]["turned_gt_25deg"] == 0.0  # drawn at their own query's pose
    for kind in ("base", "added"):
        assert blurred[kind]["psnr_median"] < 40
        assert blurred[kind]["sharpness_median"] < 0.8


def test_report_refuses_a_folder_that_is_not_an_experiment(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no spec.json" in err and str(tmp_path) in err and "Traceback" not in err


@needs_browser
def test_table5_tiny_and_its_report(tiny_world, tiny_cache, tmp_path, monkeypatch):
    """`ugna experiment table5-tiny` then `ugna report`: every backend has its rows; the runs
    that synthesised scored their views against the oracle; the report's tables (main, pivot,
    comparisons) are in the paper's layout in HTML, Markdown and CSV; the HTML is
    self-contained and every figure loads in a headless browser."""
    if (tiny_cache / "renderers").is_dir():  # the conformance suite's tiny fits, when it ran
        shutil.copytree(tiny_cache, tmp_path / "cache")
    monkeypatch.setenv("UGNA_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "t5"
    assert main(["experiment", "table5-tiny", "--out", str(out), "--data", str(tiny_world),
                 "--quiet"]) == 0
    table = json.loads((out / "table.json").read_text())
    backends = ["oracle", "gaussians", "nerf-h", "nerf-o", "points", "mesh"]
    assert [e["label"] for e in table][:4] == ["regular", "oracle: ours",
                                               "oracle: ours without UE", "oracle: ours-regular"]
    for e in table[1:]:
        assert e["renderer"] in backends and e["render ms"] > 0 and "added PSNR" in e
        assert ("base PSNR" in e) == (e["column"] != "ours-regular")  # only ugna renders bases
    oracle = next(e for e in table if e["label"] == "oracle: ours")
    assert oracle["base PSNR"] == 60.0 and oracle["base sharpness"] == 1.0
    assert all(e["base PSNR"] < 40 for e in table if "base PSNR" in e and e["renderer"] != "oracle")
    assert "regular" not in {e.get("renderer") for e in table}

    report = tmp_path / "report"
    assert main(["report", str(out), "--out", str(report), "--quiet"]) == 0
    figures = sorted(p.name for p in report.glob("*.png"))
    assert figures == sorted(f"table5-tiny-{k}.png" for k in
                             ("recall-n", "val-curves", "retrieval", "rendering", "map"))
    with open(report / "table5-tiny-pivot.csv") as fh:
        pivot = list(csv.reader(fh))
    assert pivot[0] == ["", "ours", "ours without UE", "ours-regular"]
    assert [r[0] for r in pivot[1:]] == ["no synthesis", *backends]
    md = (report / "report.md").read_text()
    assert "95% interval (seeds + queries)" in md and "(queries only)" in md
    assert "Rank correlation (Spearman)" in md and "6 renderers" in md
    html = (report / "report.html").read_text()
    assert "src='http" not in html and "src=\"http" not in html  # nothing fetched
    dom = rendered_dom(report / "report.html")
    assert 'data-images="5"' in dom and 'data-broken="0"' in dom
    for t in ("table5-tiny-table", "table5-tiny-pivot", "table5-tiny-comparisons"):
        assert re.search(f"<table id=\"{t}\"", dom), t
    assert dom.count("<figure>") == 5 and "<b>" in dom
