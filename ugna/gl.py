"""Headless OpenGL for pyrender: platform choice, clear errors, per-process contexts.

Owns: choosing ``PYOPENGL_PLATFORM`` (``egl`` or ``osmesa``) before OpenGL is imported,
importing pyrender, creating / releasing ``pyrender.OffscreenRenderer`` objects with one clear
error message when the system GL libraries are missing, a subprocess probe
(`gl_available`) and the conversion of a `Camera` into a pyrender camera + pose.
Does not own: scenes, meshes or any renderer backend.

Platform resolution order (`ensure_gl_platform`): explicit argument, else ``$UGNA_GL_PLATFORM``,
else an already-set ``$PYOPENGL_PLATFORM``, else ``egl``. A process can use only one platform:
PyOpenGL binds it on first import, so asking for another one afterwards is an error.

GL contexts belong to one process (and thread): create renderers *inside* worker processes,
never before a ``fork``, and release them with ``renderer.delete()`` / `release_renderer` (or
use `offscreen`). Make every renderer through `offscreen_renderer`: pyrender's own ``delete``
under EGL breaks every other renderer of the process (see `release_renderer`).
Nothing here is imported by ``import ugna``; pyrender/OpenGL load only when a function runs.
"""
from __future__ import annotations

import os
import subprocess
import sys
import weakref
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

from ugna.errors import UgnaError

if TYPE_CHECKING:  # pragma: no cover
    from ugna.cameras import Camera

PLATFORMS: tuple[str, ...] = ("egl", "osmesa")
ENV_VAR = "UGNA_GL_PLATFORM"
PYOPENGL_VAR = "PYOPENGL_PLATFORM"
APT_PACKAGES = {
    "egl": "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libgl1",
    "osmesa": "libosmesa6",
}
# Substrings of the raw failures pyrender/PyOpenGL raise when the GL stack is missing or broken.
_GL_FAILURE_MARKERS = (
    "NoSuchDisplayException", "Cannot connect to", "glGetError", "eglGetCurrentContext",
    "Invalid device ID", "failed to open swrast", "EGL_NOT_INITIALIZED", "EGL_", "OSMesa",
    "libGL", "libEGL", "libOSMesa", "Unable to load", "GLError", "GLXPlatform",
)


class GLUnavailableError(UgnaError):
    """Off-screen OpenGL rendering cannot start on this machine with the chosen platform."""


def _loaded_platform() -> str | None:
    """Name of the platform PyOpenGL already bound in this process (None if not yet bound)."""
    mod = sys.modules.get("OpenGL.platform")
    plat = getattr(mod, "PLATFORM", None) if mod is not None else None
    if plat is None:
        return None
    name = type(plat).__module__.rsplit(".", 1)[-1]  # OpenGL.platform.egl -> egl
    return {"glx": "glx (X11)"}.get(name, name)


def resolve_gl_platform(platform: str | None = None) -> str:
    """The platform `ensure_gl_platform` would pick, validated; sets nothing."""
    choice = platform or os.environ.get(ENV_VAR) or os.environ.get(PYOPENGL_VAR) or "egl"
    choice = choice.strip().lower()
    if choice not in PLATFORMS:
        source = ("argument" if platform else f"${ENV_VAR}" if os.environ.get(ENV_VAR)
                  else f"${PYOPENGL_VAR}")
        raise UgnaError(f"unknown GL platform {choice!r} (from {source}); choose one of "
                        f"{', '.join(PLATFORMS)} via {ENV_VAR} or {PYOPENGL_VAR}")
    return choice


def ensure_gl_platform(platform: str | None = None) -> str:
    """Fix ``PYOPENGL_PLATFORM`` for this process before OpenGL is imported; returns it.

    Raises `UgnaError` for an unknown platform, or when PyOpenGL was already imported with a
    different one (a process cannot switch; use `gl_available` or a subprocess instead).
    """
    choice = resolve_gl_platform(platform)
    loaded = _loaded_platform()
    if loaded is not None and loaded != choice:
        raise UgnaError(f"OpenGL is already loaded in this process with platform {loaded!r}; "
                        f"cannot switch to {choice!r}. Set {ENV_VAR}={choice} before starting "
                        "Python, or render in a separate process")
    os.environ[PYOPENGL_VAR] = choice
    return choice


