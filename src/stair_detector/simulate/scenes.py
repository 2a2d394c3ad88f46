"""Scene specifications, their random draws and their triangle meshes.

World frame W: z up, the (lower) floor at z = 0. A flight is built in its own frame F (origin at
the foot of the first riser's centre, x climbing, y to the left when climbing, z up): riser k
(k = 1..steps) stands at x = (k-1)*run from z = (k-1)*rise to k*rise, tread k lies on top of it
from x = (k-1)*run to k*run, and the last riser carries the top landing of depth landing_depth_m.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from stair_detector.errors import StairDetectorError


class SimulationError(StairDetectorError):
    """A scene specification or a sensor request cannot be simulated."""


KINDS = ("ascending", "descending", "pitched", "ramp", "room")
STAIR_KINDS = ("ascending", "descending", "pitched")
SENSORS = ("hdl32e", "urg04lx")
RAILINGS = ("none", "left", "right", "both")

# Per-triangle (and per-point) class codes; 0 is "no return".
NONE, FLOOR, TREAD, RISER, LANDING, WALL, CEILING, RAILING, POST, BOX, RAMP, SIDE, CURB = range(13)
LABEL_NAMES = {NONE: "none", FLOOR: "floor", TREAD: "tread", RISER: "riser", LANDING: "landing",
               WALL: "wall", CEILING: "ceiling", RAILING: "railing", POST: "post", BOX: "box",
               RAMP: "ramp", SIDE: "side", CURB: "curb"}

RAIL_HALF_M = 0.02  # rail and post half thickness (4 cm square section)
RAIL_EXTENSION_M = 0.3  # rails run on horizontally this far past the first and last nosing


@dataclass
class StairSpec:
    rise_m: float = 0.17
    run_m: float = 0.29
    width_m: float = 1.2
    steps: int = 8  # risers; the last one carries the top landing
    landing_depth_m: float = 1.5
    start_distance_m: float = 2.5  # ascending: world x of the first riser; descending: of the drop edge
    lateral_offset_m: float = 0.0
    yaw_deg: float = 0.0  # about z, around the first riser centre (descending: the drop edge centre)
    side_walls: bool = False
    railing: str = "none"  # "none" | "left" | "right" | "both"; left = +y of the flight when climbing
    railing_height_m: float = 0.9  # top of the rail above the nosing line
    railing_posts: bool = True
    open_risers: bool = False

    @property
    def height_m(self) -> float:
        return self.steps * self.rise_m


@dataclass
class SceneSpec:
    kind: str = "ascending"
    stairs: Optional[StairSpec] = field(default_factory=StairSpec)
    ramp_angle_deg: float = 10.0
    ramp_length_m: float = 3.0  # horizontal length of the slope
    ramp_width_m: float = 1.5
    ramp_distance_m: float = 2.0  # world x of the ramp's foot
    ramp_yaw_deg: float = 0.0
    room: bool = True  # walls around and a ceiling
    ceiling_height_m: float = 2.8  # raised to leave 2.1 m above the highest structure
    clutter_boxes: int = 0  # boxes / tables on the floor, never on the stairs or the way to them
    curb_height_m: float = 0.0  # "room": a single step (platform) of this height; 0 = none
    curb_distance_m: float = 2.0
    sensor_height_m: float = 0.8  # above the floor the robot stands on (URG: the pan-tilt base)
    sensor_pitch_deg: float = 0.0  # positive = nose up
    sensor_roll_deg: float = 0.0
    sensor_yaw_deg: float = 0.0  # world yaw
    sensor_xyz_m: Optional[tuple] = None  # world position override
    seed: int = 0  # places the clutter; also the default noise seed of simulate()

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def scene_from_dict(d: dict) -> SceneSpec:
    """Inverse of SceneSpec.to_dict (for specs stored in JSON)."""
    try:
        d = dict(d)
        stairs = d.pop("stairs", None)
        if d.get("sensor_xyz_m") is not None:
            d["sensor_xyz_m"] = tuple(float(v) for v in d["sensor_xyz_m"])
        return SceneSpec(stairs=None if stairs is None else StairSpec(**stairs), **d)
    except TypeError as exc:
        raise SimulationError(f"scene spec: {exc}") from None


# ---------------------------------------------------------------- poses

def rotation(yaw_deg: float = 0.0, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """Rz(yaw) Ry(-pitch) Rx(roll): positive pitch lifts the x axis (nose up)."""
    cy, sy = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    p = -math.radians(pitch_deg)
    cp, sp = math.cos(p), math.sin(p)
    cr, sr = math.cos(math.radians(roll_deg)), math.sin(math.radians(roll_deg))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    ry = np.array([[cp, 0, sp], [0, 1.0, 0], [-sp, 0, cp]])
    rx = np.array([[1.0, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def pose(xyz=(0.0, 0.0, 0.0), yaw_deg: float = 0.0, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation(yaw_deg, pitch_deg, roll_deg)
    T[:3, 3] = xyz
    return T


def transform(T: np.ndarray, pts) -> np.ndarray:
    pts = np.asarray(pts, dtype=float)
    return pts @ T[:3, :3].T + T[:3, 3]


def flight_pose_W(spec: SceneSpec) -> Optional[np.ndarray]:
    """T_WF, the flight frame in the world, or None without stairs."""
    s = spec.stairs
    if spec.kind not in STAIR_KINDS or s is None:
        return None
    if spec.kind == "descending":
        # the flight climbs towards -x: its top edge (nosing of the last riser) is at start_distance
        top_x = (s.steps - 1) * s.run_m
        return pose((s.start_distance_m, s.lateral_offset_m, 0.0), 180.0 + s.yaw_deg) @ pose((-top_x, 0.0, 0.0))
    return pose((s.start_distance_m, s.lateral_offset_m, 0.0), s.yaw_deg)


def pitched_sensor_xyz(spec: SceneSpec, on_step: int = 1, fraction: float = 0.5) -> tuple:
    """World position above tread `on_step` (at `fraction` of its depth), sensor_height_m above it."""
    s = spec.stairs
    x = (on_step - 1 + fraction) * s.run_m
    p = transform(flight_pose_W(spec), [x, 0.0, on_step * s.rise_m + spec.sensor_height_m])
    return tuple(float(v) for v in p)


def sensor_pose_W(spec: SceneSpec) -> np.ndarray:
    """The spec's sensor (URG: pan-tilt base) pose in the world."""
    if spec.sensor_xyz_m is not None:
        xyz = spec.sensor_xyz_m
    elif spec.kind == "descending":
        xyz = (0.0, 0.0, spec.stairs.height_m + spec.sensor_height_m)
    elif spec.kind == "pitched":
        xyz = pitched_sensor_xyz(spec)
    else:
        xyz = (0.0, 0.0, spec.sensor_height_m)
    return pose(xyz, spec.sensor_yaw_deg, spec.sensor_pitch_deg, spec.sensor_roll_deg)


