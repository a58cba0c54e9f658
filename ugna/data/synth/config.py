"""`WorldConfig`: every knob of the embedded world, each default once on its field.

Presets are small YAML overrides in ``configs/world/<preset>.yaml`` (``default`` = the dataclass
defaults). Lengths are metres, angles degrees, yaw measured from the street's forward direction
(counter-clockwise seen from above, z up).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import ClassVar, Literal, get_args

from ugna.data.frame import Role, Split
from ugna.presets import Range, require

_check = partial(require, family="WorldConfig")

Trajectory = Literal["forward", "omni", "aligned", "shifted"]
TRAJECTORIES: tuple[str, ...] = get_args(Trajectory)
"""forward: drive the forward lane looking ahead (small jitter) - the single-viewpoint capture.
omni: database stations looking in every direction in `test_db_yaws_deg` (forward, yawed,
reversed from the opposite lane). aligned: like forward, at random positions. shifted: cycles
reversed (opposite lane, yaw 180) / yawed (yaw +-`test_yaw_range_deg`) / offset (lateral shift by
`test_offset_range` towards the street centre)."""


@dataclass(frozen=True)
class SessionSpec:
    """One capture session: a trajectory under one appearance (lighting + transient objects)."""

    name: str
    """Session name, unique; appears in frame names and `Frame.session`."""
    split: Split
    """train | val | test."""
    role: Role
    """database | query."""
    trajectory: Trajectory
    """forward | omni | aligned | shifted (see `TRAJECTORIES`)."""
    appearance: str = ""
    """Appearance key; sessions sharing one were captured in the same run. Empty = own name."""

    @property
    def appearance_key(self) -> str:
        return self.appearance or self.name


DEFAULT_SESSIONS = (
    SessionSpec("train-db", "train", "database", "forward"),
    SessionSpec("train-query", "train", "query", "forward"),
    SessionSpec("val-db", "val", "database", "forward"),
    SessionSpec("val-query", "val", "query", "forward"),
    SessionSpec("test-db", "test", "database", "omni"),
    SessionSpec("test-aligned", "test", "query", "aligned", appearance="test-query"),
    SessionSpec("test-shifted", "test", "query", "shifted", appearance="test-query"),
)


@dataclass(frozen=True)
class WorldConfig:
    """The embedded world: scenes, cameras, trajectories, sessions and VPR thresholds."""

    # -- scenes -------------------------------------------------------------------------
    n_scenes: int = 5
    """Number of scenes (streets), like Cambridge Landmarks' five."""
    street_length: float = 80.0
    """Length of each street (m); buildings line both sides and close both ends."""
    road_width: float = 12.0
    """Kerb-to-kerb width (m); cars park along the kerbs, cameras stay in the middle band."""
    sidewalk_width: float = 3.5
    """Pavement width between kerb and the building line (m)."""
    building_width_range: tuple[float, float] = (7.0, 15.0)
    """Frontage of one building (m), drawn uniformly."""
    building_height_range: tuple[float, float] = (7.0, 19.0)
    """Building height (m), drawn uniformly per building."""
    max_setback: float = 1.2
    """Buildings stand up to this far behind the building line (m)."""
    props_per_scene: int = 10
    """Static trees and lamp posts along the pavements of each scene."""
    thin_props_per_scene: int = 0
    """Thin structures along the pavements of each scene, alternately a railing (square bars
    `THIN_BAR` m wide, `THIN_GAP` m apart, 1 m high, under a top rail) and a slender column
    (`THIN_COLUMN` m across, 3.5 m high): known answers for depth on structures one or two
    pixels wide (the `thin` preset). 0 = none; the rest of the world does not change with it."""
    texture_px_per_m: float = 20.0
    """Facade texture resolution (texels per metre)."""
    scene_spacing: float = 1000.0
    """Distance between scene origins (m): positives never cross scenes."""
    # -- camera ---------------------------------------------------------------------------
    width: int = 256
    """Image width (px)."""
    height: int = 192
    """Image height (px)."""
    hfov_deg: float = 75.0
    """Horizontal field of view (degrees); square pixels, principal point at the centre."""
    camera_height: float = 1.6
    """Camera height above the road (m)."""
    zfar: float = 300.0
    """Far clipping distance (m); must be below half of `scene_spacing`."""
    # -- trajectories ---------------------------------------------------------------------
    lane_offset: float = 2.0
    """Forward lane centre is this far right of the street axis; the reverse lane as far left (m)."""
    street_margin: float = 6.0
    """Camera stations keep this far from the street ends (m)."""
    frame_spacing: float = 2.5
    """Distance between consecutive frames of forward / aligned / shifted sessions (m)."""
    test_db_spacing: float = 4.0
    """Distance between test-database stations (m); each looks in every `test_db_yaws_deg`."""
    test_db_yaws_deg: tuple[float, ...] = (0.0, 45.0, -45.0, 180.0)
    """Viewing directions of a test-database station; 180 is taken from the reverse lane."""
    lateral_jitter: float = 0.3
    """Std of the lateral position noise of every frame (m)."""
    along_jitter: float = 0.4
    """Std of the along-street position noise of every frame (m)."""
    yaw_jitter_deg: float = 4.0
    """Std of the yaw noise of every frame (degrees): training is mostly one-directional."""
    pitch_jitter_deg: float = 1.5
    """Std of the pitch noise of every frame (degrees)."""
    test_yaw_range_deg: tuple[float, float] = (30.0, 60.0)
    """|yaw| of 'yawed' shifted test queries, drawn uniformly, either side (degrees)."""
    test_offset_range: tuple[float, float] = (2.0, 3.5)
    """Lateral shift of 'offset' shifted test queries towards the street centre (m)."""
    sessions: tuple[SessionSpec, ...] = DEFAULT_SESSIONS
    """Capture sessions: name, split, role, trajectory, shared appearance key."""
    # -- appearance -----------------------------------------------------------------------
    sun_elevation_range_deg: tuple[float, float] = (12.0, 65.0)
    """Sun elevation per session (degrees); azimuth is uniform."""
    sun_intensity_range: tuple[float, float] = (2.5, 6.0)
    """Directional (sun) light intensity per session (pyrender units)."""
    ambient_range: tuple[float, float] = (0.25, 0.6)
    """Ambient light level per session."""
    exposure_range: tuple[float, float] = (0.7, 1.35)
    """Camera exposure multiplier per session (post-process, in linear light)."""
    white_balance_jitter: float = 0.08
    """Max relative change of each white-balance channel gain per session."""
    cars_per_scene: int = 6
    """Transient parked cars per scene and appearance (different in every session)."""
    people_per_scene: int = 12
    """Transient pedestrians per scene and appearance (different in every session)."""
    # -- VPR ground truth -----------------------------------------------------------------
    pos_dist: float = 6.0
    """Positive radius (m): a little over two frame spacings; well inside one facade's width."""
    neg_dist: float = 15.0
    """Negatives lie farther than this (m): beyond the buildings visible in a positive."""
    pos_angle: float = 45.0
    """Max viewing-direction difference of a positive (degrees): over half the HFOV overlaps."""
    # -- writing --------------------------------------------------------------------------
    write_batch: int = 256
    """Frames rendered per store transaction."""

    RANGES: ClassVar[dict[str, Range]] = {
        **{k: Range(0, low_open=True) for k in (
            "street_length", "road_width", "texture_px_per_m", "scene_spacing", "zfar",
            "frame_spacing", "test_db_spacing", "pos_dist", "neg_dist")},
        **{k: Range(0) for k in (
            "sidewalk_width", "max_setback", "props_per_scene", "thin_props_per_scene",
            "camera_height", "street_margin", "lateral_jitter", "along_jitter", "yaw_jitter_deg",
            "pitch_jitter_deg", "white_balance_jitter", "cars_per_scene", "people_per_scene",
            "sun_intensity_range", "ambient_range")},
        "n_scenes": Range(1), "width": Range(16), "height": Range(16),
        "hfov_deg": Range(0, 170, low_open=True, high_open=True),
        "pos_angle": Range(0, 180, low_open=True), "write_batch": Range(1),
        "building_width_range": Range(0, low_open=True),
        "building_height_range": Range(0, low_open=True),
        "exposure_range": Range(0, low_open=True), "sun_elevation_range_deg": Range(0, 90)}

    @property
    def camera_band(self) -> float:
        """Cameras stay within this distance of the street axis (m), clear of parked cars."""
        return self.road_width / 2 - 2.2

    def validate(self) -> None:
        """Rules across fields, with what to change (each field's own bounds are its
        `RANGES`)."""
        _check(2 * self.zfar < self.scene_spacing, "zfar must be below scene_spacing / 2 "
               "(otherwise one scene could be seen from another)")
        _check(self.street_length > 2 * self.street_margin + self.frame_spacing,
               "street_length must exceed 2 * street_margin + frame_spacing")
        _check(self.pos_dist < self.neg_dist, "pos_dist must be below neg_dist")
        band = self.camera_band
        _check(self.lane_offset <= band and max(self.test_offset_range) - self.lane_offset <= band,
               f"lane_offset and test_offset_range must keep cameras within {band:.2f} m of the "
               "street axis (road_width / 2 - 2.2 m leaves room for parked cars)")
        _check_sessions(self.sessions)


def _check_sessions(sessions: tuple[SessionSpec, ...]) -> None:
    names = [s.name for s in sessions]
    _check(len(set(names)) == len(names), f"session names must be unique, got {names}")
    for s in sessions:
        _check("/" not in s.name and s.name.strip() == s.name and s.name,
               f"session name {s.name!r} must be non-empty, without '/' or spaces at the ends")
    for split in {s.split for s in sessions if s.role == "query"}:
        _check(any(s.split == split and s.role == "database" for s in sessions),
               f"split {split!r} has query sessions but no database session")


def load_world_config(preset: str = "default", overrides: dict | None = None) -> WorldConfig:
    """`WorldConfig` of ``configs/world/<preset>.yaml`` (or a YAML path) plus `overrides`."""
    from ugna.presets import load_preset

    return load_preset(WorldConfig, "world", preset, overrides=overrides)
