"""Headless GL: platform choice, clear errors, both platforms, camera axes, light imports."""
from __future__ import annotations

import ctypes.util
import subprocess
import sys
from pathlib import Path

import pytest

from ugna import gl
from ugna.errors import UgnaError

ROOT = Path(__file__).resolve().parents[1]
SYSTEM_LIB = {"egl": "EGL", "osmesa": "OSMesa"}


def _run(code: str, **env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          timeout=120, env={"PATH": "/usr/bin:/bin", **env})


def test_unknown_platform_gives_one_clear_message(monkeypatch):
    with pytest.raises(UgnaError) as e:
        gl.ensure_gl_platform("vulkan")
    msg = str(e.value)
    assert "'vulkan'" in msg and "UGNA_GL_PLATFORM" in msg and "PYOPENGL_PLATFORM" in msg
    assert "egl" in msg and "osmesa" in msg
    monkeypatch.setenv("UGNA_GL_PLATFORM", "glx")
    with pytest.raises(UgnaError, match=r"\$UGNA_GL_PLATFORM"):
        gl.resolve_gl_platform()
    ok, why = gl.gl_available("vulkan")
    assert not ok and "unknown GL platform" in why


def test_platform_resolution_order(monkeypatch):
    monkeypatch.delenv("UGNA_GL_PLATFORM", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    assert gl.resolve_gl_platform() == "egl"
    monkeypatch.setenv("PYOPENGL_PLATFORM", "osmesa")
    assert gl.resolve_gl_platform() == "osmesa"
    monkeypatch.setenv("UGNA_GL_PLATFORM", "egl")
    assert gl.resolve_gl_platform() == "egl"
    assert gl.resolve_gl_platform("osmesa") == "osmesa"


@pytest.mark.parametrize("raw", [
    AttributeError("'NoneType' object has no attribute 'glGetError'"),
    AttributeError("'NoneType' object has no attribute 'eglGetCurrentContext'"),
    ValueError("Invalid device ID (0)"),
    RuntimeError("MESA-LOADER: failed to open swrast ... EGL_NOT_INITIALIZED"),
    ImportError("libOSMesa.so.8: cannot open shared object file"),
])
def test_raw_gl_failures_become_one_message(raw):
    msg = str(gl._gl_error("egl", raw))
    assert "PYOPENGL_PLATFORM=egl" in msg and "UGNA_GL_PLATFORM=osmesa" in msg
    assert gl.APT_PACKAGES["egl"] in msg and gl.APT_PACKAGES["osmesa"] in msg
    assert gl._is_gl_failure(raw)
    assert not gl._is_gl_failure(TypeError("bad argument"))


def test_renderer_creation_failure_is_translated():
    code = ("from ugna import gl\n"
            "pyrender = gl.import_pyrender()\n"
            "def boom(*a, **k): raise AttributeError(\"'NoneType' object has no attribute 'glGetError'\")\n"
            "import pyrender.platforms.egl as egl\negl.EGLPlatform.init_context = boom\n"
            "try:\n    gl.offscreen_renderer(8, 8)\nexcept gl.GLUnavailableError as e:\n    print(e)\n")
    res = _run(code, UGNA_GL_PLATFORM="egl")
    assert res.returncode == 0, res.stderr
    assert "apt-get install libegl1" in res.stdout and "PYOPENGL_PLATFORM=egl" in res.stdout


def test_switching_platform_after_opengl_import_is_refused():
    code = ("from ugna import gl\ngl.import_pyrender('egl')\n"
            "try:\n    gl.ensure_gl_platform('osmesa')\nexcept gl.UgnaError as e:\n    print(e)\n")
    res = _run(code)
    assert res.returncode == 0, res.stderr
    assert "already loaded" in res.stdout and "'egl'" in res.stdout


@pytest.mark.parametrize("platform", gl.PLATFORMS)
def test_gl_available_on_both_platforms(platform):
    if ctypes.util.find_library(SYSTEM_LIB[platform]) is None:
        pytest.skip(f"lib{SYSTEM_LIB[platform]} is not installed (apt-get install {gl.APT_PACKAGES[platform]})")
    ok, why = gl.gl_available(platform)
    assert ok, why


_PROJECTION_CHECK = """
import numpy as np
from ugna.cameras import Camera, intrinsics_matrix, look_at
from ugna.gl import import_pyrender, offscreen, pyrender_camera
pr = import_pyrender()
W, H = 160, 120
K = intrinsics_matrix(110.0, 112.0, (W - 1) / 2 + 7.3, (H - 1) / 2 - 4.1)
cam = Camera(look_at([0.3, -0.2, 1.5], [10, 1, 2.0]), K, W, H)
P = np.array([8.0, 1.9, 2.6])                      # the world point we place
x, y = cam.c2w[:3, 0] * 0.3, cam.c2w[:3, 1] * 0.3  # a square around it, parallel to the image
pts = np.array([P - x - y, P + x - y, P + x + y, P - x + y], np.float32)
mat = pr.MetallicRoughnessMaterial(baseColorFactor=[1.0, 1.0, 1.0, 1.0], doubleSided=True)
scene = pr.Scene(bg_color=[0, 0, 0, 1], ambient_light=[1.0, 1.0, 1.0])
scene.add(pr.Mesh([pr.Primitive(positions=pts, indices=np.array([[0, 1, 2], [0, 2, 3]], np.uint32), material=mat)]))
camera, pose = pyrender_camera(cam)
scene.add(camera, pose=pose)
with offscreen(W, H) as r:
    color, depth = r.render(scene, flags=pr.RenderFlags.FLAT)
m = color[..., 0].astype(float)
v, u = np.mgrid[0:H, 0:W]
uv, z = cam.project(P[None])
print((m * u).sum() / m.sum() - uv[0, 0], (m * v).sum() / m.sum() - uv[0, 1])
"""


@pytest.mark.parametrize("platform", gl.PLATFORMS)
def test_a_placed_point_renders_where_camera_project_puts_it(platform):
    ok, why = gl.gl_available(platform)
    if not ok:
        pytest.skip(f"{platform} unavailable: {why}")
    res = _run(_PROJECTION_CHECK, UGNA_GL_PLATFORM=platform)
    assert res.returncode == 0, res.stderr
    du, dv = map(float, res.stdout.split())
    assert abs(du) < 0.25 and abs(dv) < 0.25  # a half-pixel convention slip gives ~0.5


def test_importing_ugna_loads_no_gl_no_pyrender_no_torch():
    code = ("import sys\nimport ugna, ugna.data, ugna.data.synth, ugna.gl, ugna.presets, ugna.cameras\n"
            "bad = [m for m in ('pyrender', 'OpenGL', 'torch', 'trimesh') if m in sys.modules]\n"
            "print(','.join(bad))\n")
    res = _run(code)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == ""


def test_depth_sample_offset_is_a_fraction_of_a_pixel():
    code = ("import numpy as np\nfrom ugna.gl import import_pyrender, offscreen, depth_sample_offset\n"
            "pr = import_pyrender()\nscene = pr.Scene()\n"
            "scene.add(pr.IntrinsicsCamera(10, 10, 5, 5), pose=np.eye(4))\n"
            "with offscreen(16, 16) as r:\n    r.render(scene)\n    print(*depth_sample_offset(r))\n")
    res = _run(code)
    assert res.returncode == 0, res.stderr
    du, dv = map(float, res.stdout.split())
    assert abs(du) < 0.5 and abs(dv) < 0.5


_COLLECTED_MID_DRAW = """
import gc
import numpy as np
from ugna.cameras import Camera, intrinsics_matrix, look_at
from ugna.gl import import_pyrender, offscreen_renderer, pyrender_camera
pr = import_pyrender()
cam = Camera(look_at([0, 0, 1.5], [10, 0, 1.5]), intrinsics_matrix(40, 40, 15.5, 11.5), 32, 24)
pts = np.array([[8, -1, 0.5], [8, 1, 0.5], [8, 1, 2.5], [8, -1, 2.5]], np.float32)
scene = pr.Scene(bg_color=[0, 0, 0, 1], ambient_light=[1.0, 1.0, 1.0])
mat = pr.MetallicRoughnessMaterial(baseColorFactor=[1.0, 1.0, 1.0, 1.0], doubleSided=True)
scene.add(pr.Mesh([pr.Primitive(positions=pts, indices=np.array([[0, 1, 2], [0, 2, 3]], np.uint32),
                                material=mat)]))
camera, pose = pyrender_camera(cam)
scene.add(camera, pose=pose)
keep = offscreen_renderer(32, 24)
inner = keep._renderer.render
holder = []


def collected_in_the_middle(*args, **kwargs):  # runs after keep's context is made current
    holder.clear()  # the last reference to a renderer in a cycle: only the collector frees it
    gc.set_threshold(1)
    junk = [[] for _ in range(100)]  # allocations: the automatic collector would run here
    gc.set_threshold(700)
    return inner(*args, **kwargs)


keep._renderer.render = collected_in_the_middle
drawn = 0
for _ in range(5):
    other = offscreen_renderer(32, 24)
    other.cycle = other
    holder.append(other)
    del other
    color, depth = keep.render(scene, flags=pr.RenderFlags.FLAT)
    drawn += int((depth > 0).sum() > 0)
    gc.collect()  # between draws: the renderer dropped above is freed here at the latest
print(drawn)
"""


@pytest.mark.parametrize("platform", gl.PLATFORMS)
def test_a_renderer_collected_during_another_ones_draw_does_not_break_it(platform):
    """A renderer dropped in a reference cycle is freed by the garbage collector whenever it
    runs; its ``__del__`` releases its GL context and leaves none current. Renders pause the
    collector, so such a release cannot land in the middle of another renderer's draw
    (the suite once failed with "Attempt to retrieve context when no valid context")."""
    ok, why = gl.gl_available(platform)
    if not ok:
        pytest.skip(f"{platform} unavailable: {why}")
    res = _run(_COLLECTED_MID_DRAW, UGNA_GL_PLATFORM=platform)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split()[-1] == "5"
