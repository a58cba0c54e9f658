"""Training paradigms and data organisation: strategy objects the VPR epoch loop calls
(`ugna.vpr.hooks.EpochHooks`).

Paradigms (the paper's section IV-B; same synthetic budget, `SynthesisConfig.budget` =
failures x K views per synthesis event, for all):

============  ================================================================================
regular       real training frames only (the baseline)
yu            image augmentation before training: flip / rotation / translation of random real
              training images (Yu et al.), `budget` views, kept for the whole run
zhou          random renders near random training poses before training, `budget`, kept
chen          random renders each epoch, discarded the next epoch (DFNet's scheme)
feldmann      random renders each epoch, retained to the end (NeRFmentation)
ugna          after each epoch: the training queries the network fails on -> M candidate poses
              around each -> the UE network ranks them without rendering -> the top K are
              rendered with the failing query's appearance (`selection: random` = the paper's
              "without UE" ablation; ue-confidence / confidence weigh in the renderer's
              confidence, `ugna.synthesis.selection`; `retain` keeps earlier epochs' views)
============  ================================================================================

"Same budget" is read as: every synthesis event adds the same number of views (`budget`), and
a paradigm that synthesises per epoch starts after epoch `ue_epoch` (when the first failures
are known), so chen / feldmann / ugna render in the same epochs. yu / zhou synthesise one
budget before training (what chen and ugna-without-retain hold at any time).

Data organisation (`RunConfig.organisation()`: regular | ugna | ugna-literal) is a strategy of
its own (`ugna.synthesis.organisation`): who is query and who is database, which pairs are excluded, in
whose appearance views are drawn. The paradigm asks it for each epoch's training sets.

Views live in the run's own store (`ugna.synthesis.views`), with provenance (renderer, epoch, source
query, uncertainty). Randomness comes only from the run's seeded generator (`ctx.rng`).

Distributed runs (``ctx.world``, `ugna.distributed`): every rank runs every hook on the same
state; failure detection is shared out and gathered (every rank finds the same failures), an
epoch's renders are split into one block per rank and gathered, and rank 0 alone writes them
(and the training-pose render cache, and the UE network, which the others then load).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from ugna.synthesis.candidates import sample_candidates
from ugna.data.frame import Frame, Provenance
from ugna.errors import UgnaError
from ugna.registry import Registry
from ugna.render import Renderer
from ugna.synthesis.organisation import BASE_PREFIX, Organisation, create_organisation
from ugna.synthesis.selection import candidate_confidence, select_candidates
from ugna.vpr.hooks import EpochHooks, TrainContext, TrainingSets
from ugna.vpr.mining import shared_failures
from ugna.synthesis.views import RunStore, ViewRequest, camera_at, render_views


@dataclass
class Synthesis:
    """What a synthesising paradigm is given: the fitted renderer, its name and directory
    (None for paradigms that render nothing), the UE network's directory (ugna) and, on an
    embedded world, the oracle that scores each added view (its PSNR goes into the view's
    provenance and the epoch's record)."""

    renderer: Renderer | None = None
    renderer_name: str = ""
    renderer_dir: Path | None = None
    ue_dir: Path | None = None
    oracle: Renderer | None = None


class Paradigm(EpochHooks):
    """A training paradigm: named epoch hooks. Subclasses must set `name` and `description`.

    The base class asks the data organisation (`ugna.synthesis.organisation`) for the training sets and
    keeps the views' books; subclasses add views in `prepare` (before training) and/or
    `synthesise` (after an epoch).
    """

    name: ClassVar[str]
    description: ClassVar[str]
    renders: ClassVar[bool] = False
    """Whether the paradigm itself needs a renderer (the ugna organisation always does)."""
    per_epoch: ClassVar[bool] = False
    """Whether it synthesises after epochs (from `ue_epoch` on)."""
    keeps_views: ClassVar[bool | None] = None
    """Whether an epoch's views survive into the next (None: the config's `retain`)."""

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        for attr in ("name", "description"):
            if not isinstance(getattr(cls, attr, None), str):
                raise TypeError(f"paradigm {cls.__name__} must define the class attribute {attr!r}")

    def __init__(self, synthesis: Synthesis | None = None):
        self.synthesis = synthesis or Synthesis()
        self.epoch = 0
        self._organisation: Organisation | None = None
        self._rendered = [0, 0.0]  # views rendered and their seconds since the last record

    def organisation(self, ctx: TrainContext) -> Organisation:
        """The run's data organisation over the dataset's real training frames."""
        if self._organisation is None:
            self._organisation = create_organisation(
                ctx.cfg.organisation(), ctx.store.frames(split="train", synthetic=False))
        return self._organisation

    # -- the hooks ------------------------------------------------------------------------
    def before_training(self, ctx: TrainContext) -> None:
        views = _views(ctx, required=False)
        if views is not None:  # a fresh start: drop a killed attempt's paradigm views
            stale = [f for f in views.frames() if not f.name.startswith(BASE_PREFIX)]
            views.discard(ctx.world.broadcast(stale), ctx.images)  # rank 0's list everywhere
        if self.organisation(ctx).base_renders:
            self._render_base(ctx)
        self.prepare(ctx)

    def training_sets(self, ctx: TrainContext) -> TrainingSets:
        views = [f for f in ctx.store.frames(split="train", synthetic=True) if self._in_use(ctx, f)]
        return self.organisation(ctx).training_sets(ctx.store, views)

    def _keeps(self, ctx: TrainContext) -> bool:
        return ctx.cfg.synthesis.retain if self.keeps_views is None else self.keeps_views

    def _in_use(self, ctx: TrainContext, frame: Frame) -> bool:
        """Whether a stored view belongs to the coming epoch's training set: base renders and
        views made up to the last finished epoch; without retaining, per-epoch views only of
        that epoch. (Views of a killed attempt's later epochs never are.)"""
        made = frame.provenance.epoch or 0
        if frame.name.startswith(BASE_PREFIX) or not self.per_epoch:
            return made <= self.epoch
        return made == self.epoch if not self._keeps(ctx) else made <= self.epoch

    def after_epoch(self, ctx: TrainContext, epoch: int, record: dict) -> None:
        """Synthesise the next epoch's views (none after the last epoch: nothing would use
        them). Nothing the resumable state still needs is deleted before the epoch's
        checkpoint: without retaining, views two epochs old go. ``synthetic_views`` records
        how many synthetic views the epoch just trained on had in its database."""
        if _views(ctx, required=False) is not None:
            record["synthetic_views"] = sum(f.synthetic for f in self.training_sets(ctx).database)
        last = epoch >= ctx.cfg.train.epochs
        if self.per_epoch and ctx.cfg.synthesis.ue_epoch <= epoch and not last:
            views = _views(ctx)
            old = [f for f in views.frames() if not f.name.startswith(BASE_PREFIX)
                   and ((f.provenance.epoch or 0) >= epoch
                        or (not self._keeps(ctx) and (f.provenance.epoch or 0) < epoch - 1))]
            views.discard(ctx.world.broadcast(old), ctx.images)  # ids may be reused: forget
            requests = self.synthesise(ctx, epoch, record)
            added = self._add(ctx, requests)
            record["views_added"] = len(added)
            scored = [f.provenance.extra["psnr"] for f in added if "psnr" in f.provenance.extra]
            if scored:
                record["views_psnr_median"] = round(float(np.median(scored)), 2)
        if self._rendered[0]:
            record["rendered"], record["render_s"] = self._rendered[0], round(self._rendered[1], 3)
            self._rendered = [0, 0.0]
        self.epoch = epoch

    def state_dict(self) -> dict:
        return {"epoch": self.epoch}

    def load_state_dict(self, state: dict) -> None:
        self.epoch = int(state.get("epoch", 0))

    # -- for subclasses -------------------------------------------------------------------
    def prepare(self, ctx: TrainContext) -> None:
        """Views made once before training (yu, zhou)."""

    def synthesise(self, ctx: TrainContext, epoch: int, record: dict) -> list[ViewRequest]:
        """Views to render after `epoch` (chen, feldmann, ugna)."""
        return []

    # -- shared machinery -----------------------------------------------------------------
    def renderer(self) -> Renderer:
        if self.synthesis.renderer is None:
            raise UgnaError(f"paradigm {self.name!r} needs a renderer but none was prepared")
        return self.synthesis.renderer

    def _add(self, ctx: TrainContext, requests: list[ViewRequest]) -> list[Frame]:
        requests = ctx.world.broadcast(requests)  # rank 0's requests are the run's
        if not requests:
            return []
        images = self._render(ctx, requests)
        if self.synthesis.oracle is not None and ctx.world.is_main:
            from ugna.synthesis.quality import oracle_psnr

            for r, img in zip(requests, images):
                r.provenance.extra["psnr"] = round(oracle_psnr(
                    self.synthesis.oracle, img, r.camera, r.appearance_of, ctx.store), 2)
        return _views(ctx).add(list(zip(requests, images)))

    def _render(self, ctx: TrainContext, requests: list[ViewRequest]) -> list[np.ndarray]:
        """Renders of `requests` at the network size, one block per rank, gathered in order;
        their count and wall seconds go to the next epoch record (``rendered``, ``render_s``:
        what the run paid for rendering; cached training-pose renders cost nothing)."""
        size = tuple(ctx.cfg.model.image_size)
        t0 = time.perf_counter()
        images = ctx.world.map_blocks(
            requests, lambda part: render_views(self.renderer(), ctx.store, part, size))
        self._rendered[0] += len(requests)
        self._rendered[1] += time.perf_counter() - t0
        return images

    def _render_base(self, ctx: TrainContext) -> None:
        """Renders at every real training pose (the ugna organisations' database), each in the
        appearance the organisation assigns it. They depend only on the fitted renderer and
        the organisation, so they are kept beside the renderer (`Synthesis.renderer_dir`) and
        copied into later runs; poses already in the run (a resumed start) are skipped."""
        from tqdm import tqdm

        org = self.organisation(ctx)
        have = _views(ctx).names()
        size = tuple(ctx.cfg.model.image_size)
        todo = [f for f in ctx.store.frames(split="train", synthetic=False)
                if BASE_PREFIX + f.name not in have]
        cache = (_base_cache(self.synthesis, ctx.store.meta, org.base_cache_name(size))
                 if ctx.world.is_main else None)  # rank 0 alone reads and fills it
        bar = tqdm(total=len(todo), desc="render training poses", unit="view",
                   disable=not ctx.progress or not todo)
        try:
            for chunk in _chunks(todo, 16):
                reqs = [self._request(ctx, BASE_PREFIX + f.name, f.camera.c2w, f, 0, None,
                                      "training-pose") for f in chunk]
                cached = cache.lookup([r.name for r in reqs]) if cache else {}
                missing_names = ctx.world.broadcast([r.name for r in reqs if r.name not in cached])
                missing = [r for r in reqs if r.name in set(missing_names)]
                images = self._render(ctx, missing) if missing else []
                if cache and missing:
                    cache.add(list(zip(missing, images)))
                rendered = dict(zip((r.name for r in missing), images))
                _views(ctx).add([(r, cached.get(r.name, rendered.get(r.name))) for r in reqs])
                bar.update(len(chunk))
        finally:
            bar.close()
            if cache:
                cache.close()

    def _request(self, ctx: TrainContext, name: str, c2w: np.ndarray, source: Frame, epoch: int,
                 uncertainty: float | None, kind: str) -> ViewRequest:
        """A view at pose `c2w` made for `source` (a training pose or a failing query), in the
        appearance the organisation assigns to `source`."""
        look = self.organisation(ctx).appearance_for(source)
        size = tuple(ctx.cfg.model.image_size)
        prov = Provenance(self.synthesis.renderer_name or self.name, epoch, source.id,
                          uncertainty, {"paradigm": self.name, "kind": kind,
                                        "source": source.name, "appearance": look.name})
        return ViewRequest(name, camera_at(source.camera, c2w, size), source.scene, look, prov)

    def _random_renders(self, ctx: TrainContext, epoch: int, n: int) -> list[ViewRequest]:
        """n renders at candidate poses around random real training frames (zhou/chen/feldmann)."""
        frames = ctx.store.frames(split="train", synthetic=False)
        pick = ctx.rng.choice(len(frames), size=n, replace=n > len(frames))
        centres = _scene_centres(frames)
        out = []
        for j, i in enumerate(sorted(int(i) for i in pick)):
            f = frames[i]
            pose = sample_candidates(f.camera.c2w, 1, ctx.cfg.synthesis.candidates,
                                     ctx.thresholds.pos_dist, centres[f.scene], ctx.rng)[0]
            out.append(self._request(ctx, f"e{epoch:03d}/{j:04d}-{_stem(f)}", pose, f, epoch,
                                     None, "random"))
        return out


class Regular(Paradigm):
    """Train on the real training frames only."""

    name = "regular"
    description = "real training queries and database only (the baseline)"


class Yu(Paradigm):
    """Yu et al.: classic image augmentation (flip, rotation, translation) before training."""

    name = "yu"
    description = "flip/rotation/translation augmentation of real images before training"
    max_rotation_deg: ClassVar[float] = 10.0
    max_shift: ClassVar[float] = 0.1  # of the image size

    def prepare(self, ctx: TrainContext) -> None:
        frames = ctx.store.frames(split="train", synthetic=False)
        n = ctx.cfg.synthesis.budget
        pick = sorted(int(i) for i in ctx.rng.choice(len(frames), size=n, replace=n > len(frames)))
        size = tuple(ctx.cfg.model.image_size)
        items = []
        for j, i in enumerate(pick):
            f = frames[i]
            image = augment_image(ctx.images.get(f), ctx.rng, self.max_rotation_deg, self.max_shift)
            req = ViewRequest(f"e000/{j:04d}-{_stem(f)}", camera_at(f.camera, f.camera.c2w, size),
                              f.scene, f, Provenance("augment", 0, f.id, None,
                                                     {"paradigm": self.name, "kind": "augment",
                                                      "source": f.name}))
            items.append((req, image))
        _views(ctx).add(items)


def augment_image(image: np.ndarray, rng: np.random.Generator, max_rot: float,
                  max_shift: float) -> np.ndarray:
    """A horizontal flip (p = 0.5), a rotation in +-max_rot degrees and a shift in
    +-max_shift of the size, about the centre, reflecting at the borders; uint8 [H, W, 3]."""
    import cv2

    h, w = image.shape[:2]
    out = image[:, ::-1] if rng.random() < 0.5 else image
    angle = rng.uniform(-max_rot, max_rot)
    tx, ty = rng.uniform(-max_shift, max_shift, size=2) * (w, h)
    m = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), angle, 1.0)
    m[:, 2] += (tx, ty)
    return cv2.warpAffine(np.ascontiguousarray(out), m, (w, h), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REFLECT)


