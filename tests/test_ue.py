"""The UE network (paper section III-A/B): pooling over references, the warp, references,
the logistic-normal NLL, scoring, and training with save / load / cache / exact resume."""
import math

import numpy as np
import pytest
import torch

from ugna.cameras import Camera, intrinsics_matrix, look_at
from ugna.data.frame import Frame, Provenance
from ugna.data.store import FrameStore
from ugna.errors import UgnaError
from ugna.ue import UEConfig, resolve_ue_config
from ugna.ue import train as ue_train
from ugna.ue.geometry import (feature_intrinsics, pose_feature_dim, pose_features,
                              positional_encoding, relative_pose, warp_features, warp_grid)
from ugna.ue.loss import logistic_normal_nll, logit, to_unit_interval, uncertainty_scalar
from ugna.ue.network import UENetwork, pool_references
from ugna.ue.references import ReferenceBank, nearest_references, pose_distance
from ugna.run.config import resolve_config
from ugna.vpr.data import ImageCache
from ugna.vpr.model import build_model


def translation(x=0.0, y=0.0, z=0.0) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def random_pose(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = q, rng.normal(scale=5.0, size=3)
    return pose


def camera(c2w=None, f=4.0, w=8, h=6) -> Camera:
    """A pinhole camera with a centred principal point (pixel-centre convention)."""
    return Camera(np.eye(4) if c2w is None else c2w,
                  intrinsics_matrix(f, f, (w - 1) / 2, (h - 1) / 2), w, h)


def t64(a) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a), dtype=torch.float64)


# -- pooling over references (eqs. 2-3) ------------------------------------------------------

def test_pooling_is_weighted_mean_and_unbiased_variance_over_references():
    f = torch.tensor([[[1.0, 2.0], [3.0, 4.0], [5.0, 0.0], [100.0, 100.0]]])  # [1, N=4, d=2]
    w = torch.tensor([[[1.0, 0.5], [1.0, 0.5], [0.5, 1.0], [1.0, 1.0]]])
    mask = torch.tensor([[True, True, True, False]])  # the 4th reference does not exist
    mean, var = pool_references(f, w, mask)
    g = np.array([[1.0, 1.0], [3.0, 2.0], [2.5, 0.0]])  # f * w of the 3 valid references
    np.testing.assert_allclose(mean.numpy(), [g.mean(axis=0)], rtol=1e-6)
    np.testing.assert_allclose(var.numpy(), [g.var(axis=0, ddof=1)], rtol=1e-6)
    _, var1 = pool_references(f, w, torch.tensor([[True, False, False, False]]))
    assert torch.equal(var1, torch.zeros(1, 2))  # one reference: no spread


def test_pooling_keeps_candidates_apart():
    torch.manual_seed(0)
    f, w = torch.rand(3, 5, 7), torch.rand(3, 5, 7)
    mask = torch.ones(3, 5, dtype=torch.bool)
    mean, var = pool_references(f, w, mask)
    perm = torch.tensor([2, 0, 1])
    mean_p, var_p = pool_references(f[perm], w[perm], mask[perm])
    assert torch.allclose(mean_p, mean[perm]) and torch.allclose(var_p, var[perm])
    f2 = f.clone()
    f2[1] += 10.0  # change candidate 1's references only
    mean2, var2 = pool_references(f2, w, mask)
    assert torch.equal(mean2[[0, 2]], mean[[0, 2]]) and torch.equal(var2[[0, 2]], var[[0, 2]])
    # each candidate's own references, not one reference across candidates (the released code)
    assert torch.allclose(var[0], (f[0] * w[0]).var(dim=0))