def _gl_error(platform: str, raw: BaseException) -> GLUnavailableError:
    other = "osmesa" if platform == "egl" else "egl"
    return GLUnavailableError(
        f"off-screen OpenGL rendering failed with {PYOPENGL_VAR}={platform} "
        f"({type(raw).__name__}: {str(raw).strip() or 'no message'}). Install the system "
        f"libraries: `apt-get install {APT_PACKAGES[platform]}`, or try the other platform: "
        f"{ENV_VAR}={other} (needs {APT_PACKAGES[other]})")


def _is_gl_failure(e: BaseException) -> bool:
    text = f"{type(e).__name__}: {e}"
    return isinstance(e, (ImportError, OSError)) or any(m in text for m in _GL_FAILURE_MARKERS)


def import_pyrender(platform: str | None = None):
    """Return the ``pyrender`` module, imported under the chosen platform."""
    choice = ensure_gl_platform(platform)
    try:
        import pyrender
    except Exception as e:  # missing libGL/libEGL/libOSMesa surface here
        if _is_gl_failure(e):
            raise _gl_error(choice, e) from e
        raise
    return pyrender


_LIVE: "weakref.WeakSet" = weakref.WeakSet()  # renderers made here and not yet released


def offscreen_renderer(width: int, height: int, platform: str | None = None):
    """A new ``pyrender.OffscreenRenderer`` (width x height px); free it with `release_renderer`.

    Create it in the process that renders (never before a fork). Raw GL/EGL/OSMesa failures
    become one `GLUnavailableError` naming the platform variable and the packages to install.
    """
    pyrender = import_pyrender(platform)
    choice = os.environ[PYOPENGL_VAR]
    try:
        renderer = _renderer_class(pyrender)(int(width), int(height))
    except Exception as e:
        if _is_gl_failure(e):
            raise _gl_error(choice, e) from e
        raise
    _LIVE.add(renderer)
    return renderer


_RENDERER_CLASS: list = []


def _renderer_class(pyrender):
    """``pyrender.OffscreenRenderer`` whose ``delete()`` is `release_renderer` (made once)."""
    if not _RENDERER_CLASS:
        class OffscreenRenderer(pyrender.OffscreenRenderer):
            """pyrender's off-screen renderer; ``delete()`` spares the other renderers' EGL
            display, and ``render()`` runs with the garbage collector paused: a renderer
            collected meanwhile would release its context from ``__del__`` and leave none
            current in the middle of this draw ("no valid context")."""

            def delete(self):
                release_renderer(self)

            def render(self, *args, **kwargs):
                import gc

                paused = gc.isenabled()
                gc.disable()
                try:
                    return super().render(*args, **kwargs)
                finally:
                    if paused:
                        gc.enable()

        _RENDERER_CLASS.append(OffscreenRenderer)
    return _RENDERER_CLASS[0]


def release_renderer(renderer) -> None:
    """Free a renderer's GL context and buffers (idempotent).

    pyrender's own EGL ``delete`` calls ``eglTerminate`` on the display that every EGL renderer
    of the process shares, which breaks all the others (``EGL_BAD_DISPLAY``). Here, while other
    renderers from `offscreen_renderer` are alive, only this one's context is destroyed; the
    last one terminates the display as pyrender does. Renderers from `offscreen_renderer` call
    this from their ``delete()``, so either spelling is safe for them.
    """
    platform = getattr(renderer, "_platform", None)
    _LIVE.discard(renderer)
    if platform is None:
        return
    display = getattr(platform, "_egl_display", None)
    if display is None or not any(r._platform is not None for r in _LIVE):
        type(renderer).__mro__[1].delete(renderer)  # pyrender's own delete (terminates the display)
        return
    from OpenGL import EGL

    platform.make_current()
    renderer._renderer.delete()
    EGL.eglMakeCurrent(display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT)
    if platform._egl_context is not None:
        EGL.eglDestroyContext(display, platform._egl_context)
    platform._egl_context = platform._egl_display = None
    renderer._renderer = renderer._platform = None


@contextmanager
def offscreen(width: int, height: int, platform: str | None = None) -> Iterator:
    """Context manager around `offscreen_renderer` that always releases the GL context."""
    renderer = offscreen_renderer(width, height, platform)
    try:
        yield renderer
    finally:
        release_renderer(renderer)


