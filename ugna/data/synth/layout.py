"""The procedural streets: building fronts, pavements, props and transient objects.

Each scene is built in its own *street frame* (metres, z up): the road runs along +x from
``x = 0`` to ``street_length``, centred on ``y = 0``; buildings line both sides behind the
pavements and close both ends. The street frame is placed in the world by a rigid transform
(scenes ``scene_spacing`` apart, each with its own heading). Meshes come out in world
coordinates, grouped by material: ``facades`` (one texture atlas), ``ground`` (one top-down
map of road and pavements) and ``solids`` (vertex-coloured building bodies, kerbs, trees, lamps).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ugna.data.synth.config import WorldConfig
from ugna.data.synth.meshes import UP, MeshBuilder, yaw_pose
from ugna.data.synth.textures import facade_texture, ground_texture, hsv, pack_atlas

SCENE_NAMES = ("market-street", "harbour-row", "mill-lane", "church-square", "station-road",
               "castle-hill", "bridge-street", "garden-walk", "tannery-yard", "king-street",
               "rope-walk", "abbey-close")
KERB_HEIGHT = 0.12
GROUND_PPM = 16.0  # texels per metre of the ground map


def scene_names(n: int) -> list[str]:
    return [SCENE_NAMES[i] if i < len(SCENE_NAMES) else f"street-{i:02d}" for i in range(n)]


def rng_for(seed: int, *keys: str) -> np.random.Generator:
    """An independent, stable random stream per (seed, key...): editing one part of the world
    (e.g. transient counts) leaves the others unchanged."""
    import zlib

    return np.random.default_rng([int(seed), *(zlib.crc32(k.encode()) for k in keys)])


@dataclass
class Facade:
    """A building front: bottom-left corner, unit right/normal vectors (street frame), size (m)."""

    origin: np.ndarray  # [3]
    right: np.ndarray  # [3]
    normal: np.ndarray  # [3], towards the street
    width: float
    height: float
    depth: float
    texture: np.ndarray = field(repr=False, default=None)  # uint8 [H, W, 3]
    wall: np.ndarray = field(repr=False, default=None)  # sRGB [3]

    def to_dict(self, transform: np.ndarray) -> dict:
        r = transform[:3, :3]
        return {"origin": (r @ self.origin + transform[:3, 3]).tolist(), "right": (r @ self.right).tolist(),
                "normal": (r @ self.normal).tolist(), "width": self.width, "height": self.height}


@dataclass
class SceneBuild:
    """One built scene: its meshes (world coordinates) and a plain-data summary."""

    name: str
    transform: np.ndarray  # [4, 4] street frame -> world
    meshes: dict  # name -> trimesh.Trimesh
    summary: dict


def half_street(cfg: WorldConfig) -> float:
    """Distance from the street axis to the building line (m)."""
    return cfg.road_width / 2 + cfg.sidewalk_width


def scene_transform(cfg: WorldConfig, seed: int, index: int, name: str) -> np.ndarray:
    heading = rng_for(seed, "heading", name).uniform(0.0, 2 * np.pi)
    return yaw_pose(index * cfg.scene_spacing, 0.0, 0.0, heading)


def build_scene(cfg: WorldConfig, seed: int, index: int) -> SceneBuild:
    """Lay out and mesh scene `index` (deterministic in `seed`)."""
    name = scene_names(cfg.n_scenes)[index]
    rng = rng_for(seed, "layout", name)
    transform = scene_transform(cfg, seed, index, name)
    hue = rng.random()
    facades = _side_facades(cfg, rng, -1) + _side_facades(cfg, rng, +1) + _end_facades(cfg, rng)
    for f in facades:
        f.texture, f.wall = facade_texture(rng, f.width, f.height, cfg.texture_px_per_m, hue)
    solids = MeshBuilder(textured=False)
    for f in facades:
        _body(solids, f)
    _kerbs(solids, cfg)
    props = _props(cfg, rng, solids)
    props += _thin_props(cfg, rng_for(seed, "thin", name), solids, props)
    meshes = {"facades": _facade_mesh(facades, transform), "solids": solids.to_trimesh(transform),
              **_ground_meshes(cfg, rng, transform)}
    summary = {"index": index, "transform": transform.tolist(), "street_length": cfg.street_length,
               "road_width": cfg.road_width, "half_street": half_street(cfg),
               "valid_region": valid_region(cfg), "facades": [f.to_dict(transform) for f in facades],
               "props": props}
    return SceneBuild(name, transform, meshes, summary)


def valid_region(cfg: WorldConfig) -> dict:
    """Where cameras may stand, in the street frame (x, y, z ranges, m): the road's camera band."""
    return {"x": [cfg.street_margin / 2, cfg.street_length - cfg.street_margin / 2],
            "y": [-cfg.camera_band, cfg.camera_band], "z": [0.5, 3.0]}


