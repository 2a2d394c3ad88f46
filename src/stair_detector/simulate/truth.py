"""Ground truth of a simulated frame, in the frame of its cloud (HDL-32E: sensor; URG: pan-tilt base).

Steps are numbered from the sensor: step 1 is the nearest. Ascending (and pitched) flights count
from the first riser ahead of the sensor; step k is riser k with tread k on top (the top step's
tread is the first run_m of the landing). Descending flights count from the top: step k is the
k-th drop edge going down (nosing k, the top of that riser) with the tread below it (the lowest
step's tread is the first run_m of floor in front of the flight).

`left` is the +y side of the flight's own frame facing along it from the sensor (climbing for an
ascending flight, going down for a descending one): for a flight in front of the sensor that is
the sensor's +y side. A StairSpec's railing "left" is the climbing left, so a descending flight's
truth swaps it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .scenes import FLOOR, LANDING, POST, RAILING, RISER, STAIR_KINDS, TREAD, SceneMesh, transform

# a step is visible when its riser got this many returns, or the two levels it joins did together,
# each at least half of it: the detector's own rule for a step it has seen
# (StairsConfig.min_step_points, default 8; pipeline._measure). The level the robot stands on is
# always seen but adds nothing: the detector takes it for the floor, not for a step's level
VISIBLE_MIN_HITS = 8
VISIBLE_LEVEL_MIN_HITS = max(VISIBLE_MIN_HITS // 2, 3)


def step_seen(riser_hits: int, upper_hits: int, lower_hits: int, standing_level: Optional[str] = None) -> bool:
    """The detector's rule: riser k alone, or the levels below and above it (standing_level "upper"
    or "lower": that one is the robot's own floor or landing, seen but not counted)."""
    if riser_hits >= VISIBLE_MIN_HITS:
        return True
    if standing_level == "upper":
        return lower_hits >= VISIBLE_MIN_HITS
    if standing_level == "lower":
        return upper_hits >= VISIBLE_MIN_HITS
    return min(upper_hits, lower_hits) >= VISIBLE_LEVEL_MIN_HITS and upper_hits + lower_hits >= VISIBLE_MIN_HITS


def _r(v, digits=4):
    return None if v is None else round(float(v), digits)


def _vec(v, digits=4):
    return None if v is None else [round(float(c), digits) for c in v]


