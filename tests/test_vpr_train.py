"""VPR training runs at the tiny size: run directory, determinism, exact resume after SIGKILL, CLI."""
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from _killing import run_until_marker_then_kill

from ugna.cli import main
from ugna.errors import UgnaError
from ugna.synthesis.paradigms import Regular, create_paradigm
from ugna.run.config import load_run_config, resolve_config
from ugna.run.loop import EarlyStopping
from ugna.run.session import resume_run, start_run

REPO = Path(__file__).resolve().parents[1]


def tiny_config(world, network="cricavpr", epochs=3):
    return resolve_config(network, "tiny", overrides={"data": str(world), "paradigm": "regular",
                                                      "train": {"epochs": epochs}})


def metrics(run_dir: Path) -> list[dict]:
    """metrics.jsonl without the wall-clock field."""
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in ("time_s", "render_s")} for r in rows]


def eval_results(run_dir: Path) -> dict:
    doc = json.loads((run_dir / "eval-test.json").read_text())
    return {k: doc[k] for k in ("groups", "epoch", "eval_batch", "thresholds")}


@pytest.fixture(scope="module")
def reference_run(tiny_world, tmp_path_factory) -> Path:
    """An uninterrupted tiny CricaVPR run (it draws dropout randomness: a strict resume test)."""
    out = tmp_path_factory.mktemp("vpr") / "reference"
    start_run(tiny_config(tiny_world), out, Regular(), progress=False)
    return out


def test_run_directory_has_everything(reference_run):
    names = {p.name for p in reference_run.iterdir()}
    assert {"config.yaml", "metrics.jsonl", "metrics.csv", "checkpoints", "eval-test.json",
            "recall-test.png"} <= names
    assert {p.name for p in (reference_run / "checkpoints").iterdir()} == {"last.pt", "best.pt"}
    doc = yaml.safe_load((reference_run / "config.yaml").read_text())
    assert doc["schema_version"] == 1 and doc["model"]["network"] == "cricavpr"
    assert load_run_config(reference_run).train.epochs == 3
    rows = metrics(reference_run)
    assert [r["epoch"] for r in rows] == [0, 1, 2, 3]
    assert all(r["triplets"] > 0 and r["loss"] > 0 for r in rows[1:])
    csv_lines = (reference_run / "metrics.csv").read_text().splitlines()
    assert csv_lines[0].startswith("epoch,loss,") and len(csv_lines) == 5
    result = json.loads((reference_run / "eval-test.json").read_text())
    assert set(result["groups"]) == {"all", "aligned", "shifted"}
    assert result["batch_dependent"] and result["eval_batch"] == 8
    assert result["thresholds"]["pos_dist"] == 6.0
    assert result["stop_reason"] == "epochs" and result["epochs_run"] == 3


def test_same_seed_same_metrics(reference_run, tiny_world, tmp_path):
    start_run(tiny_config(tiny_world), tmp_path / "again", Regular(), progress=False)
    assert metrics(tmp_path / "again") == metrics(reference_run)
    assert eval_results(tmp_path / "again") == eval_results(reference_run)


STALL = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from ugna.synthesis.paradigms import Regular
    from ugna.run.config import resolve_config
    from ugna.run.session import start_run

    class StallInEpoch2(Regular):
        def after_batch(self, ctx, epoch, step):
            if epoch == 2:  # one optimiser step of epoch 2 is done, nothing of it is saved
                Path(sys.argv[3]).write_text("in epoch 2")
                time.sleep(600)

    cfg = resolve_config("cricavpr", "tiny", overrides={"data": sys.argv[1], "paradigm": "regular",
                                                        "train": {"epochs": 3}})
    start_run(cfg, sys.argv[2], StallInEpoch2(), progress=False)
