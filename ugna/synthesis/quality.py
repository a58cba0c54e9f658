"""How good are a run's synthetic views? Each view in the run's store is scored against the
oracle's render of the same pose in the same appearance (the embedded world's ground truth).

Two groups, scored separately: the organisation's renders at the training poses (``base``, the
`ugna` organisation's database) and the views the paradigm added (``added``, those left in the
store when the run ended). Per group:

* ``psnr_median`` / ``psnr_mean`` (dB) against the oracle, which draws the world's exact
  geometry in the appearance the view was drawn with (the frame its provenance names);
  identical images score `PSNR_CAP`;
* ``sharpness_median``: the view's mean image-gradient magnitude over the oracle's at the same
  pose (1 = as sharp as the ground truth; a smooth colour field is near 0), because a blurred
  render can score a fair PSNR while holding none of the texture a descriptor responds to;
* for added views, ``turned_gt_25deg``: the share turned more than 25 degrees from the failing
  query they were made for.

At most `MAX_VIEWS` views per group are scored, evenly spread over the store's order.
"""
from __future__ import annotations

import numpy as np

from ugna.cameras import viewing_angle_deg
from ugna.data.store import FrameStore
from ugna.metrics import psnr
from ugna.render import Appearance, Renderer
from ugna.synthesis.organisation import BASE_PREFIX

MAX_VIEWS = 300
"""Views scored per group (base, added); evenly spread when the store holds more."""
PSNR_CAP = 60.0
"""PSNR reported for a view identical to the oracle's (the oracle's own views): finite, so that
tables, JSON and rank correlations hold it; any real 8-bit difference scores below it."""
TURN_DEG = 25.0
"""An added view turned more than this from its query counts as strongly turned."""


def gradient_energy(rgb: np.ndarray) -> float:
    """Mean absolute finite difference of the grey image, over both axes."""
    g = rgb.astype(np.float64).mean(-1)
    return float(np.abs(np.diff(g, axis=0)).mean() + np.abs(np.diff(g, axis=1)).mean())


def _spread(items: list, n: int) -> list:
    if len(items) <= n:
        return items
    return [items[i] for i in np.linspace(0, len(items) - 1, n).round().astype(int)]


def oracle_psnr(oracle: Renderer, image: np.ndarray, camera, source, store) -> float:
    """PSNR (dB, at most `PSNR_CAP`) of `image` against `oracle`'s render of `camera` in the
    appearance of the real frame `source` of `store`."""
    app = Appearance(image=store.image(source), session=source.session)
    return min(psnr(image, oracle.render([camera], app).rgb[0]), PSNR_CAP)


def views_quality(views: FrameStore, dataset: FrameStore, oracle: Renderer,
                  max_views: int = MAX_VIEWS) -> dict:
    """``{"base": {...}, "added": {...}}`` (a group is absent when the store has none of it)
    for the synthetic views in `views` of a run on `dataset`, scored against `oracle`."""
    by_name = {f.name: f for f in dataset.frames(split="train")}
    out: dict = {}
    for kind in ("base", "added"):
        frames = [f for f in views.frames() if f.name.startswith(BASE_PREFIX) == (kind == "base")]
        quality, sharp, turned = [], [], []
        for f in _spread(frames, max_views):
            src = by_name[f.provenance.extra["appearance"]]
            app = Appearance(image=dataset.image(src), session=src.session)
            gt = oracle.render([f.camera], app).rgb[0]
            img = views.image(f)
            quality.append(min(psnr(img, gt), PSNR_CAP))
            sharp.append(gradient_energy(img) / max(gradient_energy(gt), 1e-9))
            if kind == "added":
                q = by_name[f.provenance.extra["source"]]
                turned.append(float(viewing_angle_deg(f.camera.forward, q.camera.forward)) > TURN_DEG)
        if quality:
            out[kind] = {"views": len(quality), "of": len(frames),
                         "psnr_median": round(float(np.median(quality)), 2),
                         "psnr_mean": round(float(np.mean(quality)), 2),
                         "sharpness_median": round(float(np.median(sharp)), 3)}
            if turned:
                out[kind]["turned_gt_25deg"] = round(float(np.mean(turned)), 3)
    return out
