"""`--device` as a user meets it: one resolver with one-line errors, the device saved in a run's
config, and VPR training, evaluation and the UE network running where they are told (the CPU
here). The CUDA paths themselves run in ``tools/gpu_check.sh`` on a GPU machine."""
import numpy as np
import pytest
import torch
import yaml

from ugna.cli import main
from ugna.devices import amp_dtype, autocast, grad_scaler, resolve_device
from ugna.errors import UgnaError
from ugna.run.config import RunConfig, load_run_config, resolve_config

no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")


# -- the resolver --------------------------------------------------------------------------------

def test_auto_is_cuda_exactly_when_torch_sees_one():
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert RunConfig().train.device == "auto"


def test_cpu_is_the_cpu_however_it_is_spelt():
    for text in ("cpu", "CPU", " cpu "):
        assert resolve_device(text) == torch.device("cpu")


@pytest.mark.parametrize("text", ["gpu", "cuda:x", "cpu:0", "cuda:-1", "", "auto:1", "cuda:0:1"])
def test_a_malformed_device_is_one_error_naming_the_option(text):
    with pytest.raises(UgnaError) as err:
        resolve_device(text, "--device")
    msg = str(err.value)
    assert msg.startswith(f"--device {text!r} is not a device") and "cuda:N" in msg


@no_cuda
def test_cuda_on_a_machine_without_it_says_so():
    for text in ("cuda", "cuda:0"):
        with pytest.raises(UgnaError, match=rf"^--device {text}: this machine has no usable CUDA"):
            resolve_device(text)


def test_with_cuda_present_auto_and_cuda_resolve_to_it(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.delenv("CUBLAS_WORKSPACE_CONFIG", raising=False)
    assert resolve_device("auto") == torch.device("cuda")
    assert resolve_device("cuda") == torch.device("cuda")
    assert resolve_device("cpu") == torch.device("cpu")  # asked for explicitly: still the CPU
    import os

    assert os.environ["CUBLAS_WORKSPACE_CONFIG"] == ":4096:8"  # deterministic cuBLAS


def test_a_cuda_index_beyond_the_devices_is_refused(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.delenv("CUBLAS_WORKSPACE_CONFIG", raising=False)
    n = torch.cuda.device_count()
    with pytest.raises(UgnaError, match=rf"--device cuda:{n}: CUDA device index out of range; "
                                        rf"this machine has {n} CUDA device"):
        resolve_device(f"cuda:{n}")


def test_mixed_precision_changes_nothing_on_the_cpu():
    cpu = torch.device("cpu")
    assert amp_dtype(cpu) is None and not grad_scaler(cpu).is_enabled()
    with autocast(cpu):
        y = torch.ones(2, 3) @ torch.ones(3, 2)
        assert not torch.is_autocast_enabled("cpu")
    assert y.dtype == torch.float32


def test_a_config_with_a_malformed_device_is_refused():
    with pytest.raises(UgnaError, match=r"train\.device \(--device\) 'gpu' is not a device"):
        resolve_config("mixvpr", "tiny", overrides={"train": {"device": "gpu"}})


# -- the command line and what it leaves behind ----------------------------------------------------

def test_device_flag_is_saved_and_train_eval_and_ue_run_on_the_cpu(tiny_world, tmp_path, capsys):
    from ugna.vpr.checkpoint import checkpoint_path
    from ugna.vpr.model import build_model

    out = tmp_path / "run"
    assert main(["train", "--paradigm", "regular", "--backbone", "mixvpr", "--size", "tiny",
                 "--data", str(tiny_world), "--out", str(out), "--epochs", "1",
                 "--device", "cpu", "--quiet"]) == 0
    doc = yaml.safe_load((out / "config.yaml").read_text())
    assert doc["train"]["device"] == "cpu" and load_run_config(out).train.device == "cpu"
    assert main(["eval", str(out), "--split", "val", "--device", "cpu", "--quiet"]) == 0
    assert "val split" in capsys.readouterr().out

    cfg = load_run_config(out)
    for name in ("best", "last"):  # plain torch.load on the CPU, no code run
        ckpt = torch.load(checkpoint_path(out, name), weights_only=True, map_location="cpu")
        model = build_model(cfg.model, load_weights=False)
        model.load_state_dict(ckpt["model"])
        assert model.device.type == "cpu"

    ue_dir = tmp_path / "ue"
    assert main(["ue", "train", str(out), "--out", str(ue_dir), "--size", "quick", "--set",
                 "epochs=1", "--device", "cpu", "--quiet"]) == 0
    ue = torch.load(ue_dir / "ue.pt", weights_only=True, map_location="cpu")
    assert ue["bank"]["features"].device.type == "cpu" and ue["network"]


@no_cuda
def test_cuda_asked_for_without_cuda_fails_before_anything_is_made(tiny_world, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--backbone", "mixvpr", "--size", "tiny", "--data", str(tiny_world),
                 "--out", str(out), "--device", "cuda", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--device" in err and "no usable CUDA device" in err
    assert not out.exists()
    assert main(["train", "--backbone", "mixvpr", "--data", str(tiny_world), "--out", str(out),
                 "--device", "cuda:two", "--quiet"]) == 2
    assert "'cuda:two' is not a device" in capsys.readouterr().err


@no_cuda
def test_a_renderer_fit_on_cuda_without_it_is_refused_before_fitting(tiny_store, tmp_path):
    from ugna.render import fit_or_load

    with pytest.raises(UgnaError, match="no usable CUDA device"):
        fit_or_load("nerf-h", tiny_store, tmp_path / "fit", "tiny", device="cuda")
    assert not (tmp_path / "fit").exists()


def test_gsplat_needs_a_cuda_device():
    from ugna.render import create_renderer, renderer_config

    r = create_renderer("gaussians", renderer_config("gaussians", "tiny", {"backend": "gsplat"}))
    with pytest.raises(UgnaError, match="backend 'gsplat' needs a CUDA device"):
        r.to(torch.device("cpu"))


# -- the library on an explicit CPU device ---------------------------------------------------------

def test_vpr_and_ue_on_an_explicit_cpu_device(tiny_store, tmp_path):
    from ugna.ue import resolve_ue_config, train_ue
    from ugna.ue.train import load_ue
    from ugna.vpr.data import ImageCache
    from ugna.vpr.evaluate import evaluate_split
    from ugna.vpr.model import build_model

    cpu = resolve_device("cpu")
    torch.manual_seed(0)
    vpr = build_model(resolve_config("mixvpr", "tiny").model, device=cpu)
    images = ImageCache(tiny_store, tuple(vpr.cfg.image_size))
    result = evaluate_split(vpr, tiny_store, "val", 8, images)
    torch.manual_seed(0)  # the same network built without naming a device: the same numbers
    plain = build_model(resolve_config("mixvpr", "tiny").model)
    assert result["groups"] == evaluate_split(plain, tiny_store, "val", 8, images)["groups"]
    frames = tiny_store.frames(split="train", synthetic=False)
    ue = train_ue(vpr, tiny_store, frames, resolve_ue_config("quick", {"epochs": 1}),
                  tmp_path / "ue", images, progress=False)
    assert ue.device == cpu and ue.bank.features.device == cpu
    cams = [f.camera for f in frames if f.scene == frames[0].scene]
    scores = ue.score(cams, frames[0].scene)
    assert scores.dtype == np.float64 and np.isfinite(scores).all()
    assert np.array_equal(load_ue(tmp_path / "ue", vpr).score(cams, frames[0].scene), scores)