def test_network_keeps_candidates_apart():
    torch.manual_seed(0)
    vpr = build_model(resolve_config("mixvpr", "tiny").model)
    net = UENetwork(resolve_ue_config("quick"), vpr.backbone, vpr.feature_hw, 64).eval()
    c, (h, w) = vpr.feature_channels, vpr.feature_hw
    warped = torch.rand(4, 5, c + 1, h, w)
    warped[:, :, -1] = 1.0
    pose = torch.rand(4, 5, pose_feature_dim(6))
    mask = torch.ones(4, 5, dtype=torch.bool)
    mu, logvar = net(warped, pose, mask)
    perm = torch.tensor([3, 1, 0, 2])
    mu_p, logvar_p = net(warped[perm], pose[perm], mask[perm])
    assert torch.allclose(mu_p, mu[perm], atol=1e-6) and torch.allclose(logvar_p, logvar[perm], atol=1e-6)


def test_output_starts_at_the_unconditional_fit_in_label_units():
    torch.manual_seed(0)
    vpr = build_model(resolve_config("mixvpr", "tiny").model)
    net = UENetwork(resolve_ue_config("quick"), vpr.backbone, vpr.feature_hw, 64).eval()
    labels = 0.3 + 0.05 * torch.randn(40, 64)  # logits with a spread of ~0.05, as real ones
    net.init_output(labels)
    with torch.no_grad():
        net.mlp_out.head.weight.zero_()  # z = 0: the unconditional fit, whatever the input
    c, (h, w) = vpr.feature_channels, vpr.feature_hw
    warped = torch.rand(3, 5, c + 1, h, w)
    warped[:, :, -1] = 1.0
    mu, logvar = net(warped, torch.rand(3, 5, pose_feature_dim(6)), torch.ones(3, 5, dtype=torch.bool))
    assert torch.allclose(mu, labels.mean(0).expand(3, -1), atol=1e-6)
    assert torch.allclose(logvar.exp(), labels.var(0).expand(3, -1), rtol=1e-4)
    # the same network predicts the same thing after a save / load: the standardisation is saved
    again = UENetwork(resolve_ue_config("quick"), vpr.backbone, vpr.feature_hw, 64).eval()
    again.load_state_dict(net.state_dict())
    assert torch.equal(again.label_mean, net.label_mean) and torch.equal(again.label_logstd, net.label_logstd)


# -- relative pose and warp ------------------------------------------------------------------

def test_relative_pose_composes_on_random_poses():
    rng = np.random.default_rng(0)
    ref, cand = np.stack([random_pose(rng) for _ in range(8)]), np.stack([random_pose(rng) for _ in range(8)])
    t_rel = relative_pose(t64(ref), t64(cand)).numpy()
    np.testing.assert_allclose(ref @ t_rel, cand, atol=1e-10)
    # a candidate point in reference coordinates: T_rel maps candidate -> reference camera
    x_cand = np.array([0.3, -0.2, 2.0, 1.0])
    np.testing.assert_allclose(t_rel[0] @ x_cand, np.linalg.inv(ref[0]) @ cand[0] @ x_cand)


def test_identity_pose_maps_every_cell_to_itself():
    cam = camera()
    k = t64(feature_intrinsics([cam], (6, 8)))
    grid, valid = warp_grid(t64(np.eye(4))[None], k, k, depth=3.0, hw=(6, 8))
    assert valid.all()
    maps = torch.rand(1, 5, 6, 8)
    out = warp_features(maps, grid, valid)
    assert torch.allclose(out[:, :5], maps, atol=1e-6) and torch.equal(out[:, 5], torch.ones(1, 6, 8))


