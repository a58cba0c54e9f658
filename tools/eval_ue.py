#!/usr/bin/env python
"""What has a UE network learned? Train (or load) one against a run's VPR network and measure it.

Given a finished `ugna train` run directory (its config, dataset and best checkpoint), this
trains a UE network on the run's real training frames with the UE preset ``--ue-size`` (plus
``--set KEY=VALUE`` overrides) into ``--out`` (reused when it holds a matching finished UE),
then prints, for the training frames and for the validation split:

* **R^2 of mu**: 1 - mean squared error of the predicted logit mean against the frozen VPR
  descriptor's logits / their variance. 0 = no better than the labels' per-dimension mean (the
  unconditional fit); training frames are scored with every bank frame as a reference (their
  own included), validation frames with the training frames only.
* the same R^2 for the **mean of the N nearest references' labels** (a baseline that knows the
  references' descriptors, which the UE does not);
* the uncertainty scalar's mean and spread, and its **Spearman correlation with the actual
  squared error** of mu (does a higher uncertainty mean a worse prediction?);
* for ``--queries`` training frames: M candidates each, drawn as `ugna train` draws them, scored
  with the frame as anchor; the spread of the scores within a frame's candidates and their
  Spearman correlation with the candidate's viewing-angle change and centre offset.

Not a test: a diagnostic for a dataset and VPR network. Example::

    .venv/bin/python tools/eval_ue.py runs/mixvpr-regular-regular-seed0 --out /tmp/ue-check
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads OpenMP (see ugna/cli.py)

import argparse  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.stats import spearmanr  # noqa: E402

from ugna.synthesis.candidates import sample_candidates  # noqa: E402
from ugna.cli import parse_overrides  # noqa: E402
from ugna.data.store import FrameStore  # noqa: E402
from ugna.devices import DEFAULT_DEVICE, resolve_device  # noqa: E402
from ugna.ue import resolve_ue_config, train_ue  # noqa: E402
from ugna.ue.loss import logit, to_unit_interval  # noqa: E402
from ugna.ue.references import camera_arrays  # noqa: E402
from ugna.ue.train import vpr_labels  # noqa: E402
from ugna.vpr.checkpoint import checkpoint_path, load_checkpoint  # noqa: E402
from ugna.run.config import load_run_config  # noqa: E402
from ugna.vpr.data import ImageCache  # noqa: E402
from ugna.vpr.model import build_model  # noqa: E402


def label_logits(model, frames, images, cfg) -> np.ndarray:
    return logit(to_unit_interval(vpr_labels(model, frames, images, cfg.label_batch),
                                  cfg.eps)).double().cpu().numpy()


def r2(pred: np.ndarray, target: np.ndarray) -> float:
    return float(1.0 - ((pred - target) ** 2).mean() / target.var(axis=0).mean())


def prediction_quality(ue, frames, logits, train_logits) -> dict:
    """R^2 of mu, of the references' label mean, and the uncertainty's agreement with the error."""
    mu = np.zeros_like(logits)
    scores = np.zeros(len(frames))
    for scene in sorted({f.scene for f in frames}):  # one forward pass per scene
        rows = [i for i, f in enumerate(frames) if f.scene == scene]
        m, v = ue.predict_tensors([frames[i].camera for i in rows], scene)
        mu[rows], scores[rows] = m.double().numpy(), ue.uncertainty(m, v)
    idx, _ = ue.bank.select(*camera_arrays([f.camera for f in frames]), [f.scene for f in frames],
                            ue.cfg.references, ue.cfg.rotation_weight, ue.scene_scale)
    error = ((mu - logits) ** 2).mean(axis=1)
    return {"frames": len(frames), "r2_mu": r2(mu, logits),
            "r2_reference_labels": r2(train_logits[idx].mean(axis=1), logits),
            "score_mean": float(scores.mean()), "score_std": float(scores.std()),
            "spearman_score_error": float(spearmanr(scores, error).correlation)}


def candidate_ranking(ue, frames, cfg_run, pos_dist: float, queries: int, seed: int) -> dict:
    """Scores of M candidates around each of `queries` training frames (anchor = the frame)."""
    rng = np.random.default_rng(seed)
    s = cfg_run.synthesis
    within_std, rho_angle, rho_offset = [], [], []
    for q in frames[:: max(1, len(frames) // queries)][:queries]:
        centres = np.array([f.camera.center for f in frames if f.scene == q.scene])
        poses = sample_candidates(q.camera.c2w, s.M, s.candidates, pos_dist, centres, rng)
        cams = [replace(q.camera, c2w=p) for p in poses]
        score = ue.score(cams, q.scene, anchor=q.camera)
        angle = [np.degrees(np.arccos(np.clip(q.camera.forward @ c.forward, -1, 1))) for c in cams]
        offset = [np.linalg.norm(c.center - q.camera.center) for c in cams]
        within_std.append(score.std() / score.mean())
        rho_angle.append(spearmanr(score, angle).correlation)
        rho_offset.append(spearmanr(score, offset).correlation)
    return {"queries": len(within_std), "M": s.M,
            "relative_std_within_query": float(np.mean(within_std)),
            "spearman_score_angle": float(np.nanmean(rho_angle)),
            "spearman_score_offset": float(np.nanmean(rho_offset))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a finished `ugna train` run directory")
    ap.add_argument("--out", type=Path, required=True, help="where the UE network is trained / reused")
    ap.add_argument("--ue-size", default="default", help="UE preset (configs/ue/; default: default)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a UE config field, e.g. --set epochs=10 (repeatable)")
    ap.add_argument("--checkpoint", default="best", help="the run's checkpoint: best or last")
    ap.add_argument("--queries", type=int, default=28, help="training frames to draw candidates around")
    ap.add_argument("--device", default=DEFAULT_DEVICE,
                    help="torch device of the VPR and UE networks: auto | cpu | cuda | cuda:N "
                         "(default: %(default)s)")
    args = ap.parse_args()

    cfg = load_run_config(args.run)
    ue_cfg = resolve_ue_config(args.ue_size, parse_overrides(args.set))
    model = build_model(cfg.model, load_weights=False, device=resolve_device(args.device))
    model.load_state_dict(load_checkpoint(checkpoint_path(args.run, args.checkpoint))["model"])
    model.eval()
    with FrameStore.open(cfg.data) as store:
        images = ImageCache(store, tuple(cfg.model.image_size))
        train = store.frames(split="train", synthetic=False)
        val = store.frames(split="val", synthetic=False)
        t0 = time.perf_counter()
        ue = train_ue(model, store, train, ue_cfg, args.out, images)
        print(f"UE: {len(train)} training frames, {time.perf_counter() - t0:.1f} s (trained or "
              f"loaded), loss by epoch {[round(x, 4) for x in ue.stats['loss_history']]}")
        train_logits = label_logits(model, train, images, ue_cfg)
        for name, frames in (("train", train), ("val", val)):
            if not frames:
                continue
            logits = train_logits if name == "train" else label_logits(model, frames, images, ue_cfg)
            q = prediction_quality(ue, frames, logits, train_logits)
            print(f"{name:5s} ({q['frames']} frames): R^2 of mu {q['r2_mu']:.3f} | R^2 of the "
                  f"references' label mean {q['r2_reference_labels']:.3f} | uncertainty "
                  f"{q['score_mean']:.5f} +- {q['score_std']:.5f}, Spearman with the error "
                  f"{q['spearman_score_error']:.3f}")
        c = candidate_ranking(ue, train, cfg, ue.scene_scale, args.queries, ue_cfg.seed)
        print(f"candidates ({c['queries']} frames x M {c['M']}): uncertainty spread within a "
              f"frame {100 * c['relative_std_within_query']:.1f} % of its mean; Spearman with the "
              f"viewing-angle change {c['spearman_score_angle']:.3f}, with the centre offset "
              f"{c['spearman_score_offset']:.3f}")


if __name__ == "__main__":
    main()