""")


def test_killed_run_resumes_to_the_uninterrupted_numbers(reference_run, tiny_world, tmp_path):
    run_dir, marker = tmp_path / "killed", tmp_path / "marker"
    run_until_marker_then_kill(STALL, [tiny_world, run_dir, marker], marker, REPO, timeout=120,
                               what="epoch 2")
    assert [r["epoch"] for r in metrics(run_dir)] == [0, 1]
    assert not (run_dir / "eval-test.json").exists()
    resume_run(run_dir, create_paradigm("regular"), progress=False)
    assert metrics(run_dir) == metrics(reference_run)
    assert eval_results(run_dir) == eval_results(reference_run)


def test_resume_of_a_finished_run_only_evaluates(reference_run, tmp_path):
    before = metrics(reference_run)
    resume_run(reference_run, Regular(), progress=False)
    assert metrics(reference_run) == before


def test_cli_train_then_eval(tiny_world, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["train", "--paradigm", "regular", "--backbone", "mixvpr", "--size", "tiny",
                 "--data", str(tiny_world), "--out", str(out), "--epochs", "1", "--seed", "3",
                 "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "R@1" in printed and "aligned" in printed and "<=6m,<=45deg" in printed
    assert load_run_config(out).seed == 3
    assert main(["eval", str(out), "--split", "val", "--quiet"]) == 0
    assert (out / "eval-val.json").is_file() and (out / "recall-val.png").is_file()
    assert "val split" in capsys.readouterr().out
    assert main(["train", "--backbone", "mixvpr", "--data", str(tiny_world), "--out", str(out),
                 "--quiet"]) == 2  # not empty
    assert "--resume" in capsys.readouterr().err
    assert main(["train", "--resume", str(out), "--epochs", "4"]) == 2
    assert "drop --epochs" in capsys.readouterr().err


def test_trains_on_an_imported_store(tmp_path, capsys):
    fox = REPO.parent / "shared" / "data" / "fox"
    if not fox.is_dir():
        pytest.skip(f"shared capture {fox} is not available")
    data = tmp_path / "fox"
    assert main(["data", "import", "nerfstudio", str(fox), str(data), "--split", "val=every:3:1",
                 "--split", "test=every:3:2"]) == 0
    out = tmp_path / "run"
    assert main(["train", "--paradigm", "regular", "--backbone", "eigenplaces", "--size", "tiny",
                 "--data", str(data), "--out", str(out), "--epochs", "1", "--quiet"]) == 0
    from ugna.data.store import FrameStore

    result = json.loads((out / "eval-test.json").read_text())
    with FrameStore.open(data) as store:  # every query of the test split is evaluated
        queries = store.frames(split="test", role="query", synthetic=False)
    assert set(result["groups"]) == {"all"} and result["groups"]["all"]["queries"] == len(queries)


def test_presets_resolve_in_order(tiny_world):
    tiny = resolve_config("mixvpr", "tiny")
    assert tiny.model.trunk.arch == "small" and tiny.train.epochs == 2
    quick = resolve_config("mixvpr", "default", "quick", {"train": {"epochs": 5}})
    assert quick.train.queries_per_epoch > 0 and quick.train.epochs == 5  # options win
    assert resolve_config("eigenplaces").model.trunk.stage == "layer4"
    assert resolve_config("cricavpr", "paper").model.cricavpr.d_model == 768
    with pytest.raises(UgnaError, match="unknown mixvpr preset 'huge'; known: default, paper, tiny"):
        resolve_config("mixvpr", "huge")
    with pytest.raises(UgnaError, match="unknown runs preset"):
        resolve_config("mixvpr", "default", "slow")
    with pytest.raises(UgnaError, match="unknown TrainConfig key 'epoch'"):
        resolve_config("mixvpr", overrides={"train": {"epoch": 3}})
    with pytest.raises(UgnaError, match="unknown paradigm 'magic'; known: regular"):
        create_paradigm("magic")


def test_time_limit_stops_after_the_epoch_that_passes_it(tiny_world, tmp_path):
    cfg = resolve_config("mixvpr", "tiny", overrides={
        "data": str(tiny_world), "paradigm": "regular",
        "train": {"epochs": 5, "time_limit_min": 1e-6}})
    result = start_run(cfg, tmp_path / "limited", Regular(), progress=False)
    assert [r["epoch"] for r in metrics(tmp_path / "limited")] == [0]
    assert result["stop_reason"] == "time_limit"


def test_an_epoch_without_violating_triplets_trains_nothing(tiny_world, tmp_path):
    cfg = resolve_config("eigenplaces", "tiny", overrides={
        "data": str(tiny_world), "paradigm": "regular",
        "train": {"epochs": 2, "margin": -10.0, "patience": 1}})
    result = start_run(cfg, tmp_path / "solved", Regular(), progress=False)
    rows = metrics(tmp_path / "solved")
    assert [r["triplets"] for r in rows[1:]] == [0] and result["stop_reason"] == "early_stop"
    assert rows[1]["val_recall@1"] == rows[0]["val_recall@1"]  # no step, same weights


def test_early_stopping_counts_epochs_without_gain():
    early = EarlyStopping(patience=2)
    assert early.update(10.0, 0) and not early.update(10.0, 1) and not early.stop
    assert early.update(12.0, 2) and not early.update(11.0, 3) and not early.update(12.0, 4)
    assert early.stop and (early.best, early.best_epoch) == (12.0, 2)


def test_importing_the_vpr_config_loads_no_torch():
    code = "import sys, ugna.vpr, ugna.vpr.config, ugna.cli; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.stdout.strip() == "False", out.stderr


def test_weight_average_is_what_is_evaluated_and_training_goes_on_from_the_trained_weights(
        tiny_world, tmp_path):
    """`train.average`: the best checkpoint holds the epoch-end moving average (known answer:
    a 2-epoch run with decay d averages w0, w1, w2 as d^2 w0 + d(1-d) w1 + (1-d) w2, integer
    buffers the latest), while last.pt's model holds the trained weights, not the average."""
    import torch

    from ugna.run.loop import update_average
    from ugna.vpr.checkpoint import checkpoint_path, load_checkpoint

    w = [{"a": torch.tensor([float(i)]), "n": torch.tensor(i)} for i in (1, 2, 4)]
    avg = None
    for x in w:
        avg = update_average(avg, x, 0.5)
    assert avg["a"].item() == pytest.approx(0.25 * 1 + 0.25 * 2 + 0.5 * 4) and avg["n"].item() == 4

    cfg = resolve_config("mixvpr", "tiny", overrides={
        "data": str(tiny_world), "paradigm": "regular",
        "train": {"epochs": 2, "average": 0.5, "patience": 5}})
    out = tmp_path / "avg"
    start_run(cfg, out, Regular(), progress=False)
    last = load_checkpoint(checkpoint_path(out, "last"))
    best = load_checkpoint(checkpoint_path(out, "best"))
    key = next(k for k, v in last["model"].items() if v.is_floating_point() and v.numel() > 8)
    trained, average = last["model"][key], last["average"][key]
    assert not torch.allclose(trained, average)  # the model trains on, unaveraged
    if best["epoch"] == 2:
        assert torch.equal(best["model"][key], average)
    plain = tmp_path / "plain"
    start_run(resolve_config("mixvpr", "tiny", overrides={
        "data": str(tiny_world), "paradigm": "regular", "train": {"epochs": 2, "patience": 5}}),
        plain, Regular(), progress=False)
    # the trained weights do not depend on averaging (it only changes what is evaluated)
    assert torch.equal(load_checkpoint(checkpoint_path(plain, "last"))["model"][key], trained)