class Zhou(Paradigm):
    """Zhou et al.: random renders near training poses, once before training."""

    name = "zhou"
    description = "random renders near training poses before training (kept)"
    renders = True

    def prepare(self, ctx: TrainContext) -> None:
        self._add(ctx, self._random_renders(ctx, 0, ctx.cfg.synthesis.budget))


class _RandomEachEpoch(Paradigm):
    """Random renders near random training poses after every epoch (chen, feldmann)."""

    name = "random-each-epoch"
    description = "random renders each epoch"
    renders, per_epoch = True, True

    def synthesise(self, ctx, epoch, record):
        return self._random_renders(ctx, epoch, ctx.cfg.synthesis.budget)


class Chen(_RandomEachEpoch):
    """Chen et al. (DFNet): random renders every epoch, discarded the next."""

    name = "chen"
    description = "random renders each epoch, discarded the next epoch"
    keeps_views = False


class Feldmann(_RandomEachEpoch):
    """Feldmann et al. (NeRFmentation): random renders every epoch, all kept."""

    name = "feldmann"
    description = "random renders each epoch, retained to the end"
    keeps_views = True


class Ugna(Paradigm):
    """UGNA-VPR: failures -> M candidates -> UE ranks them -> the top K are rendered."""

    name = "ugna"
    description = "uncertainty-guided: render the top-K UE-ranked candidates around failures"
    renders, per_epoch = True, True

    def __init__(self, synthesis: Synthesis | None = None):
        super().__init__(synthesis)
        self._ue = None

    def synthesise(self, ctx, epoch, record):
        s = ctx.cfg.synthesis
        sets = self.training_sets(ctx)  # what the epoch just trained on
        failing = find_failures(ctx, sets)
        record["failures"] = len(failing)
        chosen = choose_failures(failing, len(sets.queries), s.failures, ctx.rng)
        scorer = self.scorer(ctx) if s.selection in ("ue", "ue-confidence") else None
        real = ctx.store.frames(split="train", synthetic=False)
        centres = _scene_centres(real)
        train_cams = _scene_cameras(real)
        size = tuple(ctx.cfg.model.image_size)
        out, scores, confs = [], [], []
        for j, qi in enumerate(chosen):
            q = sets.queries[qi]
            poses = sample_candidates(q.camera.c2w, s.M, s.candidates, ctx.thresholds.pos_dist,
                                      centres[q.scene], ctx.rng)
            cams = [camera_at(q.camera, p, size) for p in poses]
            u = (None if scorer is None else
                 np.asarray(scorer.score(cams, q.scene), np.float64))
            c = candidate_confidence(self.synthesis.renderer, cams, train_cams[q.scene])
            picked = select_candidates(s.selection, u, c, s.K, ctx.rng, s.M,
                                       s.confidence_weight)
            for rank, i in enumerate(picked):
                unc = None if u is None else float(u[i])
                if unc is not None:
                    scores.append(unc)
                confs.append(float(c[i]))
                req = self._request(ctx, f"e{epoch:03d}/{j:04d}-{rank}-{_stem(q)}", poses[i],
                                    q, epoch, unc, "ugna-" + s.selection)
                req.provenance.extra["confidence"] = round(float(c[i]), 4)
                out.append(req)
        if scores:
            record["mean_uncertainty"] = float(np.mean(scores))
        if confs:
            record["mean_confidence"] = round(float(np.mean(confs)), 4)
        return out

    def scorer(self, ctx: TrainContext):
        """The UE network: trained once (after epoch `ue_epoch`) against a frozen copy of the
        VPR network, cached in the run directory, loaded again on resume."""
        if self._ue is None:  # rank 0 trains and saves it; the others then load it
            ue_dir = self.synthesis.ue_dir or (ctx.run_dir / "ue")
            self._ue = ctx.world.rank0_first(lambda: load_or_train_ue(ctx, ue_dir))
        return self._ue


