"""Under `tools/test.sh` (CI) a built-in backend that cannot run fails the suite; elsewhere its
tests skip (`conftest.skip_unless_available`)."""
import pytest

import conftest

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run


def test_a_missing_backend_fails_when_required_and_skips_otherwise(monkeypatch):
    import ugna.render

    monkeypatch.setattr(ugna.render, "availability",
                        lambda cls: (False, "missing Python package(s): open3d"))
    monkeypatch.setattr(conftest, "REQUIRE_BACKENDS", True)
    with pytest.raises(pytest.fail.Exception, match="open3d.*every built-in backend is required"):
        conftest.skip_unless_available("mesh")
    monkeypatch.setattr(conftest, "REQUIRE_BACKENDS", False)
    with pytest.raises(pytest.skip.Exception, match="mesh cannot run here"):
        conftest.skip_unless_available("mesh")
    monkeypatch.undo()
    conftest.skip_unless_available("mesh")  # installed here: neither