def test_a_dataset_without_val_and_test_is_refused_before_any_fit(tmp_path, monkeypatch, capsys):
    """An import whose rules put every frame in train: `ugna train` says so in one line,
    naming the dataset, what is missing and the import option that fixes it, before the
    renderer is fitted (its cache stays empty) or the run directory is made."""
    fox = REPO.parent / "shared" / "data" / "fox"
    if not fox.is_dir():
        pytest.skip(f"shared capture {fox} is not available")
    data = tmp_path / "fox"
    assert main(["data", "import", "nerfstudio", str(fox), str(data),
                 "--split", "train=glob:*"]) == 0
    monkeypatch.setenv("UGNA_CACHE", str(tmp_path / "cache"))
    capsys.readouterr()
    code = main(["train", "--data", str(data), "--renderer", "points", "--preset", "quick",
                 "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert str(data) in err and "split 'val' has 0 database and 0 query frames" in err
    assert "without --split rules" in err and "--split val=every:6:1" in err
    assert not (tmp_path / "cache").exists() and not (tmp_path / "run").exists()


def test_your_own_capture_trains_with_no_rules_given(tmp_path, monkeypatch, capsys):
    """README "Your own capture": a nerfstudio import with no rules gets the default VPR
    layout (val and test blocks carved from the trajectory) and `ugna train` runs the
    uncertainty-guided loop on it with the points renderer to a Recall table, in capture units."""
    fox = REPO.parent / "shared" / "data" / "fox"
    if not fox.is_dir():
        pytest.skip(f"shared capture {fox} is not available")
    data, out = tmp_path / "fox", tmp_path / "run"
    monkeypatch.setenv("UGNA_CACHE", str(tmp_path / "cache"))
    assert main(["data", "import", "nerfstudio", str(fox), str(data)]) == 0
    printed = capsys.readouterr().out
    assert "val 10 frames, test 10 frames carved from the 67 training frames" in printed
    assert main(["train", "--data", str(data), "--renderer", "points", "--preset", "quick",
                 "--epochs", "2", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "R@1" in printed and "units,any" in printed  # capture units, not metres
    result = json.loads((out / "eval-test.json").read_text())
    assert result["groups"]["all"]["queries"] == 5 and result["thresholds"]["units"] == "capture units"
    assert json.loads((out / "metrics.jsonl").read_text().splitlines()[1])["views_added"] > 0
