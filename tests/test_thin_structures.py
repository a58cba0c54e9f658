"""Known answers for depth on thin structures at novel poses: the `thin` world (the tiny world
plus railings of 5 cm bars and 15 cm columns on its pavements) against the same world without
them (`tiny`, same seed: the thin props have their own random stream, so nothing else moves).

Pixels where the thin world is nearer than the plain one are the thin structures' pixels; a
reconstruction that smears or drops them puts the facade behind there instead.
"""
import numpy as np
import pytest

from conftest import skip_unless_available
from ugna.render import create_renderer

for _name in ("mesh", "points"):
    skip_unless_available(_name, module=True)

DEPTH_TOL = 0.1
"""A rendered depth within this fraction of the true one counts as right."""
THIN_RIGHT_MIN = {"mesh": 0.25, "points": 0.25}
"""Least share of the thin structures' pixels with the right depth, at the default preset
(measured 0.32 mesh, 0.35 points on this world; the `small` preset gets 0.13 / 0.23)."""


@pytest.fixture(scope="module")
def thin_world(tmp_path_factory):
    from ugna.data.synth import generate_world

    out = tmp_path_factory.mktemp("thin") / "thin"
    generate_world(out, preset="thin", seed=0, progress=False).close()
    return out


def _novel(camera, shift=1.0, yaw_deg=15.0):
    """`camera` moved `shift` m to its right and turned `yaw_deg` about the world up (z)."""
    c2w = camera.c2w.copy()
    a = np.deg2rad(yaw_deg)
    rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    c2w[:3, :3] = rz @ c2w[:3, :3]
    c2w[:3, 3] = c2w[:3, 3] + shift * camera.c2w[:3, 0]
    return camera.with_pose(c2w)


@pytest.fixture(scope="module")
def thin_views(thin_world, tiny_world):
    """Novel cameras (every other training camera, shifted and turned) with the true depth of
    the thin world and the mask of the thin structures' pixels."""
    from ugna.data.store import FrameStore
    from ugna.data.synth import load_world

    with FrameStore.open(thin_world) as store, load_world(thin_world) as thin, \
            load_world(tiny_world) as plain:
        train = store.frames(split="train", synthetic=False)
        cams = [_novel(f.camera) for f in train[::2]]
        views = []
        for cam in cams:
            t, p = thin.render([cam])[1][0], plain.render([cam])[1][0]
            views.append((cam, t, (t > 0) & ((p == 0) | (t < 0.95 * p))))
    assert sum(m.sum() for _, _, m in views) > 300, "the thin structures are not in view"
    return views


@pytest.mark.parametrize("name", ["mesh", "points"])
def test_thin_structures_keep_their_depth_at_novel_poses(name, thin_world, thin_views, tmp_path):
    from ugna.data.store import FrameStore

    r = create_renderer(name)
    with FrameStore.open(thin_world) as store:
        r.fit(None, store, tmp_path, progress=False)
    right = total = 0
    for cam, true, mask in thin_views:
        d = r.render([cam]).depth[0]
        right += int(((np.abs(d - true) <= DEPTH_TOL * true) & mask).sum())
        total += int(mask.sum())
    share = right / total
    print(f"{name}: {share:.3f} of {total} thin-structure pixels within {DEPTH_TOL:.0%}")
    assert share >= THIN_RIGHT_MIN[name], (name, share)