def test_sideways_reference_shifts_cells_by_f_t_over_d():
    """Candidate at the origin, reference t to its right, both facing a plane at depth d: the
    candidate's cell u sees what the reference sees at u - f t / d (f in feature cells)."""
    image = camera(f=32.0, w=64, h=48)  # stride 8 -> 8 x 6 cells, f = 4 cells
    t, d = 1.0, 2.0
    ref = image.with_pose(translation(x=t))
    k = t64(feature_intrinsics([image, ref], (6, 8)))
    t_rel = relative_pose(t64(ref.c2w)[None], t64(image.c2w)[None])
    grid, valid = warp_grid(t_rel, k[:1], k[1:], depth=d, hw=(6, 8))
    shift = 4.0 * t / d  # = 32 px * t / d in the image = 2 cells
    u = torch.arange(8.0)
    np.testing.assert_allclose(grid[0, :, :, 0][valid[0]].numpy().reshape(6, -1),
                               ((2 * (u[2:] - shift) + 1) / 8 - 1).expand(6, 6).numpy(), atol=1e-6)
    assert valid[0, :, :2].logical_not().all() and valid[0, :, 2:].all()  # left cells out of view
    maps = torch.rand(1, 3, 6, 8)
    out = warp_features(maps, grid, valid)
    assert torch.allclose(out[0, :3, :, 2:], maps[0, :, :, :6], atol=1e-6)
    assert torch.equal(out[0, :, :, :2], torch.zeros(4, 6, 2))


def test_samples_behind_the_reference_camera_are_masked():
    cam = camera()
    behind = cam.with_pose(look_at([0.0, 0.0, 0.0], [0.0, 0.0, -5.0], up=(0.0, -1.0, 0.0)))
    k = t64(feature_intrinsics([cam], (6, 8)))
    t_rel = relative_pose(t64(behind.c2w)[None], t64(cam.c2w)[None])
    _, valid = warp_grid(t_rel, k, k, depth=3.0, hw=(6, 8))
    assert not valid.any()


def test_pose_features_encode_scaled_translation_and_6d_rotation():
    t_rel = t64(translation(x=3.0, z=-6.0))[None]
    p = pose_features(t_rel, scene_scale=6.0, n_freq=6)
    assert p.shape == (1, pose_feature_dim(6)) == (1, 45)
    np.testing.assert_allclose(p[0, :3].numpy(), [0.5, 0.0, -1.0])
    np.testing.assert_allclose(p[0, -6:].numpy(), [1, 0, 0, 0, 1, 0])  # identity: columns 1, 2
    enc = positional_encoding(t64([[0.25]]), 2)
    np.testing.assert_allclose(enc.numpy(), [[0.25, math.sin(math.pi / 4), math.sin(math.pi / 2),
                                              math.cos(math.pi / 4), math.cos(math.pi / 2)]], atol=1e-12)


# -- references ------------------------------------------------------------------------------

def test_references_are_the_n_nearest_sorted_and_never_the_target():
    rng = np.random.default_rng(1)
    centres = rng.uniform(-20, 20, size=(30, 3))
    forwards = np.tile([0.0, 0.0, 1.0], (30, 1))
    scenes = ["a"] * 20 + ["b"] * 10
    c2w = np.tile(np.eye(4), (30, 1, 1))
    c2w[:, :3, 3] = centres
    bank = ReferenceBank([str(i) for i in range(30)], scenes, c2w, np.tile(np.eye(3), (30, 1, 1)))
    targets = np.arange(30)
    idx, mask = bank.select(centres, forwards, scenes, 5, 0.0, 6.0, exclude=targets)
    assert mask.all()
    for i in targets:
        same = [j for j in range(30) if scenes[j] == scenes[i] and j != i]
        dist = np.linalg.norm(centres[same] - centres[i], axis=1)
        assert idx[i].tolist() == [same[j] for j in np.argsort(dist)[:5]]  # nearest first
    skipped, _ = bank.select(centres, forwards, scenes, 5, 0.0, 6.0, exclude=targets,
                             skip=np.full(30, 3))
    assert (skipped[:, :2] == idx[:, 3:]).all() and not (skipped == targets[:, None]).any()


def test_short_rankings_are_padded_and_rotation_breaks_ties():
    dist = np.array([[0.0, 1.0, 2.0]])
    idx, mask = nearest_references(dist, 5, exclude=np.array([0]))
    assert idx[0, :2].tolist() == [1, 2] and mask[0].tolist() == [True, True, False, False, False]
    same_place = pose_distance(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), np.zeros((2, 3)),
                               np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]), 0.25, 6.0)
    np.testing.assert_allclose(same_place, [[1.5, 0.0]])  # reversed view: 0.25 x 6 m further