# ---------------------------------------------------------------- validation

def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise SimulationError(msg)


def _finite(name: str, v) -> None:
    _check(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
           f"{name}: {v!r} is not a finite number")


def validate_spec(spec: SceneSpec) -> None:
    """Raise SimulationError naming the first field that cannot be simulated."""
    _check(isinstance(spec, SceneSpec), f"expected a SceneSpec, got {type(spec).__name__}")
    _check(spec.kind in KINDS, f"kind: {spec.kind!r} is not allowed; choose one of {', '.join(KINDS)}")
    for name in ("ramp_angle_deg", "ramp_length_m", "ramp_width_m", "ramp_distance_m", "ramp_yaw_deg",
                 "ceiling_height_m", "curb_height_m", "curb_distance_m", "sensor_height_m",
                 "sensor_pitch_deg", "sensor_roll_deg", "sensor_yaw_deg"):
        _finite(name, getattr(spec, name))
    _check(isinstance(spec.clutter_boxes, int) and 0 <= spec.clutter_boxes <= 50,
           f"clutter_boxes: {spec.clutter_boxes!r} is out of range; allowed 0 to 50")
    _check(spec.ceiling_height_m > 0.5, f"ceiling_height_m: {spec.ceiling_height_m} must be above 0.5 m")
    _check(0.0 <= spec.curb_height_m <= 0.5, f"curb_height_m: {spec.curb_height_m} is out of range; allowed 0 to 0.5")
    for name in ("sensor_pitch_deg", "sensor_roll_deg"):
        v = getattr(spec, name)
        _check(abs(v) <= 60, f"{name}: {v} is out of range; allowed -60 to 60")
    if spec.sensor_xyz_m is not None:
        _check(len(spec.sensor_xyz_m) == 3 and all(math.isfinite(float(v)) for v in spec.sensor_xyz_m),
               f"sensor_xyz_m: {spec.sensor_xyz_m!r} is not three finite numbers")
    else:
        _check(spec.sensor_height_m > 0.05, f"sensor_height_m: {spec.sensor_height_m} must be above 0.05 m")
    if spec.kind == "ramp":
        _check(0 < spec.ramp_angle_deg < 60, f"ramp_angle_deg: {spec.ramp_angle_deg} is out of range; allowed 0 to 60")
        _check(spec.ramp_length_m > 0.1, f"ramp_length_m: {spec.ramp_length_m} must be above 0.1 m")
        _check(spec.ramp_width_m > 0.1, f"ramp_width_m: {spec.ramp_width_m} must be above 0.1 m")
    if spec.kind not in STAIR_KINDS:
        return
    s = spec.stairs
    _check(isinstance(s, StairSpec), f"stairs: kind {spec.kind!r} needs a StairSpec, got {s!r}")
    for name in ("rise_m", "run_m", "width_m", "landing_depth_m", "start_distance_m", "lateral_offset_m",
                 "yaw_deg", "railing_height_m"):
        _finite(f"stairs.{name}", getattr(s, name))
    _check(0.01 <= s.rise_m <= 0.5, f"stairs.rise_m: {s.rise_m} is out of range; allowed 0.01 to 0.5")
    _check(0.05 <= s.run_m <= 1.5, f"stairs.run_m: {s.run_m} is out of range; allowed 0.05 to 1.5")
    _check(0.1 <= s.width_m <= 10, f"stairs.width_m: {s.width_m} is out of range; allowed 0.1 to 10")
    _check(isinstance(s.steps, int) and not isinstance(s.steps, bool) and 1 <= s.steps <= 60,
           f"stairs.steps: {s.steps!r} is out of range; allowed an integer 1 to 60")
    _check(0.2 <= s.landing_depth_m <= 50,
           f"stairs.landing_depth_m: {s.landing_depth_m} is out of range; allowed 0.2 to 50")
    _check(s.railing in RAILINGS, f"stairs.railing: {s.railing!r} is not allowed; choose one of {', '.join(RAILINGS)}")
    _check(0.1 <= s.railing_height_m <= 2.0,
           f"stairs.railing_height_m: {s.railing_height_m} is out of range; allowed 0.1 to 2.0")
    if spec.kind == "descending" and spec.sensor_xyz_m is None:
        _check(s.landing_depth_m > s.start_distance_m + 0.2,
               f"stairs.landing_depth_m: {s.landing_depth_m} leaves no room for the sensor on the landing; "
               f"descending needs it above start_distance_m + 0.2 = {s.start_distance_m + 0.2:.2f}")
    if spec.kind in ("ascending",) and spec.sensor_xyz_m is None:
        _check(s.start_distance_m > 0.2 or abs(s.lateral_offset_m) > s.width_m / 2 + 0.2,
               f"stairs.start_distance_m: {s.start_distance_m} puts the sensor inside the flight")