def depth_sample_offset(renderer) -> tuple[float, float]:
    """Offset (du, dv) in image pixels (v down) of the depth pyrender reads back, from each pixel centre.

    pyrender draws into a 4x multisampled framebuffer and resolves depth with a nearest blit,
    which keeps sample 0 (Mesa), not the pixel centre: on a slanted surface the raw depth map
    is off by a fraction of a pixel. Queried from the GL context of `renderer` (an
    ``OffscreenRenderer`` that has rendered once); (0, 0) without multisampling.
    """
    from OpenGL import GL

    fb = getattr(getattr(renderer, "_renderer", None), "_main_fb_ms", None)
    if not fb:
        return 0.0, 0.0
    renderer._platform.make_current()
    GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, fb)
    try:
        if GL.glGetIntegerv(GL.GL_SAMPLES) <= 1:
            return 0.0, 0.0
        sx, sy = GL.glGetMultisamplefv(GL.GL_SAMPLE_POSITION, 0)  # GL: from bottom-left, y up
    finally:
        GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, 0)
    return float(sx) - 0.5, 0.5 - float(sy)


def pyrender_intrinsics(camera: "Camera", sample_offset: tuple[float, float] = (0.0, 0.0)
                        ) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) for ``pyrender.IntrinsicsCamera`` from a `Camera`.

    `Camera.K` puts pixel centres at integer coordinates (OpenCV); pyrender's projection puts
    them at +0.5 (GL window coordinates), hence the half-pixel shift of cx and cy. Pass
    `depth_sample_offset(renderer)` as `sample_offset` for a depth pass whose read-back samples
    land exactly on the pixel centres of `camera`.
    """
    du, dv = sample_offset
    return camera.fx, camera.fy, camera.cx + 0.5 + du, camera.cy + 0.5 + dv


def pyrender_camera(camera: "Camera", znear: float = 0.05, zfar: float = 1000.0):
    """`Camera` -> (``pyrender.IntrinsicsCamera``, 4x4 OpenGL camera-to-world pose)."""
    pyrender = import_pyrender()
    fx, fy, cx, cy = pyrender_intrinsics(camera)
    return pyrender.IntrinsicsCamera(fx, fy, cx, cy, znear=znear, zfar=zfar), camera.to_opengl()


_PROBE = """
import numpy as np
from ugna.gl import offscreen, import_pyrender
pr = import_pyrender()
scene = pr.Scene(bg_color=[0, 0, 0, 1], ambient_light=[1, 1, 1])
tri = pr.Primitive(positions=np.array([[-1, -1, -2], [1, -1, -2], [0, 1, -2]], np.float32),
                   material=pr.MetallicRoughnessMaterial(baseColorFactor=[1.0, 1.0, 1.0, 1.0]))
scene.add(pr.Mesh([tri]))
scene.add(pr.IntrinsicsCamera(16, 16, 8, 8, znear=0.1, zfar=10), pose=np.eye(4))
with offscreen(16, 16) as r:
    color, depth = r.render(scene)
    from OpenGL.GL import glGetString, GL_RENDERER
    name = glGetString(GL_RENDERER).decode(errors="replace")
assert color.max() > 0 and depth.max() > 0, "rendered an empty image"
print("OK", name)
"""


@lru_cache(maxsize=None)
def gl_available(platform: str, timeout: float = 60.0) -> tuple[bool, str]:
    """Whether off-screen rendering works with `platform`, tested in a fresh subprocess.

    Returns ``(True, "<GL renderer name>")`` or ``(False, reason)``; never raises. A subprocess
    because a process can bind only one GL platform. Cached per platform for this process.
    """
    try:
        choice = resolve_gl_platform(platform)
    except UgnaError as e:
        return False, str(e)
    env = {**os.environ, ENV_VAR: choice, PYOPENGL_VAR: choice}
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                             text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, f"{PYOPENGL_VAR}={choice}: the GL probe timed out after {timeout:.0f} s"
    out = res.stdout.strip().splitlines()
    if res.returncode == 0 and out and out[-1].startswith("OK"):
        return True, out[-1][3:].strip()
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    return False, lines[-1] if lines else f"GL probe exited with status {res.returncode}"

