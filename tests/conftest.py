"""Shared fixtures: one tiny embedded world per test session, generated once."""
from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory) -> Path:
    """Path of a `tiny` embedded world (seed 0), generated once per test session."""
    from ugna.data.synth import generate_world

    out = tmp_path_factory.mktemp("world") / "tiny"
    generate_world(out, preset="tiny", seed=0, progress=False).close()
    return out


@pytest.fixture(scope="session")
def finished_run(tiny_world, tmp_path_factory) -> Path:
    """A finished 1-epoch `regular` run on the tiny world (read it; copy it to change it)."""
    from ugna.run.config import resolve_config
    from ugna.run.loop import start_run
    from ugna.synthesis.paradigms import Regular

    out = tmp_path_factory.mktemp("finished") / "run"
    cfg = resolve_config("mixvpr", "tiny", overrides={"data": str(tiny_world), "paradigm": "regular",
                                                      "train": {"epochs": 1}})
    start_run(cfg, out, Regular(), progress=False)
    return out


@pytest.fixture(scope="session")
def tiny_store(tiny_world):
    """The tiny world's frame store, open for the session (read only)."""
    from ugna.data.store import FrameStore

    with FrameStore.open(tiny_world) as s:
        yield s


@pytest.fixture(scope="session")
def tiny_scene(tiny_world):
    """The tiny world's ground-truth scene (`ugna.data.synth.load_world`)."""
    from ugna.data.synth import load_world

    with load_world(tiny_world) as w:
        yield w
