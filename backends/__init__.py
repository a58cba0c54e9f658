"""Synthesis backends, one module or sub-package each, registered through the ``ugna.renderers``
entry-point group. Backends import `ugna.render`, `ugna.cameras`, `ugna.data` — never the
reverse — and keep heavy imports (torch, pyrender, open3d, pycolmap) inside functions.
"""


def gl_system_check() -> tuple[bool, str]:
    """`RendererSpec.system_check` for GL backends: can this process's platform render?"""
    from ugna.errors import UgnaError
    from ugna.gl import gl_available, resolve_gl_platform

    try:
        platform = resolve_gl_platform()
    except UgnaError as e:
        return False, str(e)
    return gl_available(platform)
