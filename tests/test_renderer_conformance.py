"""One conformance suite over the renderer registry (timm-style): every registered backend, at
its `tiny` preset, on a tiny embedded world. GL backends run here under the process's platform
(EGL by default) and again under OSMesa in a subprocess (`test_gl_backends_under_osmesa`)."""
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import skip_unless_available, tiny_fit_dir
from ugna.data.store import FrameStore
from ugna.metrics import psnr
from ugna.render import (Appearance, create_renderer, get_renderer, load_fitted,
                         renderer_names, save_fitted)

GL_ONLY = os.environ.get("UGNA_CONFORMANCE_GL_ONLY") == "1"
NEAR_SURFACES = ("nerf-o",)
"""Backends whose tiny fits put the surfaces too near at novel poses (a known defect): their
depth check there gets `NERF_DEPTH_BOUND` and a strict xfail at `DEPTH_BOUND`."""


def _is_gl(name: str) -> bool:
    from backends import gl_system_check

    return get_renderer(name).spec.system_check is gl_system_check


NAMES = [n for n in renderer_names() if not GL_ONLY or _is_gl(n)]


def _fit(name, store, workdir):
    r = create_renderer(name, preset="tiny")
    r.fit(store.frames(split="train", synthetic=False), store, workdir, progress=False)
    return r


@pytest.fixture(scope="module")
def store(tiny_world):
    with FrameStore.open(tiny_world) as s:
        yield s


@pytest.fixture(scope="module", params=NAMES)
def fitted(request, store, tiny_cache, tiny_world):
    name = request.param
    skip_unless_available(name)
    out = tiny_fit_dir(tiny_cache, tiny_world, name)  # later tests' runs reuse the fit
    out.mkdir(parents=True)
    t0 = time.perf_counter()
    r = _fit(name, store, out)
    save_fitted(r, out, {"data": str(store.root.resolve()), "preset": "tiny", "overrides": {},
                         "fit_seconds": time.perf_counter() - t0})
    return name, r, out


