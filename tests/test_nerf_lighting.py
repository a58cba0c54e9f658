"""NeRF-H under a lighting its fit never saw (`NerfHRenderer.unseen_match`): the appearance
image of an unseen session takes the code of the training frame it resembles most, and the
render is moved to the image's lighting (`backends.common.lighting`). Seen sessions keep
DFNet's histogram code. One tiny fit on the tiny world (a few seconds)."""
import numpy as np
import pytest

from ugna.render import Appearance, create_renderer, load_fitted, renderer_config, save_fitted


@pytest.fixture(scope="module")
def fitted(tiny_store, tmp_path_factory):
    cfg = renderer_config("nerf-h", "tiny", {"iterations": 150})
    r = create_renderer("nerf-h", cfg)
    r.fit(tiny_store.frames(split="train", synthetic=False), tiny_store,
          tmp_path_factory.mktemp("nerfh-lighting"), progress=False)
    return r


def _relit(image, gain, offset):
    return np.clip(image.astype(np.float32) * gain + offset, 0, 255).round().astype(np.uint8)


def test_an_unseen_session_takes_the_matched_frames_code_and_the_images_lighting(fitted, tiny_store):
    """A training frame relit (new gains and offsets: a session the fit has no frames of) is
    matched to a training frame of the same place (itself, or its twin of the other training
    session); the render equals the render in that frame's appearance moved by the lighting
    transfer (what that gains on real fits: RESULTS.md)."""
    frame = tiny_store.frames(split="train", synthetic=False)[5]
    scene = fitted._scene_for(frame.camera)
    group = [f for f in tiny_store.frames(split="train", synthetic=False) if f.scene == scene.name]
    relit = _relit(tiny_store.image(frame), np.array([0.6, 0.8, 1.2]), np.array([25.0, 0.0, -10.0]))
    unseen = Appearance(image=relit, session="an-evening-never-fitted")
    k = fitted.unseen_match(scene, unseen)
    twin = group[k]
    assert np.linalg.norm(twin.camera.center - frame.camera.center) < 3.0
    matched = fitted.render([frame.camera], Appearance(image=tiny_store.image(twin),
                                                       session=twin.session)).rgb[0]
    got = fitted.render([frame.camera], unseen).rgb[0]
    assert np.array_equal(got, scene.frames.lighting.transfer(matched, relit, k))
    assert not np.array_equal(got, matched), "the lighting was not carried"


def test_a_seen_session_keeps_the_histogram_code(fitted, tiny_store):
    frame = tiny_store.frames(split="train", synthetic=False)[5]
    scene = fitted._scene_for(frame.camera)
    seen = Appearance(image=tiny_store.image(frame), session=frame.session)
    assert fitted.unseen_match(scene, seen) is None
    assert fitted.unseen_match(scene, None) is None
    assert fitted.unseen_match(scene, Appearance(session="an-evening-never-fitted")) is None


def test_save_and_load_keep_what_unseen_sessions_need(fitted, tiny_store, tmp_path):
    frame = tiny_store.frames(split="test", synthetic=False)[0]
    app = Appearance(image=tiny_store.image(frame), session="an-evening-never-fitted")
    save_fitted(fitted, tmp_path, {})
    loaded = load_fitted(tmp_path)
    assert all(s.frames is not None for s in loaded._scenes.values())
    assert np.array_equal(fitted.render([frame.camera], app).rgb,
                          loaded.render([frame.camera], app).rgb)
