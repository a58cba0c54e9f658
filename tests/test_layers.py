"""The layer map of `ugna/__init__.py`: every import of every module (lazy ones inside
functions included) points to its own layer or one below, and no two packages import each
other in a circle."""
import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run

REPO = Path(__file__).resolve().parents[1]

LAYERS = [  # bottom first; a module belongs to the first prefix it starts with
    ("ugna.errors", "ugna.registry", "ugna.cameras", "ugna.presets", "ugna.metrics", "ugna.gl",
     "ugna.devices",
     "ugna.distributed"),
    ("ugna.data",),
    ("ugna.report", "ugna.render", "ugna.render_eval", "backends"),
    ("ugna.vpr",),
    ("ugna.ue",),
    ("ugna.synthesis",),
    ("ugna.run",),
    ("ugna.cli", "ugna.__main__"),
]


def rank(module: str) -> int | None:
    for i, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return i
    return None


def package(module: str) -> str:
    """ugna.vpr.epoch -> ugna.vpr; ugna.render -> ugna.render; backends.mesh.x -> backends."""
    parts = module.split(".")
    return "backends" if parts[0] == "backends" else ".".join(parts[:2])


def modules() -> dict[str, Path]:
    out = {}
    for root in ("ugna", "backends"):
        for path in (REPO / root).rglob("*.py"):
            rel = path.relative_to(REPO).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def imports(path: Path, module: str) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative import
                base = module.split(".")[: -node.level + (path.name == "__init__.py")]
                found.add(".".join(base + ([node.module] if node.module else [])))
            elif node.module:
                found.add(node.module)
    return {m for m in found if m.split(".")[0] in ("ugna", "backends")}


def test_every_module_is_in_a_layer():
    assert [m for m in modules() if rank(m) is None and m not in ("ugna", "backends")] == []


def test_imports_point_down_only():
    upward = []
    for mod, path in modules().items():
        r = rank(mod)
        for dep in imports(path, mod):
            if r is not None and rank(dep) is not None and rank(dep) > r:
                upward.append(f"{mod} imports {dep}")
    assert upward == []


def test_no_circle_between_packages():
    edges: dict[str, set[str]] = {}
    for mod, path in modules().items():
        for dep in imports(path, mod):
            a, b = package(mod), package(dep)
            if a != b and a not in ("ugna", "backends") and b not in ("ugna", "backends"):
                edges.setdefault(a, set()).add(b)

    def reaches(start, goal, seen=()):
        return any(n == goal or (n not in seen and reaches(n, goal, (*seen, n)))
                   for n in edges.get(start, ()))

    circles = sorted(f"{a} <-> {b}" for a, deps in edges.items() for b in deps if reaches(b, a))
    assert circles == []


BACKEND_FAMILIES = {"nerf_h": "nerf", "nerf_o": "nerf"}
"""Top-level backend modules that are the registered face of a package (NeRF-H and NeRF-O are
the `backends.nerf` package's two presets of one field)."""


def backend_unit(module: str) -> str | None:
    """backends.mesh.dense -> mesh; backends.nerf_h -> nerf; backends.common.x -> common;
    the `backends` package itself -> None (its registry helpers, such as gl_system_check)."""
    parts = module.split(".")
    if parts[0] != "backends" or len(parts) == 1:
        return None
    return BACKEND_FAMILIES.get(parts[1], parts[1])


def test_each_backend_imports_only_ugna_and_backends_common():
    """A backend is a unit: it imports `ugna`, `backends.common` (what backends share: SfM
    and triangulation, view resizing, PLY I/O, the torch runtime and per-scene seed, lighting)
    and itself - another backend only through the registry (`ugna.render.get_renderer`)."""
    crossing = []
    for mod, path in modules().items():
        unit = backend_unit(mod)
        if unit is None:
            continue
        for dep in imports(path, mod):
            other = backend_unit(dep)
            if other is None or other == unit or other == "common":
                continue
            crossing.append(f"{mod} imports {dep}")
    assert crossing == []


def test_backends_common_imports_no_backend():
    found = [f"{mod} imports {dep}" for mod, path in modules().items()
             if backend_unit(mod) == "common"
             for dep in imports(path, mod) if backend_unit(dep) not in (None, "common")]
    assert found == []