# ---------------------------------------------------------------- random scenes

def random_scene(kind: str, seed: int, sensor: str = "hdl32e") -> SceneSpec:
    """A realistic random scene of `kind`, the same for the same (kind, seed, sensor)."""
    if kind not in KINDS:
        raise SimulationError(f"kind: {kind!r} is not allowed; choose one of {', '.join(KINDS)}")
    if sensor not in SENSORS:
        raise SimulationError(f"sensor: {sensor!r} is not allowed; choose one of {', '.join(SENSORS)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SimulationError(f"seed: {seed!r} must be a non-negative integer")
    rng = np.random.default_rng([int(seed), KINDS.index(kind), SENSORS.index(sensor)])
    u = rng.uniform
    urg = sensor == "urg04lx"
    # HDL-32E on a Husky-sized robot; the URG's pan-tilt base on a Guardian-sized one
    height = u(0.35, 0.6) if urg else u(0.6, 1.05)
    start = u(1.0, 2.5) if urg else u(1.5, 4.0)
    spec = SceneSpec(kind=kind, seed=int(seed), sensor_height_m=round(height, 3),
                     sensor_pitch_deg=round(u(-1.5, 1.5), 2), sensor_roll_deg=round(u(-1.0, 1.0), 2),
                     sensor_yaw_deg=round(u(-8, 8), 2), room=bool(rng.random() < 0.6),
                     ceiling_height_m=round(u(2.6, 3.2), 2), clutter_boxes=int(rng.integers(0, 5)))
    side_walls = bool(rng.random() < (0.6 if kind == "descending" else 0.35))
    stairs = StairSpec(
        rise_m=round(u(0.13, 0.20), 3), run_m=round(u(0.25, 0.35), 3), width_m=round(u(0.8, 2.0), 3),
        steps=int(rng.integers(3, 15)), landing_depth_m=round(u(1.0, 2.5), 2),
        start_distance_m=round(start, 3), lateral_offset_m=round(u(-0.3, 0.3) if urg else u(-0.6, 0.6), 3),
        yaw_deg=round(u(-25, 25), 2), side_walls=side_walls,
        railing=RAILINGS[int(rng.integers(0, 4))], railing_height_m=round(u(0.85, 1.0), 3),
        railing_posts=not side_walls and bool(rng.random() < 0.8), open_risers=bool(rng.random() < 0.1))
    if kind in STAIR_KINDS:
        spec.stairs = stairs
    else:
        spec.stairs = None
    if kind == "descending":
        # from farther back a level sensor sees over the edge onto the floor beyond: the flight
        # falls more steeply than the grazing beams, so a robot must come close to see the steps
        stairs.start_distance_m = round(u(0.5, 1.3) if urg else u(0.7, 1.6), 3)
        stairs.landing_depth_m = round(stairs.start_distance_m + u(0.8, 2.0), 2)
        if not urg:
            # the HDL-32E's lowest beam dips 30.67 deg and sees no tread of a steeper flight from
            # above: a robot meant to find drops tilts its lidar forward a little
            spec.sensor_pitch_deg = round(-u(4.0, 12.0), 2)
    elif kind == "pitched":
        stairs.steps = int(rng.integers(5, 15))
        stairs.start_distance_m = round(u(1.0, 2.5), 3)
        on_step = int(rng.integers(1, 4))
        spec.sensor_pitch_deg = round(u(15, 35), 2)
        spec.sensor_yaw_deg = round(stairs.yaw_deg + u(-5, 5), 2)
        spec.sensor_xyz_m = tuple(round(v, 4) for v in pitched_sensor_xyz(spec, on_step, u(0.3, 0.7)))
    elif kind == "ramp":
        spec.ramp_angle_deg = round(u(5, 35), 2)
        spec.ramp_length_m = round(u(1.5, 4.0), 2)
        spec.ramp_width_m = round(u(1.0, 3.0), 2)
        spec.ramp_distance_m = round(start, 3)
        spec.ramp_yaw_deg = round(u(-25, 25), 2)
    elif kind == "room":
        spec.room = True
        spec.clutter_boxes = int(rng.integers(1, 5))
        if rng.random() < 0.5:
            spec.curb_height_m = round(u(0.1, 0.2), 3)
            spec.curb_distance_m = round(start, 3)
    validate_spec(spec)
    return spec


# ---------------------------------------------------------------- meshes

@dataclass
class SceneMesh:
    scene: object  # open3d.t.geometry.RaycastingScene
    mesh: object  # open3d.geometry.TriangleMesh (legacy), for viewing
    labels: np.ndarray  # (T,) uint8 class code of each triangle (LABEL_NAMES)
    steps: np.ndarray  # (T,) int16 1-based step of tread / riser triangles, else 0
    vertices: np.ndarray  # (V, 3) float64, world
    triangles: np.ndarray  # (T, 3) int32
    spec: SceneSpec
    flight_pose_W: Optional[np.ndarray]  # T_WF, None without stairs
    sensor_pose_W: np.ndarray  # the spec's sensor pose

    def label_names(self) -> list:
        return [LABEL_NAMES[int(c)] for c in self.labels]


class _Builder:
    def __init__(self):
        self.verts, self.tris, self.cls, self.step = [], [], [], []
        self.n = 0

    def poly(self, pts, cls: int, step: int = 0) -> None:
        """A planar convex polygon, fan-triangulated."""
        pts = np.asarray(pts, dtype=float)
        self.verts.append(pts)
        for i in range(1, len(pts) - 1):
            self.tris.append((self.n, self.n + i, self.n + i + 1))
            self.cls.append(cls)
            self.step.append(step)
        self.n += len(pts)

    def box(self, T: np.ndarray, lo, hi, cls: int, step: int = 0) -> None:
        """An axis-aligned box [lo, hi] of frame T: 8 vertices, 12 triangles."""
        (x0, y0, z0), (x1, y1, z1) = lo, hi
        c = transform(T, [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                          [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])
        faces = [(0, 2, 1), (0, 3, 2), (4, 5, 6), (4, 6, 7), (0, 1, 5), (0, 5, 4),
                 (1, 2, 6), (1, 6, 5), (2, 3, 7), (2, 7, 6), (3, 0, 4), (3, 4, 7)]
        self.verts.append(c)
        for f in faces:
            self.tris.append(tuple(self.n + i for i in f))
            self.cls.append(cls)
            self.step.append(step)
        self.n += 8

    def bar(self, a, b, half_side: float, half_up: float, cls: int) -> None:
        """A box along the segment a-b: half_side across (horizontal), half_up in the vertical plane."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        u = b - a
        length = np.linalg.norm(u)
        u /= length
        side = np.cross([0.0, 0.0, 1.0], u)
        if np.linalg.norm(side) < 1e-6:
            side = np.array([0.0, 1.0, 0.0])
        side /= np.linalg.norm(side)
        up = np.cross(u, side)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = u, side, up, a
        self.box(T, (0.0, -half_side, -half_up), (length, half_side, half_up), cls)

    def quad_T(self, T, pts, cls: int, step: int = 0) -> None:
        self.poly(transform(T, pts), cls, step)


def _rect_keepouts(spec: SceneSpec) -> list:
    """(T, xmin, xmax, ymin, ymax) footprints clutter must keep clear of."""
    out = []
    sensor_xy = sensor_pose_W(spec)[:3, 3]
    T = flight_pose_W(spec)
    if T is not None:
        s = spec.stairs
        x_end = (s.steps - 1) * s.run_m + s.landing_depth_m
        out.append((T, -0.5, x_end + 0.3, -s.width_m / 2 - 0.5, s.width_m / 2 + 0.5))
        # the way from the sensor to the flight (simulate_drive drives along it)
        foot = transform(T, [0.0, 0.0, 0.0] if spec.kind != "descending" else [-(s.run_m), 0.0, 0.0])
        out.append(_corridor(sensor_xy, foot, s.width_m / 2 + 0.6))
    if spec.kind == "ramp":
        Tr = pose((spec.ramp_distance_m, 0.0, 0.0), spec.ramp_yaw_deg)
        out.append((Tr, -0.5, spec.ramp_length_m + 1.8, -spec.ramp_width_m / 2 - 0.5, spec.ramp_width_m / 2 + 0.5))
        out.append(_corridor(sensor_xy, Tr[:3, 3], spec.ramp_width_m / 2 + 0.5))
    if spec.kind == "room" and spec.curb_height_m > 0:
        out.append((pose((spec.curb_distance_m, 0.0, 0.0)), -0.5, 2.5, -2.0, 2.0))
    out.append((pose((sensor_xy[0], sensor_xy[1], 0.0)), -1.2, 1.2, -1.2, 1.2))
    return out


def _corridor(a, b, half_width: float):
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b[:2] - a[:2]
    yaw = math.degrees(math.atan2(d[1], d[0]))
    return (pose((a[0], a[1], 0.0), yaw), 0.0, float(np.linalg.norm(d)), -half_width, half_width)


def _footprint_points(spec: SceneSpec) -> np.ndarray:
    """World xy points the room must enclose."""
    pts = [sensor_pose_W(spec)[:3, 3]]
    T = flight_pose_W(spec)
    if T is not None:
        s = spec.stairs
        x_end = (s.steps - 1) * s.run_m + s.landing_depth_m
        w = s.width_m / 2 + 0.1
        pts += list(transform(T, [[-0.3, -w, 0], [-0.3, w, 0], [x_end, -w, 0], [x_end, w, 0]]))
    if spec.kind == "ramp":
        Tr = pose((spec.ramp_distance_m, 0.0, 0.0), spec.ramp_yaw_deg)
        w = spec.ramp_width_m / 2
        L = spec.ramp_length_m + 1.5
        pts += list(transform(Tr, [[0, -w, 0], [0, w, 0], [L, -w, 0], [L, w, 0]]))
    if spec.kind == "room" and spec.curb_height_m > 0:
        pts += [np.array([spec.curb_distance_m + 2.0, 1.5, 0.0]), np.array([spec.curb_distance_m, -1.5, 0.0])]
    return np.array(pts)[:, :2]


def _inside(T, xmin, xmax, ymin, ymax, pts_W) -> np.ndarray:
    local = transform(np.linalg.inv(T), pts_W)
    return (local[:, 0] >= xmin) & (local[:, 0] <= xmax) & (local[:, 1] >= ymin) & (local[:, 1] <= ymax)


def _structure_top(spec: SceneSpec) -> float:
    top = 0.0
    if spec.kind in STAIR_KINDS:
        top = spec.stairs.height_m
    elif spec.kind == "ramp":
        top = spec.ramp_length_m * math.tan(math.radians(spec.ramp_angle_deg))
    return max(top, sensor_pose_W(spec)[2, 3] - 0.3, spec.curb_height_m)


def _add_flight(b: _Builder, spec: SceneSpec, T: np.ndarray, wall_top: float) -> None:
    s = spec.stairs
    n, h, r, hw = s.steps, s.rise_m, s.run_m, s.width_m / 2
    x_top = (n - 1) * r
    x_end = x_top + s.landing_depth_m
    for k in range(1, n + 1):
        x0, x1 = (k - 1) * r, k * r
        if s.open_risers and k < n:
            # a 4 cm slab per tread, seen through between the treads
            b.box(T, (x0, -hw, k * h - 0.04), (x1, hw, k * h), TREAD, k)
            continue
        b.quad_T(T, [[x0, -hw, (k - 1) * h], [x0, hw, (k - 1) * h], [x0, hw, k * h], [x0, -hw, k * h]], RISER, k)
        if k < n:
            b.quad_T(T, [[x0, -hw, k * h], [x1, -hw, k * h], [x1, hw, k * h], [x0, hw, k * h]], TREAD, k)
            if not s.side_walls:
                for y in (-hw, hw):
                    b.quad_T(T, [[x0, y, 0], [x1, y, 0], [x1, y, k * h], [x0, y, k * h]], SIDE)
    # the top landing: top, back and (without walls) sides
    H = n * h
    b.quad_T(T, [[x_top, -hw, H], [x_end, -hw, H], [x_end, hw, H], [x_top, hw, H]], LANDING)
    b.quad_T(T, [[x_end, -hw, 0], [x_end, hw, 0], [x_end, hw, H], [x_end, -hw, H]], SIDE)
    if not s.side_walls:
        for y in (-hw, hw):
            b.quad_T(T, [[x_top, y, 0], [x_end, y, 0], [x_end, y, H], [x_top, y, H]], SIDE)
    if s.open_risers and n > 1:
        for y in (-hw - 0.02, hw + 0.02):  # stringers carrying the slabs
            a = transform(T, [0.0, y, h / 2])
            e = transform(T, [x_top, y, n * h - h / 2])
            b.bar(a, e, 0.02, 0.12, SIDE)
    if s.side_walls:
        for y in (-hw, hw):
            b.quad_T(T, [[-0.05, y, 0], [x_end, y, 0], [x_end, y, wall_top], [-0.05, y, wall_top]], WALL)
    sides = {"none": (), "left": (1,), "right": (-1,), "both": (1, -1)}[s.railing]
    for sgn in sides:
        # posts stand on the treads just inside the edge; a wall rail sits a little off the wall
        y = sgn * (hw - (0.07 if s.side_walls else 0.04))
        top = s.railing_height_m - RAIL_HALF_M
        pts = [[-RAIL_EXTENSION_M, y, h + top], [0.0, y, h + top]]
        if n > 1:
            pts.append([x_top, y, H + top])
        pts.append([x_top + RAIL_EXTENSION_M, y, H + top])
        pts = transform(T, pts)
        for a, e in zip(pts[:-1], pts[1:]):
            b.bar(a, e, RAIL_HALF_M, RAIL_HALF_M, RAILING)
        if s.railing_posts and not s.side_walls:
            every = max(1, int(round(1.0 / r)))
            ks = sorted(set(list(range(1, n, every)) + [n - 1 if n > 1 else 1, n]))
            for k in ks:
                x = (k - 1) * r + (r / 2 if k < n else 0.1)
                z_base = k * h
                z_rail = h + x * h / r + top if k < n else H + top
                b.box(T, (x - RAIL_HALF_M, y - RAIL_HALF_M, z_base), (x + RAIL_HALF_M, y + RAIL_HALF_M, z_rail), POST)


def _add_ramp(b: _Builder, spec: SceneSpec) -> None:
    T = pose((spec.ramp_distance_m, 0.0, 0.0), spec.ramp_yaw_deg)
    L, hw = spec.ramp_length_m, spec.ramp_width_m / 2
    H = L * math.tan(math.radians(spec.ramp_angle_deg))
    top_depth = 1.5
    b.quad_T(T, [[0, -hw, 0], [L, -hw, H], [L, hw, H], [0, hw, 0]], RAMP)
    b.quad_T(T, [[L, -hw, H], [L + top_depth, -hw, H], [L + top_depth, hw, H], [L, hw, H]], RAMP)
    x_end = L + top_depth
    b.quad_T(T, [[x_end, -hw, 0], [x_end, hw, 0], [x_end, hw, H], [x_end, -hw, H]], SIDE)
    for y in (-hw, hw):
        b.quad_T(T, [[0, y, 0], [L + top_depth, y, 0], [L + top_depth, y, H], [L, y, H]], SIDE)


def build_mesh(spec: SceneSpec) -> SceneMesh:
    """Triangles of the whole scene, labelled, in an open3d RaycastingScene."""
    import open3d as o3d

    validate_spec(spec)
    rng = np.random.default_rng([int(spec.seed), 7])
    b = _Builder()
    T_WF = flight_pose_W(spec)
    S = sensor_pose_W(spec)
    top = _structure_top(spec)
    if spec.room:
        fp = _footprint_points(spec)
        lo = fp.min(axis=0) - rng.uniform(0.8, 2.5, 2)
        hi = fp.max(axis=0) + rng.uniform(0.8, 2.5, 2)
        ceiling = max(spec.ceiling_height_m, top + 2.1)
    else:
        lo = S[:2, 3] - 40.0
        hi = S[:2, 3] + 40.0
        ceiling = None
    wall_top = ceiling if ceiling is not None else top + 2.5
    b.poly([[lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0], [lo[0], hi[1], 0]], FLOOR)
    if spec.room:
        c = [[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]]
        for (x0, y0), (x1, y1) in zip(c, c[1:] + c[:1]):
            b.poly([[x0, y0, 0], [x1, y1, 0], [x1, y1, ceiling], [x0, y0, ceiling]], WALL)
        b.poly([[lo[0], lo[1], ceiling], [hi[0], lo[1], ceiling], [hi[0], hi[1], ceiling], [lo[0], hi[1], ceiling]],
               CEILING)
    if T_WF is not None:
        _add_flight(b, spec, T_WF, wall_top)
    if spec.kind == "ramp":
        _add_ramp(b, spec)
    if spec.kind == "room" and spec.curb_height_m > 0:
        w, d = rng.uniform(1.0, 3.0), rng.uniform(0.5, 2.0)
        T_curb = pose((spec.curb_distance_m, 0.0, 0.0), rng.uniform(-20, 20))
        b.box(T_curb, (0, -w / 2, 0), (d, w / 2, spec.curb_height_m), CURB)
    keepouts = _rect_keepouts(spec)
    placed = 0
    span_lo = lo + 0.3 if spec.room else S[:2, 3] - 6.0
    span_hi = hi - 0.3 if spec.room else S[:2, 3] + 6.0
    # a narrow room may leave no floor for boxes: then there are none
    room_for_boxes = bool(np.all(span_hi - span_lo > 1.2))
    for _ in range(40 * spec.clutter_boxes if room_for_boxes else 0):
        if placed >= spec.clutter_boxes:
            break
        sx, sy, sz = rng.uniform(0.3, 1.2), rng.uniform(0.3, 1.0), rng.uniform(0.3, 1.2)
        cx, cy = rng.uniform(span_lo[0] + 0.6, span_hi[0] - 0.6), rng.uniform(span_lo[1] + 0.6, span_hi[1] - 0.6)
        Tb = pose((cx, cy, 0.0), rng.uniform(0, 90))
        gx, gy = np.meshgrid(np.linspace(-sx / 2, sx / 2, 4), np.linspace(-sy / 2, sy / 2, 4))
        samples = transform(Tb, np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)])
        if spec.room and (np.any(samples[:, :2] < lo + 0.05) or np.any(samples[:, :2] > hi - 0.05)):
            continue
        if any(_inside(*ko, samples).any() for ko in keepouts):
            continue
        if rng.random() < 0.3:
            # a table: a level top at tread-like height on four legs, a classic false step
            tz = rng.uniform(0.7, 0.78)
            b.box(Tb, (-sx / 2, -sy / 2, tz - 0.03), (sx / 2, sy / 2, tz), BOX)
            for lx in (-sx / 2 + 0.03, sx / 2 - 0.03):
                for ly in (-sy / 2 + 0.03, sy / 2 - 0.03):
                    b.box(Tb, (lx - 0.02, ly - 0.02, 0.0), (lx + 0.02, ly + 0.02, tz - 0.03), BOX)
        else:
            b.box(Tb, (-sx / 2, -sy / 2, 0.0), (sx / 2, sy / 2, sz), BOX)
        placed += 1
    verts = np.concatenate(b.verts).astype(np.float64)
    tris = np.asarray(b.tris, dtype=np.int32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts.astype(np.float32)), o3d.core.Tensor(tris.astype(np.uint32)))
    legacy = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(tris))
    return SceneMesh(scene=scene, mesh=legacy, labels=np.asarray(b.cls, np.uint8), steps=np.asarray(b.step, np.int16),
                     vertices=verts, triangles=tris, spec=spec, flight_pose_W=T_WF, sensor_pose_W=S)
