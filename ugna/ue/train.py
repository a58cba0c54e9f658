"""Self-supervised training of the UE network (paper section III-B), checkpoints and loading.

Targets are the given real training frames; each target's references are its N nearest OTHER
real frames of the same scene (`ugna.ue.references`; a share ``far_references`` of samples skips
1..2N ranks down the ranking); labels are the frozen VPR network's descriptors of the target
images, computed once by a deep copy of the VPR network in eval mode (the VPR model passed in
is never modified). The loss is the logistic-normal NLL (`ugna.ue.loss`). Reference images get
colour jitter; Adam with ExponentialLR per epoch.

Files in ``out_dir``:

* ``ue-last.pt``: the training checkpoint, rewritten atomically after every epoch (network,
  optimiser, scheduler, the torch global and shuffle-generator RNG states, loss history); a
  killed training resumes from it to the same numbers. Removed when training finishes.
* ``ue.pt``: the finished network, its reference bank (poses, feature-size K, feature maps)
  and geometry constants; tensors and plain data only, read with ``weights_only=True``.
* ``ue.json``: plain JSON: config, signature, training stats. Written last.

Caching: the signature hashes the config, the VPR network's weights and config, the frames'
names / scenes / poses / intrinsics and the resolved plane depth and scene scale. A finished UE
in ``out_dir`` with the same signature is loaded instead of trained; a checkpoint with another
signature is ignored (and replaced).
"""
from __future__ import annotations

import copy
import hashlib
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from ugna.data.files import load_torch, read_json_object
from ugna.data.frame import Frame
from ugna.data.imageio import atomic_write_bytes
from ugna.data.locking import hold
from ugna.data.store import FrameStore
from ugna.devices import autocast, grad_scaler, optimiser_step
from ugna.errors import UgnaError
from ugna.presets import build_config, config_to_plain
from ugna.ue.config import UEConfig
from ugna.ue.geometry import pair_geometry
from ugna.ue.loss import logistic_normal_nll, logit, to_unit_interval
from ugna.ue.model import UncertaintyModel
from ugna.ue.network import UENetwork
from ugna.ue.references import ReferenceBank, plane_depth, scene_scale
from ugna.vpr.checkpoint import atomic_save
from ugna.vpr.data import IMAGENET_MEAN, IMAGENET_STD, FrameImages, ImageCache
from ugna.vpr.evaluate import embed
from ugna.vpr.model import VPRModel

FORMAT = "ugna-ue"
VERSION = 2  # 2: standardised output (label_mean, label_logstd buffers)
CHECKPOINT = "ue-last.pt"
WEIGHTS = "ue.pt"
INFO = "ue.json"
ENCODE_BATCH = 64


# -- inputs ----------------------------------------------------------------------------------

def check_training_frames(frames: list[Frame]) -> list[Frame]:
    """Real frames, unique names, at least 2 per scene (a target and a reference)."""
    if any(f.synthetic for f in frames):
        raise UgnaError(f"the UE network trains on real frames only; got "
                        f"{sum(f.synthetic for f in frames)} synthetic frames")
    names = [f.name for f in frames]
    if len(set(names)) != len(names):
        raise UgnaError("UE training frames have duplicate names")
    counts: dict[str, int] = {}
    for f in frames:
        counts[f.scene] = counts.get(f.scene, 0) + 1
    few = sorted(s for s, n in counts.items() if n < 2)
    if not frames or few:
        raise UgnaError(f"the UE network needs at least 2 real training frames per scene "
                        f"(a target and a reference); too few in: {', '.join(few) or 'all'}")
    return list(frames)


def frame_pixels(frames: list[Frame], images: ImageCache) -> Tensor:
    """uint8 [T, 3, H, W] of the frames at the VPR input size."""
    return torch.stack([torch.from_numpy(np.ascontiguousarray(images.get(f))).permute(2, 0, 1)
                        for f in frames])


