"""Shared fixtures: one tiny embedded world per test session, generated once."""
import os
from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

EMULATED_BF16_TIMEOUT_SCALE = 4
"""With ``UGNA_PRECISION=bf16`` forced on a CPU without native bf16 (`cpu_bf16` false), every
test's timeout is this many times longer: the NeRF fits then run emulated bf16, several times
slower than fp32 (RESULTS.md, "Tests that hold on either arithmetic"). The suite is run that
way to check that its comparisons hold on the other arithmetic, not to time it."""


REQUIRE_BACKENDS = os.environ.get("UGNA_REQUIRE_BACKENDS") == "1"
"""Set by `tools/test.sh` (so in CI): a built-in backend that cannot run here fails the suite
instead of skipping its tests, so that a broken install of pyrender, open3d or pycolmap is not
a green run. Optional extras (gsplat, CUDA) still skip."""


def skip_unless_available(name: str, module: bool = False) -> None:
    """Skip (or, under `REQUIRE_BACKENDS`, fail) when renderer `name` cannot run here."""
    from ugna.render import availability, get_renderer

    ok, why = availability(get_renderer(name))
    if ok:
        return
    if REQUIRE_BACKENDS:
        pytest.fail(f"renderer {name} cannot run here: {why} (UGNA_REQUIRE_BACKENDS=1: every "
                    "built-in backend is required; run tools/setup.sh)", pytrace=False)
    pytest.skip(f"{name} cannot run here: {why}", allow_module_level=module)


def _bf16_emulated() -> bool:
    """``UGNA_PRECISION=bf16`` on a CPU without native bf16 (`backends.nerf.fields.cpu_bf16`)."""
    if os.environ.get("UGNA_PRECISION", "").strip().lower() != "bf16":
        return False
    from backends.nerf.fields import cpu_bf16

    return not cpu_bf16()


def pytest_collection_modifyitems(config, items):
    if not _bf16_emulated():
        return
    base = float(config.getini("timeout") or 0)
    for item in items:
        mark = item.get_closest_marker("timeout")
        seconds = float(mark.args[0]) if mark and mark.args else base
        if seconds > 0:
            item.add_marker(pytest.mark.timeout(seconds * EMULATED_BF16_TIMEOUT_SCALE),
                            append=False)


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
    from ugna.run.session import start_run
    from ugna.synthesis.paradigms import Regular

    out = tmp_path_factory.mktemp("finished") / "run"
    cfg = resolve_config("mixvpr", "tiny", overrides={"data": str(tiny_world), "paradigm": "regular",
                                                      "train": {"epochs": 1}})
    start_run(cfg, out, Regular(), progress=False)
    return out


@pytest.fixture(scope="session")
def tiny_cache(tmp_path_factory) -> Path:
    """A renderer cache (``UGNA_CACHE``) for the session: the renderer conformance suite saves
    its tiny fits of the tiny world where `ugna train` would look for them
    (`tiny_fit_dir`), so later tests that train with those renderers copy it and skip the fits."""
    return tmp_path_factory.mktemp("tiny-cache")


def tiny_fit_dir(cache: Path, world: Path, name: str) -> Path:
    """Where a run on `world` with renderer `name`'s tiny preset finds its fit under `cache`
    (the layout of `ugna.run.pipeline.renderer_cache_dir`)."""
    import hashlib

    key = hashlib.sha256(str(Path(world).resolve()).encode()).hexdigest()[:12]
    return Path(cache) / "renderers" / key / f"{name}-tiny"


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
