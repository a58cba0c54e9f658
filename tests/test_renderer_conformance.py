"""One conformance suite over the renderer registry (timm-style): every registered backend, at
its `tiny` preset, on a tiny embedded world. GL backends run here under the process's platform
(EGL by default) and again under OSMesa in a subprocess (`test_gl_backends_under_osmesa`)."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ugna.data.store import FrameStore
from ugna.metrics import psnr
from ugna.render import (Appearance, availability, create_renderer, get_renderer, load_fitted,
                         renderer_names, save_fitted)

GL_ONLY = os.environ.get("UGNA_CONFORMANCE_GL_ONLY") == "1"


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
def fitted(request, store, tmp_path_factory):
    name = request.param
    ok, why = availability(get_renderer(name))
    if not ok:
        pytest.skip(f"{name} cannot run here: {why}")
    out = tmp_path_factory.mktemp(f"fit-{name}")
    r = _fit(name, store, out)
    save_fitted(r, out, {"data": str(store.root), "preset": "tiny"})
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
    assert {"oracle"} <= set(renderer_names())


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


def test_camera_convention_against_ground_truth(fitted, heldout, store):
    """The render at a held-out pose matches the ground truth better than an axis mix-up
    (a y flip is what an OpenCV/OpenGL confusion looks like; an x flip a handedness error), and
    the geometry lands at the right pixels: depth agrees with the world's true depth where
    both see something."""
    from ugna.data.synth import load_world

    name, r, _ = fitted
    scores = []  # (as rendered, y-flipped, x-flipped) PSNR per held-out view
    for f in heldout:
        gt = store.image(f)
        pred = r.render([f.camera], Appearance(image=gt, session=f.session)).rgb[0]
        scores.append((psnr(pred, gt), psnr(pred[::-1], gt), psnr(pred[:, ::-1], gt)))
    good, y_flip, x_flip = np.mean(scores, axis=0)
    # streets are nearly left-right symmetric, so the x flip gets no margin (and is judged over
    # both views: one blurry render of a symmetric street can tie with its mirror image); the
    # depth check below is what pins the geometry to the right pixels
    assert good > y_flip + 0.5 and good > x_flip, scores
    frame = heldout[0]
    cam = frame.camera
    out = r.render([cam], Appearance(image=store.image(frame), session=frame.session))
    if name in ("nerf-o", "nerf-h"):  # issue 4 stays open on this
        pytest.xfail("known defect: the NeRFs' 400-step tiny fits put the surfaces too near "
                     "(median relative depth error measured 0.38 nerf-o / 0.51 nerf-h on the tiny "
                     "world, limit 0.25); their flip checks above pass")
    if out.depth is not None:
        with load_world(store.root) as world:
            _, true_depth = world.render([cam], session=frame.session)
        both = (out.depth[0] > 0) & (true_depth[0] > 0)
        rel = np.abs(out.depth[0][both] - true_depth[0][both]) / true_depth[0][both]
        assert both.mean() > 0.2 and np.median(rel) < 0.25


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
