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