def luminance(x: Tensor) -> Tensor:  # [B, 3, H, W] -> [B, 1, H, W]
    return (0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2])[:, None]


def normalise(pixels: Tensor, jitter: float = 0.0, generator: torch.Generator | None = None) -> Tensor:
    """uint8 [B, 3, H, W] -> float32, optionally colour-jittered (brightness, contrast,
    saturation, each by a factor uniform in [1 - jitter, 1 + jitter] per image), then
    standardised with the ImageNet mean / std as `ugna.vpr.data` does. On the device of
    `pixels`; the jitter is drawn on the CPU (`generator`), the same factors on every device."""
    x = pixels.float() / 255.0
    if jitter > 0:
        u = torch.rand((len(x), 3, 1, 1, 1), generator=generator).to(x.device)
        f = 1.0 + jitter * (2.0 * u - 1.0)
        x = x * f[:, 0]
        mean_grey = luminance(x).mean(dim=(2, 3), keepdim=True)  # [B, 1, 1, 1]
        x = (x - mean_grey) * f[:, 1] + mean_grey
        grey = luminance(x)
        x = ((x - grey) * f[:, 2] + grey).clamp(0.0, 1.0)
    mean = torch.tensor(IMAGENET_MEAN, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std


def vpr_labels(vpr: VPRModel, frames: list[Frame], images: ImageCache, batch: int) -> Tensor:
    """The frozen VPR descriptors of the frames: float32 [T, D] on the VPR network's device
    (a deep copy runs, in eval mode)."""
    frozen = copy.deepcopy(vpr)
    return torch.from_numpy(embed(frozen, FrameImages(frames, images), batch)).to(vpr.device)


def signature(cfg: UEConfig, vpr: VPRModel, frames: list[Frame], depth: float, scale: float) -> str:
    """sha256 of everything the trained UE depends on (module docstring)."""
    h = hashlib.sha256()
    h.update(json.dumps({"format": FORMAT, "version": VERSION, "config": config_to_plain(cfg),
                         "vpr": config_to_plain(vpr.cfg), "depth": depth, "scale": scale},
                        sort_keys=True).encode())
    for key, value in sorted(vpr.state_dict().items()):
        h.update(key.encode())
        h.update(value.detach().cpu().contiguous().numpy().tobytes())
    for f in frames:
        h.update(json.dumps([f.name, f.scene, f.camera.to_dict()]).encode())
    return h.hexdigest()


# -- one epoch -------------------------------------------------------------------------------

class TrainingData:
    """What every step reads: the bank of training frames, their pixels and their labels
    (both on the UE network's device)."""

    def __init__(self, bank: ReferenceBank, pixels: Tensor, labels: Tensor, depth: float,
                 scale: float):
        self.bank = bank
        self.pixels = pixels  # uint8 [T, 3, H, W]
        self.labels = labels  # float32 [T, D], in (0, 1)
        self.device = pixels.device
        self.depth = depth
        self.scale = scale


def sample_references(data: TrainingData, targets: np.ndarray, cfg: UEConfig,
                      generator: torch.Generator) -> tuple[np.ndarray, np.ndarray]:
    """References [b, N] and mask of training targets (never the target itself)."""
    far = torch.rand(len(targets), generator=generator).numpy() < cfg.far_references
    offset = torch.randint(1, 2 * cfg.references + 1, (len(targets),), generator=generator).numpy()
    bank = data.bank
    return bank.select(bank.centres[targets], bank.forwards[targets],
                       bank.scenes[targets].tolist(), cfg.references, cfg.rotation_weight,
                       data.scale, exclude=targets, skip=np.where(far, offset, 0))


def train_step(net: UENetwork, data: TrainingData, targets: np.ndarray, cfg: UEConfig,
               optimizer: torch.optim.Optimizer, generator: torch.Generator,
               scaler: torch.amp.GradScaler | None = None) -> float:
    """One optimiser step on a batch of targets; returns the loss. The geometry is float64 on
    the CPU; the network runs on its device (mixed precision on CUDA, the loss in float32;
    `scaler`: `ugna.devices.grad_scaler`, None = no loss scaling)."""
    refs, mask = sample_references(data, targets, cfg, generator)
    unique, inverse = np.unique(refs, return_inverse=True)
    dev = data.device
    bank = data.bank
    pose, grid, valid = (t.to(dev) for t in pair_geometry(
        torch.from_numpy(bank.c2w[targets]), torch.from_numpy(bank.k_feat[targets]),
        torch.from_numpy(bank.c2w[refs]), torch.from_numpy(bank.k_feat[refs]), data.depth,
        net.feature_hw, data.scale, cfg.pe_frequencies))
    with autocast(dev):
        maps = net.encode(normalise(data.pixels[torch.from_numpy(unique).to(dev)],
                                    cfg.colour_jitter, generator)).float()  # [U, C, h, w]
    maps = maps[torch.from_numpy(inverse.reshape(-1)).to(dev)].view(*refs.shape, *maps.shape[1:])
    warped = net.warp(maps, grid, valid)  # float32 sampling, outside autocast
    with autocast(dev):
        mu, logvar = net(warped, pose, torch.from_numpy(mask).to(dev))
    loss = logistic_normal_nll(data.labels[torch.from_numpy(targets).to(dev)], mu.float(),
                               logvar.float())
    optimizer.zero_grad(set_to_none=True)
    optimiser_step(loss, optimizer, scaler)
    return float(loss.detach())


def train_epoch(net: UENetwork, data: TrainingData, cfg: UEConfig, optimizer, generator,
                bar: tqdm, scaler: torch.amp.GradScaler | None = None) -> float:
    """One pass over the targets in a seeded random order; returns the mean loss."""
    net.train()
    order = torch.randperm(len(data.pixels), generator=generator).numpy()
    losses = []
    for start in range(0, len(order), cfg.batch_size):
        losses.append(train_step(net, data, order[start:start + cfg.batch_size], cfg, optimizer,
                                 generator, scaler))
        bar.update(1)
        bar.set_postfix(loss=f"{np.mean(losses):.4f}")
    return float(np.mean(losses))


@torch.no_grad()
def encode_bank(net: UENetwork, pixels: Tensor) -> Tensor:
    """Feature maps float32 [T, C, h, w] of every bank frame (eval mode, no jitter), on the
    device of `pixels`."""
    net.eval()
    with autocast(pixels.device):
        return torch.cat([net.encode(normalise(pixels[i:i + ENCODE_BATCH])).float()
                          for i in range(0, len(pixels), ENCODE_BATCH)])


# -- checkpoints -----------------------------------------------------------------------------

def save_training_checkpoint(path: Path, state: dict) -> None:
    """Atomically write the per-epoch training checkpoint."""
    atomic_save({"format": FORMAT + "-checkpoint", "version": VERSION, **state}, path)


def load_training_checkpoint(path: Path, sig: str) -> dict | None:
    """The checkpoint at `path` if it is readable and has signature `sig`, else None."""
    if not path.is_file():
        return None
    try:
        ckpt = load_torch(path, "UE training checkpoint")
    except UgnaError:  # a foreign or damaged file: train from scratch and overwrite it
        return None
    ok = isinstance(ckpt, dict) and ckpt.get("format") == FORMAT + "-checkpoint"
    return ckpt if ok and ckpt.get("version") == VERSION and ckpt.get("signature") == sig else None


def finished_signature(out_dir: Path) -> str | None:
    """The signature recorded in ``ue.json`` when ``ue.pt`` is there too."""
    info, weights = Path(out_dir) / INFO, Path(out_dir) / WEIGHTS
    if not (info.is_file() and weights.is_file()):
        return None
    try:
        return read_json_object(info, INFO).get("signature")
    except UgnaError:  # damaged: trained again and overwritten
        return None


def save_ue(model: UncertaintyModel, out_dir: Path) -> None:
    """``ue.pt`` then ``ue.json`` (both atomic; the JSON marks a finished UE)."""
    bank = model.bank
    (Path(out_dir) / INFO).unlink(missing_ok=True)  # a stale JSON must not vouch for new weights
    atomic_save({"format": FORMAT, "version": VERSION, "config": config_to_plain(model.cfg),
                 "signature": model.signature, "network": model.network.state_dict(),
                 "feature_hw": list(model.network.feature_hw),
                 "descriptor_dim": model.descriptor_dim, "plane_depth": model.plane_depth,
                 "scene_scale": model.scene_scale,
                 "bank": {"names": bank.names, "scenes": bank.scenes.tolist(),
                          "c2w": torch.from_numpy(bank.c2w), "k_feat": torch.from_numpy(bank.k_feat),
                          "features": bank.features}}, Path(out_dir) / WEIGHTS)
    doc = {"format": FORMAT, "version": VERSION, "config": config_to_plain(model.cfg),
           "signature": model.signature, "training": model.stats}
    atomic_write_bytes(Path(out_dir) / INFO, (json.dumps(doc, indent=2) + "\n").encode())


def load_ue(out_dir: str | Path, vpr: VPRModel) -> UncertaintyModel:
    """The finished UE in `out_dir`; `vpr` supplies the trunk architecture (its weights may have
    changed since: the UE keeps its own encoder), and must have the same feature-map shape."""
    path = Path(out_dir) / WEIGHTS
    if not path.is_file():
        raise UgnaError(f"{out_dir}: no trained UE network ({WEIGHTS}); train one with train_ue")
    doc = load_torch(path, "UE network")
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or doc.get("version") != VERSION:
        raise UgnaError(f"{path}: not a ugna UE network of version {VERSION}")
    info = Path(out_dir) / INFO
    stats = read_json_object(info, INFO).get("training", {}) if info.is_file() else {}
    try:
        return _ue_from_doc(doc, vpr, path, stats)
    except (KeyError, TypeError, ValueError, AttributeError, RuntimeError) as e:
        raise UgnaError(f"{path}: damaged UE network ({type(e).__name__} reading it); train it "
                        "again") from None


def _ue_from_doc(doc: dict, vpr: VPRModel, path: Path, stats: dict) -> UncertaintyModel:
    hw, d = tuple(doc["feature_hw"]), int(doc["descriptor_dim"])
    if hw != tuple(vpr.feature_hw) or d != vpr.descriptor_dim:
        raise UgnaError(f"{path}: trained for feature maps {hw} and {d}-d descriptors, the VPR "
                        f"network has {tuple(vpr.feature_hw)} and {vpr.descriptor_dim}-d")
    cfg = build_config(UEConfig, doc["config"], source=str(path))
    net = UENetwork(cfg, vpr.backbone, hw, d).to(vpr.device)
    net.load_state_dict(doc["network"])
    b = doc["bank"]
    bank = ReferenceBank(b["names"], b["scenes"], b["c2w"].numpy(), b["k_feat"].numpy(),
                         b["features"].to(vpr.device))
    return UncertaintyModel(cfg, net, bank, doc["plane_depth"], doc["scene_scale"],
                            doc["signature"], stats)


# -- the front door --------------------------------------------------------------------------

def train_ue(vpr: VPRModel, store: FrameStore, frames: list[Frame], cfg: UEConfig, out_dir: Path,
             images: ImageCache, progress: bool = True) -> UncertaintyModel:
    """Train (or resume, or load the cached) UE network for `vpr` on the real `frames`."""
    frames = check_training_frames(frames)
    if tuple(images.size) != tuple(vpr.cfg.image_size):
        raise UgnaError(f"the image cache holds {images.size} frames, the VPR network takes "
                        f"{tuple(vpr.cfg.image_size)}")
    out_dir = Path(out_dir)
    with hold(out_dir, "UE directory", create=True):  # one writer (`ugna ue train` beside a run)
        return _train_or_load(vpr, store, frames, cfg, out_dir, images, progress)


def _train_or_load(vpr: VPRModel, store: FrameStore, frames: list[Frame], cfg: UEConfig,
                   out_dir: Path, images: ImageCache, progress: bool) -> UncertaintyModel:
    scale = scene_scale(store, cfg.scene_scale)
    depth, depth_source = plane_depth(store, frames, cfg.plane_depth, cfg.depth_fallback, scale,
                                      cfg.seed)
    sig = signature(cfg, vpr, frames, depth, scale)
    if finished_signature(out_dir) == sig:
        return load_ue(out_dir, vpr)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    device = vpr.device  # the new layers are initialised on the CPU (same weights everywhere)
    net = UENetwork(cfg, vpr.backbone, vpr.feature_hw, vpr.descriptor_dim).to(device)
    labels = to_unit_interval(vpr_labels(vpr, frames, images, cfg.label_batch), cfg.eps)
    net.init_output(logit(labels))
    data = TrainingData(ReferenceBank.from_frames(frames, vpr.feature_hw),
                        frame_pixels(frames, images).to(device), labels, depth, scale)
    stats = fit(net, data, cfg, out_dir, sig, progress)
    data.bank.features = encode_bank(net, data.pixels)
    stats.update(frames=len(frames), scenes=data.bank.scene_names, plane_depth=depth,
                 plane_depth_source=depth_source, scene_scale=scale)
    model = UncertaintyModel(cfg, net, data.bank, depth, scale, sig, stats)
    save_ue(model, out_dir)
    (out_dir / CHECKPOINT).unlink(missing_ok=True)
    return model


def fit(net: UENetwork, data: TrainingData, cfg: UEConfig, out_dir: Path, sig: str,
        progress: bool) -> dict:
    """The epoch loop with a checkpoint after every epoch (resumed when one matches `sig`)."""
    params = [p for p in net.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(params, lr=cfg.lr)
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=cfg.lr_gamma)
    generator = torch.Generator().manual_seed(cfg.seed)
    scaler = grad_scaler(data.device)
    scaler = scaler if scaler.is_enabled() else None
    history, seconds, epoch = [], 0.0, 0
    ckpt = load_training_checkpoint(out_dir / CHECKPOINT, sig)
    if ckpt is not None:
        net.load_state_dict(ckpt["network"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        torch.set_rng_state(ckpt["rng"]["torch"])
        generator.set_state(ckpt["rng"]["generator"])
        if scaler is not None and ckpt.get("scaler"):
            scaler.load_state_dict(ckpt["scaler"])
        history, seconds, epoch = list(ckpt["history"]), float(ckpt["seconds"]), int(ckpt["epoch"])
    steps = -(-len(data.pixels) // cfg.batch_size)
    with tqdm(total=cfg.epochs * steps, initial=epoch * steps, desc="UE training",
              disable=not progress, leave=False) as bar:
        while epoch < cfg.epochs:
            t0 = time.perf_counter()
            history.append(train_epoch(net, data, cfg, optimizer, generator, bar, scaler))
            scheduler.step()
            epoch, seconds = epoch + 1, seconds + time.perf_counter() - t0
            save_training_checkpoint(out_dir / CHECKPOINT, {
                "signature": sig, "epoch": epoch, "network": net.state_dict(),
                "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
                "rng": {"torch": torch.get_rng_state(), "generator": generator.get_state()},
                "history": history, "seconds": seconds,
                **({"scaler": scaler.state_dict()} if scaler is not None else {})})
    return {"epochs": epoch, "final_loss": history[-1], "loss_history": history,
            "seconds": round(seconds, 3)}