def load_or_train_ue(ctx: TrainContext, ue_dir: Path):
    """The run's UE network: loaded when `ue_dir` holds a finished one (a resumed run keeps
    the UE it trained, although its VPR network has moved on), else trained now on the real
    training frames against the current VPR network, frozen. Training draws from its own
    seeded generators and leaves the run's RNG and thread count as they were."""
    import torch

    from ugna.ue import load_ue, train_ue
    from ugna.ue.train import finished_signature

    if finished_signature(ue_dir) is not None:
        return load_ue(ue_dir, ctx.model)
    threads = torch.get_num_threads()
    device = ctx.model.device  # a CUDA run's dropout draws from that device's generator
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        try:
            return train_ue(ctx.model, ctx.store, ctx.store.frames(split="train", synthetic=False),
                            ctx.cfg.ue, Path(ue_dir), ctx.images, progress=ctx.progress)
        finally:
            torch.set_num_threads(threads)


def find_failures(ctx: TrainContext, sets: TrainingSets) -> list[int]:
    """Indices of the training queries whose top-1 database frame (current network, exact L2,
    the pairs ``sets.rule`` excludes skipped) is not a positive; queries without any positive
    cannot fail and are skipped."""
    from ugna.data.positives import training_pairs
    from ugna.vpr.data import FrameImages
    from ugna.vpr.evaluate import embed_shared

    batch = ctx.cfg.train.eval_batch
    memo = ctx.descriptors  # the next epoch's mining reuses these batches
    q = embed_shared(ctx.model, FrameImages(sets.queries, ctx.images), batch, ctx.world, memo=memo)
    db = embed_shared(ctx.model, FrameImages(sets.database, ctx.images), batch, ctx.world,
                      memo=memo)
    pos, _, excl = training_pairs(sets.queries, sets.database, ctx.thresholds, sets.rule)
    return shared_failures(q, db, pos, excl, ctx.world)


