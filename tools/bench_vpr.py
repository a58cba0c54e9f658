#!/usr/bin/env python
"""Benchmark the VPR networks: training and inference milliseconds per image on this machine.

For each network (mixvpr, eigenplaces, cricavpr), network preset (tiny, default, paper) and
square input size (128, 224 px): a training step is forward + triplet margin loss + backward +
Adam step on a batch of random images (as `ugna.run.loop` does it, one image per row); an
inference step is a forward pass in eval mode under ``torch.inference_mode``. Reported: the
median over `--steps` timed steps after one warm-up step, divided by the batch size. On a CUDA
``--device`` the forward passes run under mixed precision as training does (`ugna.devices`),
the loss in float32, and each step is timed to the end of its device work.
``--memory-formats channels_last,contiguous`` times every row in each layout of the
convolution weights (`ugna.vpr.model.MEMORY_FORMAT` is the library's), side by side in one
process, with the train and inference ratios to the first layout.
Not a test: numbers depend on the machine and on what else runs on it (measure ratios in one
run). Example::

    .venv/bin/python tools/bench_vpr.py --threads 2
    .venv/bin/python tools/bench_vpr.py --networks mixvpr --presets default --sizes 128
    .venv/bin/python tools/bench_vpr.py --device cuda --batch 64
    .venv/bin/python tools/bench_vpr.py --networks mixvpr --presets default --sizes 128 \
        --batch 96 --memory-formats contiguous,channels_last
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads OpenMP (see ugna/cli.py)

import argparse  # noqa: E402
from dataclasses import replace  # noqa: E402

import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from ugna.devices import (add_device_argument, autocast, grad_scaler, median_seconds,  # noqa: E402
                          resolve_device)
from ugna.vpr.aggregators import AGGREGATORS  # noqa: E402
from ugna.run.config import resolve_config  # noqa: E402
from ugna.vpr.model import build_model  # noqa: E402


def train_ms(model, images: torch.Tensor, steps: int) -> float:
    """Training milliseconds per image (triplets over the batch: i, i+1, i+2 cyclically)."""
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    n, device = len(images), images.device
    a = torch.arange(n, device=device)
    scaler = grad_scaler(device)

    def step():
        model.train()
        with autocast(device):
            desc = model(images).float()
        loss = F.triplet_margin_loss(desc[a], desc[(a + 1) % n], desc[(a + 2) % n], margin=0.1)
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()
    return 1000 * median_seconds(step, steps, device) / n


def infer_ms(model, images: torch.Tensor, steps: int) -> float:
    """Inference milliseconds per image."""
    model.eval()

    def step():
        with torch.inference_mode(), autocast(images.device):
            model(images)
    return 1000 * median_seconds(step, steps, images.device) / len(images)


MEMORY_FORMATS = {"channels_last": torch.channels_last, "contiguous": torch.contiguous_format}


def bench_one(network: str, preset: str, px: int, batch: int, steps: int,
              device: torch.device, memory_format: str = "channels_last") -> dict:
    cfg = resolve_config(network, preset).model
    cfg = replace(cfg, image_size=(px, px))
    torch.manual_seed(0)
    model = build_model(cfg, device=device, memory_format=MEMORY_FORMATS[memory_format])
    images = torch.randn(batch, 3, px, px).to(device)
    return {"network": network, "preset": preset, "px": px, "layout": memory_format,
            "trunk": f"{cfg.trunk.arch}/{cfg.trunk.stage}",
            "feature": f"{model.feature_channels}x{model.feature_hw[0]}x{model.feature_hw[1]}",
            "params_M": sum(p.numel() for p in model.parameters()) / 1e6,
            "train_ms": train_ms(model, images, steps), "infer_ms": infer_ms(model, images, steps)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--networks", default=",".join(AGGREGATORS.names()), help="comma-separated networks")
    p.add_argument("--presets", default="tiny,default,paper", help="comma-separated presets")
    p.add_argument("--sizes", default="128,224", help="comma-separated square input sizes (px)")
    p.add_argument("--batch", type=int, default=16, help="images per step (default: %(default)s)")
    p.add_argument("--steps", type=int, default=3, help="timed steps (default: %(default)s)")
    p.add_argument("--threads", type=int, default=2, help="torch threads (default: %(default)s)")
    add_device_argument(p)
    p.add_argument("--memory-formats", default="channels_last",
                   help="comma-separated layouts of the convolution weights to time side by side: "
                        "channels_last (the library's) | contiguous (default: %(default)s)")
    args = p.parse_args()
    layouts = args.memory_formats.split(",")
    unknown = sorted(set(layouts) - set(MEMORY_FORMATS))
    if unknown:
        p.error(f"--memory-formats: unknown {unknown}; choose from {sorted(MEMORY_FORMATS)}")
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    print(f"torch {torch.__version__}, {args.threads} threads, device {device}, batch "
          f"{args.batch}, median of {args.steps} steps")
    print(f"{'network':<12}{'preset':<9}{'px':>5}  {'trunk':<17}{'feature map':<14}"
          f"{'params M':>9}{'layout':>15}{'train ms/img':>14}{'infer ms/img':>14}"
          f"{'train x':>9}{'infer x':>9}")
    for network in args.networks.split(","):
        for preset in args.presets.split(","):
            for px in (int(s) for s in args.sizes.split(",")):
                first = None
                for layout in layouts:
                    r = bench_one(network, preset, px, args.batch, args.steps, device, layout)
                    first = first or r
                    print(f"{r['network']:<12}{r['preset']:<9}{r['px']:>5}  {r['trunk']:<17}"
                          f"{r['feature']:<14}{r['params_M']:>9.2f}{layout:>15}"
                          f"{r['train_ms']:>14.1f}{r['infer_ms']:>14.1f}"
                          f"{first['train_ms'] / r['train_ms']:>9.2f}"
                          f"{first['infer_ms'] / r['infer_ms']:>9.2f}", flush=True)


if __name__ == "__main__":
    main()