# -- buildings ---------------------------------------------------------------------------------
def _side_facades(cfg: WorldConfig, rng, side: int) -> list[Facade]:
    """Buildings along one side (side -1: right of the forward direction, y < 0)."""
    lo, hi = cfg.building_width_range
    edges = [0.0]
    while edges[-1] < cfg.street_length:
        edges.append(edges[-1] + rng.uniform(lo, hi))
    if len(edges) > 2 and cfg.street_length - edges[-2] < lo / 2:
        edges.pop(-2)
    edges[-1] = cfg.street_length
    normal = np.array([0.0, -side, 0.0])
    right = np.cross(-normal, UP)
    out = []
    for x0, x1 in zip(edges[:-1], edges[1:]):
        setback = 0.0 if rng.random() < 0.3 else rng.uniform(0.0, cfg.max_setback)
        centre = np.array([(x0 + x1) / 2, side * (half_street(cfg) + setback), 0.0])
        w = x1 - x0
        out.append(Facade(centre - right * w / 2, right, normal, w,
                          rng.uniform(*cfg.building_height_range), 12.0))
    return out


def _end_facades(cfg: WorldConfig, rng) -> list[Facade]:
    """The two buildings that close the street (landmarks seen when looking along it)."""
    w = 2 * (half_street(cfg) + cfg.max_setback) + 0.2
    lo, hi = cfg.building_height_range
    out = []
    for x, nx in ((cfg.street_length, -1.0), (0.0, 1.0)):
        normal = np.array([nx, 0.0, 0.0])
        right = np.cross(-normal, UP)
        centre = np.array([x, 0.0, 0.0])
        out.append(Facade(centre - right * w / 2, right, normal, w, rng.uniform((lo + hi) / 2, hi + 4), 15.0))
    return out


def _facade_mesh(facades: list[Facade], transform: np.ndarray):
    atlas, rects = pack_atlas([f.texture for f in facades])
    ah, aw = atlas.shape[:2]
    mb = MeshBuilder(textured=True)
    for f, (x0, y0, w, h) in zip(facades, rects):
        u0, u1 = (x0 + 0.5) / aw, (x0 + w - 0.5) / aw
        vt, vb = 1 - (y0 + 0.5) / ah, 1 - (y0 + h - 0.5) / ah  # texture row 0 = v 1
        o, r, z = f.origin, f.right * f.width, UP * f.height
        mb.quad([o, o + r, o + r + z, o + z], f.normal, uv=[[u0, vb], [u1, vb], [u1, vt], [u0, vt]])
    return mb.to_trimesh(transform, atlas)


def _body(mb: MeshBuilder, f: Facade) -> None:
    """Side walls and roof of a building behind its front (the back is never seen)."""
    o, r, b, z = f.origin, f.right * f.width, -f.normal * f.depth, UP * f.height
    colour = f.wall * 0.85
    mb.quad([o, o + b, o + b + z, o + z], -f.right, color=colour)
    mb.quad([o + r, o + r + b, o + r + b + z, o + r + z], f.right, color=colour)
    mb.quad([o + z, o + r + z, o + r + b + z, o + b + z], UP, color=f.wall * 0.5)