def choose_failures(failing: list[int], n_queries: int, n: int,
                    rng: np.random.Generator) -> list[int]:
    """Exactly `n` query indices: a random subset of the failures if there are more, all of
    them plus repeats if fewer (so the budget stays failures x K), random queries if none."""
    pool = list(failing) if failing else list(range(n_queries))
    if len(pool) >= n:
        return sorted(int(i) for i in rng.choice(pool, size=n, replace=False))
    extra = rng.choice(pool, size=n - len(pool), replace=True)
    return sorted(pool + [int(i) for i in extra])


def _base_cache(synthesis: Synthesis, meta: dict, name: str):
    """The training-pose renders kept beside the fitted renderer, or None without a dir."""
    if synthesis.renderer_dir is None:
        return None
    from ugna.synthesis.views import RenderCache

    return RenderCache(Path(synthesis.renderer_dir), meta, name)


def _views(ctx: TrainContext, required: bool = True):
    """The run's view store (None for a loop run on the bare dataset, where nothing is made)."""
    if isinstance(ctx.store, RunStore):
        return ctx.store.views
    if required:
        raise UgnaError(f"paradigm {ctx.cfg.paradigm!r} with the {ctx.cfg.organisation()!r} "
                        "organisation makes synthetic views: run it with ugna.run.pipeline.train "
                        "(`ugna train`), which gives the loop a store for them")
    return None


def _scene_centres(frames: list[Frame]) -> dict[str, np.ndarray]:
    out: dict[str, list] = {}
    for f in frames:
        out.setdefault(f.scene, []).append(f.camera.center)
    return {k: np.asarray(v) for k, v in out.items()}


def _scene_cameras(frames: list[Frame]) -> dict:
    out: dict[str, list] = {}
    for f in frames:
        out.setdefault(f.scene, []).append(f.camera)
    return out


def _stem(frame: Frame) -> str:
    return frame.name.replace("/", "_").rsplit(".", 1)[0]


def _chunks(items: list, n: int):
    for i in range(0, len(items), n):
        yield items[i:i + n]


PARADIGMS = Registry.of("paradigm", Regular, Yu, Zhou, Chen, Feldmann, Ugna)
"""Every training paradigm by name (`ugna train --paradigm`)."""


def paradigm_class(name: str) -> type[Paradigm]:
    """The paradigm class by name; an unknown name lists the known ones."""
    return PARADIGMS.lookup(name)


def create_paradigm(name: str, synthesis: Synthesis | None = None) -> Paradigm:
    """A new paradigm object by name; an unknown name lists the known ones."""
    return paradigm_class(name)(synthesis)
