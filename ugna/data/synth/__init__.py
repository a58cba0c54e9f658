"""The embedded world: a seeded, procedurally textured street world rendered off-screen.

Owns: `WorldConfig` and its presets (``configs/world/``), the procedural scenes (`layout`,
`textures`, `meshes`), session appearances (`appearance`), camera trajectories and the VPR
organisation (`trajectories`), the kept meshes and their renderer (`world`: `load_world`, used
by the generator *and* the oracle backend), and `generate_world` / `default_world`.
Does not own: the frame store, positives (`ugna.data.positives`), renderer backends.

Organisation (default sessions; every scene has all of them):

==============  =====  ========  ===========================================================
session         split  role      trajectory
==============  =====  ========  ===========================================================
train-db        train  database  forward lane, looking ahead (small jitter)
train-query     train  query     forward, other lighting/transients, other positions
val-db/-query   val    db/query  as train, two more sessions
test-db         test   database  stations looking forward, +-45 deg and reversed
test-aligned    test   query     forward (same capture run as test-shifted)
test-shifted    test   query     cycles reversed / yawed 30-60 deg / offset 2-3.5 m
==============  =====  ========  ===========================================================

Frame names are ``<scene>/<session>/<index:04d>-<kind>.png`` with kind forward | yawed |
reversed | offset; the store meta's ``viewpoint_groups`` maps ``aligned`` / ``shifted`` to their
test query sessions. Importing this package loads neither pyrender nor OpenGL.
"""
from ugna.data.synth.config import SessionSpec, WorldConfig, load_world_config
from ugna.data.synth.generate import default_world, generate_world, plan_world
from ugna.data.synth.trajectories import KINDS
from ugna.data.synth.world import World, load_world


def viewpoint_kind(frame) -> str:
    """forward | yawed | reversed | offset, from a world frame's name."""
    stem = frame.name.rsplit("/", 1)[-1].rsplit(".", 1)[0]
    kind = stem.rsplit("-", 1)[-1]
    if kind not in KINDS:
        raise ValueError(f"{frame.name!r} is not an embedded-world frame name")
    return kind


__all__ = ["WorldConfig", "SessionSpec", "load_world_config", "generate_world", "default_world",
           "plan_world", "load_world", "World", "viewpoint_kind", "KINDS"]