# -- loss and uncertainty scalar ----------------------------------------------------------------

def test_descriptor_maps_bijectively_into_the_unit_interval():
    y = to_unit_interval(torch.tensor([-1.0, -0.5, 0.0, 0.5, 1.0]), eps=1e-4)
    np.testing.assert_allclose(y.numpy(), [1e-4, 0.25, 0.5, 0.75, 1 - 1e-4], rtol=1e-6)


def test_nll_equals_the_hand_computed_value():
    y = torch.tensor([[0.25, 0.5]], dtype=torch.float64)
    mu = torch.tensor([[0.0, 1.0]], dtype=torch.float64)
    logvar = torch.tensor([[0.0, math.log(4.0)]], dtype=torch.float64)
    # dim 1: 0 + log(3/16) + log(1/3)^2 / 2; dim 2: 0.5 log 4 + log(1/4) + 1 / 8
    expected = ((math.log(3 / 16) + math.log(1 / 3) ** 2 / 2)
                + (0.5 * math.log(4) + math.log(0.25) + 1 / 8)) / 2
    assert logistic_normal_nll(y, mu, logvar).item() == pytest.approx(expected, rel=1e-12)


def test_uncertainty_grows_with_variance_and_mc_matches_delta_method():
    mu = torch.zeros(3, 64, dtype=torch.float64)
    var = torch.tensor([1e-4, 1e-3, 1e-2], dtype=torch.float64)[:, None].expand(3, 64)
    delta = uncertainty_scalar(mu, var, "delta")
    assert delta[0] < delta[1] < delta[2]
    mc = uncertainty_scalar(mu, var, "mc", 4000, torch.Generator().manual_seed(0))
    np.testing.assert_allclose(mc.numpy(), delta.numpy(), rtol=0.05)


def test_config_presets_and_validation():
    assert resolve_ue_config("quick").epochs < UEConfig().epochs
    assert UEConfig().references == 5 and UEConfig().pe_frequencies == 6
    with pytest.raises(UgnaError, match="references must be >= 2"):
        resolve_ue_config(overrides={"references": 1})
    with pytest.raises(UgnaError, match="unknown ue preset"):
        resolve_ue_config("nope")


# -- training on the tiny world ------------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny(tiny_world):
    """(vpr, store, training frames, image cache) on the tiny world, tiny MixVPR."""
    torch.manual_seed(0)
    vpr = build_model(resolve_config("mixvpr", "tiny").model)
    store = FrameStore.open(tiny_world)
    frames = store.frames(split="train", synthetic=False)
    yield vpr, store, frames, ImageCache(store, tuple(vpr.cfg.image_size))
    store.close()


EPOCHS_TO_LEARN = 40


def quick_config(**overrides) -> UEConfig:
    return resolve_ue_config("quick", {"epochs": 4, **overrides})


@pytest.fixture(scope="module")
def trained(tiny, tmp_path_factory):
    vpr, store, frames, images = tiny
    out = tmp_path_factory.mktemp("ue") / "run"
    before = {k: v.clone() for k, v in vpr.state_dict().items()}
    vpr.train()
    model = ue_train.train_ue(vpr, store, frames, quick_config(), out, images, progress=False)
    assert vpr.training and all(torch.equal(before[k], v) for k, v in vpr.state_dict().items())
    return model, out


def probe_cameras(frames: list[Frame]) -> tuple[list[Camera], str]:
    scene = frames[0].scene
    return [f.camera for f in frames if f.scene == scene], scene


def test_training_writes_files_and_the_loss_decreases(trained):
    model, out = trained
    assert {p.name for p in out.iterdir()} == {"ue.pt", "ue.json"}  # checkpoint removed
    history = model.stats["loss_history"]
    assert len(history) == 4 and history[-1] < history[0]
    assert model.stats["plane_depth_source"].startswith("fallback") and model.plane_depth == 15.0