@dataclass
class GroundTruth:
    kind: str
    sensor: str
    seed: int
    frame: str  # "sensor" (HDL-32E) or "base" (tilting URG: the pan-tilt foot)
    is_staircase: bool
    up: tuple  # gravity up, cloud frame
    floor_plane: tuple  # (a, b, c, d), unit normal up: the floor the robot stands on (descending: the landing)
    points_total: int
    direction: Optional[str] = None  # "up" | "down"
    rise_m: Optional[float] = None
    run_m: Optional[float] = None
    width_m: Optional[float] = None
    steps_total: Optional[int] = None  # all risers of the flight
    steps_ahead: Optional[int] = None  # steps from the first one ahead of the sensor to the end
    first_step_index: Optional[int] = None  # flight riser number (1 = bottom) of step 1
    steps_visible: Optional[int] = None  # consecutive visible steps from first_visible_step
    first_visible_step: Optional[int] = None  # 1 unless the nearest steps are hidden (e.g. a pitched HDL's blind zone)
    slope_deg: Optional[float] = None
    height_m: Optional[float] = None  # steps_total * rise_m
    visible_height_m: Optional[float] = None  # steps_visible * rise_m
    railing_left: Optional[bool] = None
    railing_right: Optional[bool] = None
    railing_height_m: Optional[float] = None
    railing_left_hits: Optional[int] = None  # returns on the left railing (rail and posts): 0 = out of sight
    railing_right_hits: Optional[int] = None
    first_nosing_left: Optional[tuple] = None
    first_nosing_right: Optional[tuple] = None
    climb_direction: Optional[tuple] = None  # horizontal unit vector up the flight, cloud frame
    nosings: list = field(default_factory=list)  # [(left, right)] of steps 1.. in order
    step_tread_hits: Optional[list] = None
    step_riser_hits: Optional[list] = None
    ramp_angle_deg: Optional[float] = None
    sensor_pose_W: Optional[np.ndarray] = None
    visible_min_hits: int = VISIBLE_MIN_HITS

    def to_dict(self) -> dict:
        return {
            "kind": self.kind, "sensor": self.sensor, "seed": int(self.seed), "frame": self.frame,
            "is_staircase": bool(self.is_staircase), "direction": self.direction,
            "rise_m": _r(self.rise_m), "run_m": _r(self.run_m), "width_m": _r(self.width_m),
            "steps_total": self.steps_total, "steps_ahead": self.steps_ahead,
            "first_step_index": self.first_step_index, "steps_visible": self.steps_visible,
            "first_visible_step": self.first_visible_step,
            "slope_deg": _r(self.slope_deg, 3), "height_m": _r(self.height_m),
            "visible_height_m": _r(self.visible_height_m),
            "railing_left": self.railing_left, "railing_right": self.railing_right,
            "railing_height_m": _r(self.railing_height_m, 3),
            "railing_left_hits": self.railing_left_hits, "railing_right_hits": self.railing_right_hits,
            "first_nosing_left": _vec(self.first_nosing_left), "first_nosing_right": _vec(self.first_nosing_right),
            "climb_direction": _vec(self.climb_direction, 5), "up": _vec(self.up, 5),
            "floor_plane": _vec(self.floor_plane, 5),
            "nosings": [[_vec(a), _vec(b)] for a, b in self.nosings],
            "step_tread_hits": self.step_tread_hits, "step_riser_hits": self.step_riser_hits,
            "visible_min_hits": int(self.visible_min_hits), "ramp_angle_deg": _r(self.ramp_angle_deg, 3),
            "points_total": int(self.points_total),
            "sensor_pose_world": None if self.sensor_pose_W is None else
            [[round(float(v), 6) for v in row] for row in self.sensor_pose_W],
        }


def _plane_in(T_SW: np.ndarray, z_W: float) -> tuple:
    n = T_SW[:3, :3] @ np.array([0.0, 0.0, 1.0])
    p = transform(T_SW, [0.0, 0.0, z_W])
    return tuple(float(v) for v in (*n, -float(n @ p)))