# -- ground and props --------------------------------------------------------------------------
def _ground_meshes(cfg: WorldConfig, rng, transform: np.ndarray) -> dict:
    """Road (z = 0) and raised pavements sharing one top-down ground texture."""
    L, hw = cfg.street_length, cfg.road_width / 2
    outer = half_street(cfg) + cfg.max_setback + 0.5
    mb = MeshBuilder(textured=True)
    for y0, y1, z in ((-hw, hw, 0.0), (hw, outer, KERB_HEIGHT), (-outer, -hw, KERB_HEIGHT)):
        pts = np.array([[0, y0, z], [L, y0, z], [L, y1, z], [0, y1, z]])
        mb.quad(pts, UP, uv=np.stack([pts[:, 0] / L, (pts[:, 1] + outer) / (2 * outer)], 1))
    return {"ground": mb.to_trimesh(transform, ground_texture(rng, L, cfg.road_width, outer, GROUND_PPM))}


def _kerbs(mb: MeshBuilder, cfg: WorldConfig) -> None:
    L, hw = cfg.street_length, cfg.road_width / 2
    for s in (-1.0, 1.0):
        y = s * hw
        mb.quad([[0, y, 0], [L, y, 0], [L, y, KERB_HEIGHT], [0, y, KERB_HEIGHT]], [0, -s, 0],
                color=np.array([0.62, 0.62, 0.6]))


def _props(cfg: WorldConfig, rng, mb: MeshBuilder) -> list[dict]:
    """Trees and lamp posts at the kerb, at least 3 m apart on each side."""
    placed: list[dict] = []
    for _ in range(cfg.props_per_scene * 20):
        if len(placed) >= cfg.props_per_scene:
            break
        side = float(rng.choice([-1.0, 1.0]))
        x = rng.uniform(2.0, cfg.street_length - 2.0)
        if any(p["side"] == side and abs(p["x"] - x) < 3.0 for p in placed):
            continue
        kind = "tree" if rng.random() < 0.6 else "lamp"
        placed.append({"kind": kind, "x": float(x), "side": side})
        y = side * (cfg.road_width / 2 + 0.8)
        if kind == "tree":
            r = rng.uniform(1.1, 1.7)
            mb.prism(x, y, KERB_HEIGHT, 2.6, 0.16, hsv(0.08, 0.5, 0.3), sides=6)
            mb.blob([x, y, 2.6 + 0.8 * r], r, hsv(rng.uniform(0.2, 0.36), rng.uniform(0.45, 0.8),
                                                 rng.uniform(0.3, 0.55)), squash=0.9)
        else:
            mb.prism(x, y, KERB_HEIGHT, 4.6, 0.07, np.array([0.16, 0.17, 0.18]), sides=6)
            mb.box([0.5, 0.3, 0.2], yaw_pose(x, y - side * 0.2, 4.5, 0.0), np.array([0.9, 0.88, 0.7]))
    return placed


THIN_BAR = 0.05
"""Side of a railing's square bars (m)."""
THIN_GAP = 0.25
"""Spacing of a railing's bars (m)."""
THIN_COLUMN = 0.15
"""Diameter of a slender column (m)."""
RAILING_LENGTH = 3.0


def _thin_props(cfg: WorldConfig, rng, mb: MeshBuilder, placed: list[dict]) -> list[dict]:
    """Railings and slender columns on the pavements, clear of the trees and lamps (their own
    random stream, so the rest of the world is the same with or without them)."""
    out: list[dict] = []
    iron = np.array([0.08, 0.08, 0.09])
    stone = np.array([0.85, 0.83, 0.78])
    for _ in range(cfg.thin_props_per_scene * 20):
        if len(out) >= cfg.thin_props_per_scene:
            break
        kind = "railing" if len(out) % 2 == 0 else "column"
        side = float(rng.choice([-1.0, 1.0]))
        x = rng.uniform(2.0, cfg.street_length - 2.0 - RAILING_LENGTH)
        span = RAILING_LENGTH if kind == "railing" else 0.0
        if any(p["side"] == side and p["x"] - 1.5 < x + span and x < p["x"] + 1.5
               + p.get("length", 0.0) for p in placed + out):
            continue
        y = side * (cfg.road_width / 2 + 1.6)
        if kind == "railing":
            for bx in np.arange(x, x + RAILING_LENGTH + 1e-9, THIN_GAP):
                mb.box([THIN_BAR, THIN_BAR, 1.0], yaw_pose(bx, y, KERB_HEIGHT, 0.0), iron)
            mb.box([RAILING_LENGTH + THIN_BAR, THIN_BAR, THIN_BAR],
                   yaw_pose(x + RAILING_LENGTH / 2, y, KERB_HEIGHT + 1.0, 0.0), iron)
            out.append({"kind": kind, "x": float(x), "side": side, "length": RAILING_LENGTH})
        else:
            mb.prism(x, y, KERB_HEIGHT, 3.5, THIN_COLUMN / 2, stone, sides=8)
            out.append({"kind": kind, "x": float(x), "side": side})
    return out