def test_trained_network_predicts_targets_better_than_their_mean(tiny, tmp_path):
    """The UE learns what the references add: on its training frames (references: the other
    frames) its mu explains part of the labels' variance that the per-dimension mean cannot."""
    vpr, store, frames, images = tiny
    model = ue_train.train_ue(vpr, store, frames, quick_config(epochs=EPOCHS_TO_LEARN), tmp_path,
                              images, progress=False)
    y = to_unit_interval(ue_train.vpr_labels(vpr, frames, images, 8), model.cfg.eps)
    logits = logit(y).double().numpy()
    mu = np.concatenate([model.predict([f.camera], f.scene)[0] for f in frames])
    r2 = 1.0 - ((mu - logits) ** 2).mean() / logits.var(axis=0).mean()
    assert r2 > 0.1  # measured 0.25; the untrained network is at 0


def test_train_save_load_gives_identical_scores(trained, tiny):
    model, out = trained
    vpr, _, frames, _ = tiny
    cams, scene = probe_cameras(frames)
    loaded = ue_train.load_ue(out, vpr)
    assert np.array_equal(loaded.score(cams, scene), model.score(cams, scene))
    mu, var = loaded.predict(cams, scene)
    assert mu.shape == var.shape == (len(cams), 64) and (var > 0).all()
    assert loaded.score(cams, scene).dtype == np.float64


def test_a_finished_ue_is_loaded_not_retrained(trained, tiny, monkeypatch):
    model, out = trained
    vpr, store, frames, images = tiny
    monkeypatch.setattr(ue_train, "fit", lambda *a, **k: pytest.fail("retrained"))
    again = ue_train.train_ue(vpr, store, frames, quick_config(), out, images, progress=False)
    cams, scene = probe_cameras(frames)
    assert again.signature == model.signature
    assert np.array_equal(again.score(cams, scene), model.score(cams, scene))