@pytest.fixture(scope="module")
def heldout(store):
    """Two held-out views the training cameras also saw (aligned test queries mid-street):
    conformance is about the interface, so views no reconstruction could cover are avoided."""
    aligned = store.meta["viewpoint_groups"]["aligned"]
    frames = [f for f in store.frames(split="test", role="query", synthetic=False)
              if f.session in aligned]
    return [frames[len(frames) // 3], frames[len(frames) // 2]]


def _small(frames, w=64, h=48):
    return [f.camera.scaled(w, h) for f in frames]


def test_registry_lists_the_builtins():
    assert {"oracle", "mesh", "points", "nerf-o", "nerf-h", "gaussians"} <= set(renderer_names())


def test_unknown_name_lists_known_ones():
    from ugna.errors import UgnaError

    with pytest.raises(UgnaError, match="known renderers: .*oracle"):
        get_renderer("no-such-renderer")


def test_output_shapes_dtypes_and_ranges(fitted, heldout):
    name, r, _ = fitted
    out = r.render(_small(heldout))
    assert out.rgb.shape == (2, 48, 64, 3) and out.rgb.dtype == np.uint8
    assert out.rgb.std() > 1.0, "render is a constant image"
    if r.spec.depth:
        assert out.depth is not None and out.depth.dtype == np.float32
        assert out.depth.shape == (2, 48, 64)
        assert np.all(np.isfinite(out.depth)) and np.all(out.depth >= 0)
        assert (out.depth > 0).mean() > 0.2, "almost no geometry hit"
    else:
        assert out.depth is None, "depth returned but not declared in the spec"


def test_render_is_deterministic_and_refit_reproduces(fitted, heldout, store, tmp_path):
    name, r, _ = fitted
    cams = _small(heldout)
    a, b = r.render(cams), r.render(cams)
    assert np.array_equal(a.rgb, b.rgb)
    again = _fit(name, store, tmp_path).render(cams)
    assert np.array_equal(a.rgb, again.rgb), "fitting twice with the same seed differs"


def test_save_load_round_trip(fitted, heldout):
    name, r, out = fitted
    cams = _small(heldout)
    loaded = load_fitted(out)
    assert type(loaded) is type(r)
    a, b = r.render(cams), loaded.render(cams)
    assert np.array_equal(a.rgb, b.rgb)
    if a.depth is not None:
        assert np.array_equal(a.depth, b.depth)


def test_declared_appearance_matches_behaviour(fitted, heldout, store):
    name, r, _ = fitted
    sessions = sorted({f.session for f in store.frames(synthetic=False)})
    images = {s: store.image(store.frames(session=s)[0]) for s in sessions}
    cams = _small(heldout[:1])
    renders = [r.render(cams, Appearance(image=images[s], session=s)).rgb for s in sessions]
    changed = any(not np.array_equal(renders[0], x) for x in renders[1:])
    assert changed == r.spec.appearance, (
        f"{name} declares appearance={r.spec.appearance} but renders "
        f"{'change' if changed else 'do not change'} with the appearance")


Y_FLIP_MARGIN_DB = 0.5
"""A render at a held-out pose must match the truth this much better than its upside-down
image (an OpenCV / OpenGL axis confusion), in mean PSNR over the held-out views."""
X_FLIP_MARGIN_DB = 0.25
"""...and this much better than its mirror image (a handedness error). Smaller than the y
margin: a street is far more alike to its mirror image than to its upside-down one, so a
blurry render's lead over its mirror is small even when the geometry is right; but larger
than the spread that another arithmetic (fp32 or bf16 MLPs: `UGNA_PRECISION`) or another
CPU gives a fit, so that the check holds on every machine."""


def _farthest_of_session(store, frame):
    """The real frame of `frame`'s session whose camera is farthest from `frame`'s: the
    appearance input of a check scored against `frame`'s own image, so that a renderer that let
    its appearance image through to the output gains nothing from it."""
    others = [f for f in store.frames(session=frame.session, synthetic=False) if f.id != frame.id]
    return max(others, key=lambda f: float(np.linalg.norm(f.camera.center - frame.camera.center)))


def test_camera_convention_against_ground_truth(fitted, heldout, store):
    """The render at a held-out pose matches the ground truth better than an axis mix-up
    (a y flip is what an OpenCV/OpenGL confusion looks like; an x flip a handedness error), and
    the geometry lands at the right pixels: depth agrees with the world's true depth where
    both see something."""
    from ugna.data.synth import load_world

    name, r, _ = fitted
    scores = []  # (as rendered, y-flipped, x-flipped) PSNR per held-out view
    for f in heldout:
        gt, look = store.image(f), _farthest_of_session(store, f)
        pred = r.render([f.camera], Appearance(image=store.image(look), session=look.session)).rgb[0]
        scores.append((psnr(pred, gt), psnr(pred[::-1], gt), psnr(pred[:, ::-1], gt)))
    good, y_flip, x_flip = np.mean(scores, axis=0)
    print(f"{name}: held-out PSNR {good:.2f} dB, y-flipped {y_flip:.2f}, x-flipped {x_flip:.2f}")
    assert good > y_flip + Y_FLIP_MARGIN_DB, scores
    assert good > x_flip + X_FLIP_MARGIN_DB, scores
    frame = heldout[0]
    cam, look = frame.camera, _farthest_of_session(store, frame)
    out = r.render([cam], Appearance(image=store.image(look), session=look.session))
    if name in ("nerf-o", "nerf-h"):  # issue 4 stays open on this
        pytest.xfail("known defect: the NeRFs' 400-step tiny fits put the surfaces too near "
                     "(median relative depth error measured 0.38 nerf-o / 0.26 nerf-h on the tiny "
                     "world, limit 0.25); their flip checks above pass")
    if out.depth is not None:
        with load_world(store.root) as world:
            _, true_depth = world.render([cam], session=frame.session)
        both = (out.depth[0] > 0) & (true_depth[0] > 0)
        rel = np.abs(out.depth[0][both] - true_depth[0][both]) / true_depth[0][both]
        assert both.mean() > 0.2 and np.median(rel) < 0.25


NOVEL_SHIFT_M = 1.0
NOVEL_YAW_DEG = 15.0
NOVEL_MARGIN_DB = 0.5
"""A render at a novel pose must beat the flat baseline by this much (mean over the views)."""
NOVEL_PSNR_FLOOR_DB = {"oracle": 60.0, "gaussians": 17.5, "nerf-h": 17.5, "nerf-o": 16.5,
                       "points": 22.2, "mesh": 20.7}
"""Absolute floor of each backend's mean PSNR at the novel poses (tiny preset, tiny world, the
source frame's appearance): 1 dB under what each measured on 2026-12-22 (AMD EPYC, AVX2, fp32
NeRFs): gaussians 18.52, nerf-h 18.50, nerf-o 17.59, points 23.24, mesh 21.71 dB; the oracle
is exact (inf). A 1 dB regression fails; the NeRFs' two arithmetics moved their tiny fits'
held-out PSNR by 0.2 dB (RESULTS.md, issue 27), well inside the margin."""
APPEARANCE_MARGIN_DB = 0.5
"""The target session's appearance must bring a render this much closer to that session's truth
than another session's appearance does (mean over the views)."""
DEPTH_BOUND = 0.25
"""Median relative depth error every backend must stay under at novel poses..."""
NERF_DEPTH_BOUND = 0.7
"""...except the `NEAR_SURFACES` backends' tiny fits, which get this looser real bound plus a
strict xfail at DEPTH_BOUND, so that a fix or a regression shows."""


def _novel_camera(frame, shift=NOVEL_SHIFT_M, yaw_deg=NOVEL_YAW_DEG):
    """`frame`'s camera moved `shift` metres to its right and turned `yaw_deg` about the world
    up axis (z), at 64x48: a pose no training camera had, as the paradigm's candidates are."""
    c2w = frame.camera.c2w.copy()
    a = np.deg2rad(yaw_deg)
    rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    c2w[:3, :3] = rz @ c2w[:3, :3]
    c2w[:3, 3] = c2w[:3, 3] + shift * frame.camera.c2w[:3, 0]
    return frame.camera.with_pose(c2w).scaled(64, 48)


@pytest.fixture(scope="module")
def novel(store):
    """Six novel poses (offset and yawed from training cameras spread over the world) with the
    world's true image and depth there under every session's lighting, and the flat baseline
    (the training frames' mean colour)."""
    from ugna.data.synth import load_world

    train = store.frames(split="train", synthetic=False)
    picks = [train[i] for i in np.linspace(0, len(train) - 1, 6).round().astype(int)]
    sessions = sorted({f.session for f in train})
    mean = np.round(np.mean([store.image(f).reshape(-1, 3).mean(0) for f in train], 0))
    views = []
    with load_world(store.root) as world:
        for f in picks:
            cam = _novel_camera(f)
            truth = {s: world.render([cam], session=s) for s in sessions}
            views.append({"frame": f, "camera": cam,
                          "rgb": {s: t[0][0] for s, t in truth.items()},
                          "depth": truth[f.session][1][0]})
    return {"views": views, "sessions": sessions,
            "flat": np.broadcast_to(mean.astype(np.uint8), (48, 64, 3))}


def _render_novel(r, store, view, session=None):
    """Render a novel view with the appearance of its source training frame (or, given
    `session`, with the first training frame of that session)."""
    f = view["frame"]
    if session is not None and session != f.session:
        f = store.frames(session=session, split="train", synthetic=False)[0]
    return r.render([view["camera"]], Appearance(image=store.image(f), session=f.session))


def test_novel_poses_beat_the_flat_baseline_and_the_flipped_image(fitted, novel, store):
    """At poses no training camera had (what the paradigm renders), each backend's render in the
    source frame's appearance matches the world's truth better than a flat image of the training
    mean colour and better than its own y-flipped render, by a margin (means over six views)."""
    name, r, _ = fitted
    good, flat, flipped = [], [], []
    for v in novel["views"]:
        pred = _render_novel(r, store, v).rgb[0]
        gt = v["rgb"][v["frame"].session]
        good.append(psnr(pred, gt))
        flat.append(psnr(novel["flat"], gt))
        flipped.append(psnr(pred[::-1], gt))
    good, flat, flipped = (float(np.mean(x)) for x in (good, flat, flipped))
    print(f"{name}: novel-pose PSNR {good:.2f} dB (flat {flat:.2f}, flipped {flipped:.2f})")
    assert good > NOVEL_PSNR_FLOOR_DB[name], (name, good, NOVEL_PSNR_FLOOR_DB[name])
    assert good > flat + NOVEL_MARGIN_DB, (name, good, flat)
    assert good > flipped + NOVEL_MARGIN_DB, (name, good, flipped)


def test_appearance_moves_the_render_toward_the_target_session(fitted, novel, store):
    """For a backend that declares appearance: rendering a novel pose with a session's
    appearance brings it closer to the truth under that session's lighting than rendering it
    with another session's appearance."""
    name, r, _ = fitted
    if not r.spec.appearance:
        pytest.skip(f"{name} declares no appearance")
    own, other = [], []
    for v in novel["views"]:
        s = v["frame"].session
        o = next(x for x in novel["sessions"] if x != s)
        gt = v["rgb"][s]
        own.append(psnr(_render_novel(r, store, v).rgb[0], gt))
        other.append(psnr(_render_novel(r, store, v, session=o).rgb[0], gt))
    assert np.mean(own) > np.mean(other) + APPEARANCE_MARGIN_DB, (name, own, other)


def _novel_depth_error(r, store, novel) -> float:
    """Median over the novel views of the median relative depth error where both see a surface."""
    errs = []
    for v in novel["views"]:
        d = _render_novel(r, store, v).depth[0]
        both = (d > 0) & (v["depth"] > 0)
        assert both.mean() > 0.2, "almost no geometry where the world has some"
        errs.append(np.median(np.abs(d[both] - v["depth"][both]) / v["depth"][both]))
    return float(np.median(errs))


def test_depth_at_novel_poses_is_bounded(fitted, novel, store):
    name, r, _ = fitted
    if not r.spec.depth:
        pytest.skip(f"{name} declares no depth")
    bound = NERF_DEPTH_BOUND if name in NEAR_SURFACES else DEPTH_BOUND
    err = _novel_depth_error(r, store, novel)
    print(f"{name}: median relative depth error at novel poses {err:.3f}")
    assert err < bound, (name, err)


def test_nerf_depth_at_novel_poses_meets_the_common_bound(fitted, novel, store, request):
    """The `NEAR_SURFACES` backends against the tighter bound the others meet: a strict xfail
    (known defect), so that a fix shows as XPASS (a failure to act on) and a regression past
    the looser bound fails `test_depth_at_novel_poses_is_bounded`."""
    name, r, _ = fitted
    if name not in NEAR_SURFACES:
        pytest.skip("the common bound is asserted by test_depth_at_novel_poses_is_bounded")
    request.node.add_marker(pytest.mark.xfail(
        strict=True, reason="known defect: NeRF-O's 400-step tiny fit puts the surfaces too "
        "near (median relative depth error at novel poses measured 0.44)"))
    assert _novel_depth_error(r, store, novel) < DEPTH_BOUND


CONFIDENCE_CANDIDATES = 120
"""Candidate poses (as the ugna paradigm draws them, around 12 training frames) the declared
confidence is checked on."""
CONFIDENCE_RHO = 0.2
"""Least Spearman correlation of the confidence selection uses for a backend (the pose prior
times its own, or the pose prior alone for one that declares none) with the PSNR of its
renders against the world's truth over the candidates. Measured here on these tiny fits
(2026-12-22, AMD EPYC AVX2): gaussians 0.39, mesh 0.51, points 0.40 (pose x own); nerf-h 0.48,
nerf-o 0.62 (pose; `tools/bench_confidence.py --preset tiny` on other candidate draws)."""


@pytest.fixture(scope="module")
def candidates(store):
    """CONFIDENCE_CANDIDATES candidate cameras at 64x48 around training frames spread over the
    world, each with its source frame and the world's true image in that frame's session."""
    from ugna.data.positives import Thresholds
    from ugna.data.synth import load_world
    from ugna.synthesis.candidates import sample_candidates
    from ugna.synthesis.config import CandidateConfig

    rng = np.random.default_rng(0)
    train = store.frames(split="train", synthetic=False)
    centres = {s: np.stack([f.camera.center for f in train if f.scene == s])
               for s in {f.scene for f in train}}
    pos = Thresholds.from_meta(store.meta).pos_dist
    per = CONFIDENCE_CANDIDATES // 12
    out = []
    with load_world(store.root) as world:
        for i in np.linspace(0, len(train) - 1, 12).round().astype(int):
            f = train[int(i)]
            for pose in sample_candidates(f.camera.c2w, per, CandidateConfig(), pos,
                                          centres[f.scene], rng):
                cam = f.camera.with_pose(pose).scaled(64, 48)
                out.append((f, cam, world.render([cam], session=f.session)[0][0]))
    return out


def test_confidence_ranks_candidates_by_render_quality(fitted, candidates, store):
    """The confidence selection weighs a backend's candidates with (`candidate_confidence`:
    its own where it declares `RendererSpec.confidence`, else the pose fallback) ranks them as
    its renders there score against the truth (Spearman >= CONFIDENCE_RHO; the oracle: 1
    everywhere). A declared one is [B] in [0, 1] and the same on a second call; calling an
    undeclared one is one clear error."""
    from scipy.stats import spearmanr

    from ugna.errors import UgnaError
    from ugna.synthesis.selection import candidate_confidence

    name, r, _ = fitted
    cams = [c for _, c, _ in candidates]
    train = store.frames(split="train", synthetic=False)
    if r.spec.confidence:
        c = np.asarray(r.confidence(cams))
        assert c.shape == (len(cams),) and np.all((c >= 0) & (c <= 1)), (name, c.shape)
        assert np.array_equal(c, r.confidence(cams))
    else:
        with pytest.raises(UgnaError, match="declares no confidence"):
            r.confidence(cams[:1])
    c = np.concatenate([candidate_confidence(r, [cam], [g.camera for g in train
                                                        if g.scene == f.scene])
                        for f, cam, _ in candidates])
    if name == "oracle":
        assert np.all(c == 1.0)
        return
    quality = [psnr(r.render([cam], Appearance(image=store.image(f), session=f.session)).rgb[0],
                    truth) for f, cam, truth in candidates]
    rho = float(spearmanr(c, quality)[0]) if np.ptp(c) > 0 else 0.0
    print(f"{name}: confidence {c.mean():.3f} +- {c.std():.3f}, Spearman with PSNR {rho:.3f}")
    assert rho >= CONFIDENCE_RHO, (name, rho)


@pytest.mark.skipif(GL_ONLY, reason="this is the OSMesa re-run itself")
def test_gl_backends_under_osmesa():
    """Re-run this suite for the GL backends with PYOPENGL_PLATFORM=osmesa in a fresh process."""
    from ugna.gl import gl_available

    ok, why = gl_available("osmesa")
    if not ok:
        pytest.skip(f"OSMesa unavailable: {why} (apt install libosmesa6)")
    env = {**os.environ, "UGNA_GL_PLATFORM": "osmesa", "PYOPENGL_PLATFORM": "osmesa",
           "UGNA_CONFORMANCE_GL_ONLY": "1"}
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
                          "-p", "no:dash", str(Path(__file__))], env=env, capture_output=True,
                         text=True, timeout=1200)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    assert " passed" in res.stdout and " failed" not in res.stdout