# -- transients ---------------------------------------------------------------------------------
def transient_objects(cfg: WorldConfig, rng) -> list[dict]:
    """Parked cars along the kerbs and pedestrians on the pavements (street frame, plain data)."""
    objs: list[dict] = []
    for _ in range(cfg.cars_per_scene * 10):
        if sum(o["kind"] == "car" for o in objs) >= cfg.cars_per_scene:
            break
        side = float(rng.choice([-1.0, 1.0]))
        x = rng.uniform(3.0, cfg.street_length - 3.0)
        if any(o["kind"] == "car" and o["side"] == side and abs(o["x"] - x) < 5.2 for o in objs):
            continue
        paint = hsv(rng.random(), rng.uniform(0.0, 0.85), rng.uniform(0.2, 0.95))
        objs.append({"kind": "car", "x": float(x), "side": side, "y": side * (cfg.road_width / 2 - 1.1),
                     "yaw": float((0.0 if rng.random() < 0.5 else np.pi) + rng.normal(0, 0.03)),
                     "length": float(rng.uniform(3.8, 4.8)), "color": paint.tolist()})
    hs = half_street(cfg)
    for _ in range(cfg.people_per_scene):
        side = float(rng.choice([-1.0, 1.0]))
        objs.append({"kind": "person", "x": float(rng.uniform(0.5, cfg.street_length - 0.5)), "side": side,
                     "y": float(side * rng.uniform(cfg.road_width / 2 + 0.4, hs - 0.4)),
                     "height": float(rng.uniform(1.55, 1.95)),
                     "color": hsv(rng.random(), rng.uniform(0.2, 0.9), rng.uniform(0.2, 0.9)).tolist(),
                     "legs": hsv(rng.random(), rng.uniform(0.0, 0.5), rng.uniform(0.1, 0.4)).tolist()})
    return objs


def transient_builder(objects: list[dict]) -> MeshBuilder:
    """Vertex-coloured mesh of transient objects, in the street frame."""
    mb = MeshBuilder(textured=False)
    for o in objects:
        if o["kind"] == "car":
            _car(mb, o)
        else:
            _person(mb, o)
    return mb


def _car(mb: MeshBuilder, o: dict) -> None:
    paint, length = np.array(o["color"]), o["length"]
    pose = yaw_pose(o["x"], o["y"], 0.0, o["yaw"])
    lift = np.eye(4)
    lift[2, 3] = 0.3
    mb.box([length, 1.8, 0.75], pose @ lift, paint, bottom=True)
    cabin = yaw_pose(-0.15 * length, 0.0, 1.05, 0.0)
    mb.box([0.5 * length, 1.6, 0.55], pose @ cabin, np.array([0.12, 0.14, 0.17]))
    for dx in (-0.32 * length, 0.32 * length):
        for dy in (-0.8, 0.8):
            mb.box([0.6, 0.25, 0.6], pose @ yaw_pose(dx, dy, 0.0, 0.0), np.array([0.05, 0.05, 0.05]))


def _person(mb: MeshBuilder, o: dict) -> None:
    x, y, h = o["x"], o["y"], o["height"]
    z0 = KERB_HEIGHT
    mb.prism(x, y, z0, z0 + 0.48 * h, 0.15, np.array(o["legs"]), sides=6)
    mb.prism(x, y, z0 + 0.48 * h, z0 + 0.84 * h, 0.21, np.array(o["color"]), sides=6)
    mb.blob([x, y, z0 + 0.92 * h], 0.11, np.array([0.8, 0.62, 0.5]))