def test_a_killed_training_resumes_to_the_same_scores(trained, tiny, tmp_path, monkeypatch):
    model, _ = trained
    vpr, store, frames, images = tiny
    save = ue_train.save_training_checkpoint
    calls = []

    def save_then_die(path, state):
        save(path, state)
        calls.append(state["epoch"])
        if len(calls) == 2:
            raise KeyboardInterrupt("killed after epoch 2")

    monkeypatch.setattr(ue_train, "save_training_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        ue_train.train_ue(vpr, store, frames, quick_config(), tmp_path, images, progress=False)
    assert (tmp_path / "ue-last.pt").is_file() and not (tmp_path / "ue.json").exists()
    resumed = ue_train.train_ue(vpr, store, frames, quick_config(), tmp_path, images, progress=False)
    assert calls == [1, 2, 3, 4]  # epochs 3 and 4 only after the restart
    cams, scene = probe_cameras(frames)
    assert resumed.stats["loss_history"] == model.stats["loss_history"]
    assert np.array_equal(resumed.score(cams, scene), model.score(cams, scene))


def test_a_candidate_no_reference_sees_is_ranked_first(trained, tiny):
    """Training looks one way down each street: a reversed view at a training place shares
    nothing with its references and must come out as the most uncertain candidate."""
    model, _ = trained
    _, _, frames, _ = tiny
    cams, scene = probe_cameras(frames)
    c = cams[3]
    reversed_view = c.with_pose(c.c2w @ np.diag([-1.0, 1.0, -1.0, 1.0]))
    candidates = cams[:3] + [reversed_view] + cams[4:]
    scores = model.score(candidates, scene)
    assert int(np.argmax(scores)) == 3 and scores[3] > 1.5 * np.median(scores)


def test_bad_input_is_refused_with_a_clear_message(trained, tiny, tmp_path):
    model, _ = trained
    vpr, store, frames, images = tiny
    lonely = [f for f in frames if f.scene == frames[0].scene] + \
        [next(f for f in frames if f.scene != frames[0].scene)]
    with pytest.raises(UgnaError, match="at least 2 real training frames per scene"):
        ue_train.train_ue(vpr, store, lonely, quick_config(), tmp_path, images, progress=False)
    fake = frames[0].replace(name="x", synthetic=True, provenance=Provenance("oracle"))
    with pytest.raises(UgnaError, match="real frames only"):
        ue_train.train_ue(vpr, store, frames + [fake], quick_config(), tmp_path, images,
                          progress=False)
    with pytest.raises(UgnaError, match="no reference frames in scene 'nowhere'"):
        model.score([frames[0].camera], "nowhere")
    with pytest.raises(UgnaError, match="no trained UE network"):
        ue_train.load_ue(tmp_path, vpr)


def test_importing_ugna_ue_loads_no_torch():
    import subprocess
    import sys

    code = "import sys, ugna.ue; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


UE_RANK_CANDIDATES = 120
"""Candidates (as the ugna paradigm draws them, around 12 training frames) of the ranking test."""
UE_RANK_RHO = 0.25
"""Least Spearman correlation of the trained UE's uncertainty with the error of its predicted
descriptor against the rendered view's: measured 0.46 (AMD EPYC, AVX2, 2026-12-22), and -0.04
with the same uncertainties shuffled over the candidates."""


def ue_ranking(trained, tiny, shuffle: bool = False) -> float:
    """Spearman correlation, over UE_RANK_CANDIDATES candidates around training frames, of the
    trained UE's uncertainty (randomly permuted when `shuffle`) with the squared error of its mu
    against the logits of the VPR descriptor of the world's true render at the candidate."""
    from scipy.stats import spearmanr

    from ugna.data.positives import Thresholds
    from ugna.data.synth import load_world
    from ugna.synthesis.candidates import sample_candidates
    from ugna.synthesis.config import CandidateConfig
    from ugna.vpr.data import resize_image, to_tensor

    model, _ = trained
    vpr, store, frames, _ = tiny
    rng = np.random.default_rng(0)
    size = tuple(vpr.cfg.image_size)
    pos = Thresholds.from_meta(store.meta).pos_dist
    unc, err = [], []
    vpr.eval()
    with load_world(store.root) as world:
        for i in np.linspace(0, len(frames) - 1, 12).round().astype(int):
            f = frames[int(i)]
            centres = np.stack([g.camera.center for g in frames if g.scene == f.scene])
            poses = sample_candidates(f.camera.c2w, UE_RANK_CANDIDATES // 12, CandidateConfig(),
                                      pos, centres, rng)
            cams = [f.camera.with_pose(p).scaled(size[1], size[0]) for p in poses]
            mu, _ = model.predict(cams, f.scene)
            unc.append(model.score(cams, f.scene))
            rgb = world.render(cams, session=f.session)[0]
            with torch.inference_mode():
                d = vpr(torch.stack([to_tensor(resize_image(im, size)) for im in rgb]))
            y = logit(to_unit_interval(d.float(), model.cfg.eps)).double().numpy()
            err.append(((mu - y) ** 2).mean(1))
    unc, err = np.concatenate(unc), np.concatenate(err)
    if shuffle:
        unc = np.random.default_rng(1).permutation(unc)
    return float(spearmanr(unc, err)[0])


def test_uncertainty_ranks_candidates_by_the_error_of_their_predicted_descriptor(trained, tiny):
    """What the selection relies on: over candidates drawn as training draws them, the more
    uncertain the UE is of a candidate, the further its predicted descriptor is from the VPR
    descriptor of the true view there (the world's render); the same uncertainties shuffled
    over the candidates fail the same bound."""
    rho = ue_ranking(trained, tiny)
    shuffled = ue_ranking(trained, tiny, shuffle=True)
    print(f"Spearman(uncertainty, descriptor error) {rho:.3f}; shuffled {shuffled:.3f}")
    assert rho >= UE_RANK_RHO > shuffled, (rho, shuffled)