def compute_truth(mesh: SceneMesh, sensor: str, sensor_pose_W: np.ndarray, points: np.ndarray, labels: np.ndarray,
                  steps: np.ndarray, seed: int, frame: str = "sensor") -> GroundTruth:
    """Truth of one cloud (`points` in the frame at `sensor_pose_W`, with their hit labels)."""
    spec = mesh.spec
    T_SW = np.linalg.inv(sensor_pose_W)
    up = tuple(float(v) for v in T_SW[:3, :3] @ np.array([0.0, 0.0, 1.0]))
    gt = GroundTruth(kind=spec.kind, sensor=sensor, seed=int(seed), frame=frame, is_staircase=False, up=up,
                     floor_plane=_plane_in(T_SW, 0.0), points_total=int(len(points)),
                     sensor_pose_W=np.array(sensor_pose_W, dtype=float))
    if spec.kind == "ramp":
        gt.ramp_angle_deg = float(spec.ramp_angle_deg)
    if spec.kind not in STAIR_KINDS:
        return gt
    s = spec.stairs
    T_WF = mesh.flight_pose_W
    T_SF = T_SW @ T_WF
    n, h, r, hw = s.steps, s.rise_m, s.run_m, s.width_m / 2
    descending = spec.kind == "descending"
    if descending:
        gt.floor_plane = _plane_in(T_SW, s.height_m)
    sensor_F = transform(np.linalg.inv(T_WF), sensor_pose_W[:3, 3])
    # points in the flight frame, to split the landing / floor into the top / bottom step's tread
    pts_F = transform(np.linalg.inv(T_SF), points) if len(points) else np.empty((0, 3))
    on_flight = np.abs(pts_F[:, 1]) <= hw if len(points) else np.zeros(0, bool)
    if descending:
        order = list(range(n, 0, -1))  # flight risers, top first
        first = n
        side = -1.0  # facing down the flight, the sensor's left is the flight's -y
    else:
        ahead = [k for k in range(1, n + 1) if (k - 1) * r > sensor_F[0] + 1e-9]
        order = ahead
        first = ahead[0] if ahead else None
        side = 1.0
    # returns on level k: the floor's run in front of riser 1 (k = 0), tread k, the landing's first run (k = n)
    x0 = (n - 1) * r
    level_hits = ([int(np.count_nonzero((labels == FLOOR) & on_flight & (pts_F[:, 0] >= -r) & (pts_F[:, 0] < 0)))]
                  + [int(np.count_nonzero((labels == TREAD) & (steps == k))) for k in range(1, n)]
                  + [int(np.count_nonzero((labels == LANDING) & (pts_F[:, 0] >= x0) & (pts_F[:, 0] < x0 + r)))])
    tread_hits, riser_hits, nosings, seen = [], [], [], []
    for k in order:
        riser = int(np.count_nonzero((labels == RISER) & (steps == k)))
        # the tread a step leads onto: the one below its drop going down, the one on top going up
        tread_hits.append(level_hits[k - 1] if descending else level_hits[k])
        riser_hits.append(riser)
        # the robot stands on the landing above a descending flight, on the floor or on the tread
        # before the first riser ahead of an ascending one
        standing = None if k != first else "upper" if descending else "lower"
        seen.append(step_seen(riser, level_hits[k], level_hits[k - 1], standing))
        left = transform(T_SF, [(k - 1) * r, side * hw, k * h])
        right = transform(T_SF, [(k - 1) * r, -side * hw, k * h])
        nosings.append((tuple(left), tuple(right)))
    first_seen = seen.index(True) if any(seen) else None
    if not descending and first_seen and tread_hits[first_seen - 1] >= VISIBLE_MIN_HITS:
        # a tread seen well stands on its riser even when that riser and the level before it are
        # hidden under the sensor (a robot pitched on the flight), as the detector reads it
        seen[first_seen - 1] = True
    first_visible = seen.index(True) + 1 if any(seen) else None
    visible = 0
    if first_visible is not None:
        for ok in seen[first_visible - 1:]:
            if not ok:
                break
            visible += 1
    climb = T_SF[:3, :3] @ np.array([1.0, 0.0, 0.0])
    rail_plus = s.railing in ("left", "both")  # the flight's +y (climbing left)
    rail_minus = s.railing in ("right", "both")
    gt.is_staircase = True
    gt.direction = "down" if descending else "up"
    gt.rise_m, gt.run_m, gt.width_m = float(h), float(r), float(s.width_m)
    gt.steps_total = int(n)
    gt.steps_ahead = len(order)
    gt.first_step_index = first
    gt.steps_visible = visible
    gt.first_visible_step = first_visible
    gt.slope_deg = math.degrees(math.atan2(h, r))
    gt.height_m = n * h
    gt.visible_height_m = visible * h
    gt.railing_left = rail_minus if descending else rail_plus
    gt.railing_right = rail_plus if descending else rail_minus
    on_rail = (labels == RAILING) | (labels == POST)
    hits_plus = int(np.count_nonzero(on_rail & (pts_F[:, 1] > 0))) if len(points) else 0
    hits_minus = int(np.count_nonzero(on_rail & (pts_F[:, 1] < 0))) if len(points) else 0
    gt.railing_left_hits = hits_minus if descending else hits_plus
    gt.railing_right_hits = hits_plus if descending else hits_minus
    gt.railing_height_m = float(s.railing_height_m) if s.railing != "none" else None
    gt.nosings = nosings
    if nosings:
        gt.first_nosing_left, gt.first_nosing_right = nosings[0]
    gt.climb_direction = tuple(float(v) for v in climb)
    gt.step_tread_hits = tread_hits
    gt.step_riser_hits = riser_hits
    return gt
