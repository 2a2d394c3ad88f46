"""What a detection returns. Metres and degrees; points and vectors in the input cloud's frame.

`to_dict()` gives the JSON contract shared by the CLI, the ROS node and the bag analysis; the point
arrays (floor points, stair points, railing points) stay out of it and feed the node's clouds and
markers.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

Vec3 = tuple  # (x, y, z) as floats


def _vec(v) -> Optional[list]:
    return None if v is None else [round(float(c), 4) for c in v]


def _num(v, digits=4):
    return None if v is None else round(float(v), digits)


def _empty_points() -> np.ndarray:
    return np.empty((0, 3))


@dataclass
class Floor:
    plane: tuple  # (a, b, c, d): a*x + b*y + c*z + d = 0, unit normal pointing up
    points: np.ndarray = field(default_factory=_empty_points, repr=False)  # (M, 3) floor points

    def to_dict(self) -> dict:
        return {"plane": [round(float(c), 5) for c in self.plane], "points": int(len(self.points))}


@dataclass
class Railing:
    side: str  # "left" (+y side of the frame, seen climbing) or "right"
    height_m: Optional[float]  # rail top above the nosing line; None when only its posts were seen
    start: Vec3  # rail end points, cloud frame
    end: Vec3
    points: np.ndarray = field(default_factory=_empty_points, repr=False)

    def to_dict(self) -> dict:
        return {"side": self.side, "height_m": _num(self.height_m, 3), "start": _vec(self.start),
                "end": _vec(self.end), "points": int(len(self.points))}


@dataclass
class Staircase:
    direction: str  # "up": the steps rise moving away from the sensor; "down": they fall
    steps: int  # visible steps
    rise_m: float
    run_m: float
    width_m: float
    slope_deg: float
    height_m: float  # floor (or landing) to the last visible nosing
    step_rises_m: list
    step_runs_m: list  # nosing-to-nosing, steps - 1 values
    first_nosing_left: Vec3
    first_nosing_right: Vec3
    left_edge_distance_m: float  # sensor to first_nosing_left
    right_edge_distance_m: float
    railing_left: bool
    railing_right: bool
    railing_height_m: Optional[float]
    plane: tuple  # envelope plane through the nosings (A, B, C, D), unit normal
    climb_direction: Vec3  # horizontal unit vector pointing up the flight
    confidence: float
    nosings: list = field(default_factory=list)  # [(left, right)] for every visible step, first first
    railings: list = field(default_factory=list)  # [Railing]
    points: np.ndarray = field(default_factory=_empty_points, repr=False)  # (K, 3) stair points
    step_index: np.ndarray = field(default_factory=lambda: np.empty(0, np.int32), repr=False)  # (K,) 1-based

    def to_dict(self) -> dict:
        return {
            "direction": self.direction,
            "steps": int(self.steps),
            "rise_m": _num(self.rise_m),
            "run_m": _num(self.run_m),
            "width_m": _num(self.width_m),
            "slope_deg": _num(self.slope_deg, 2),
            "height_m": _num(self.height_m),
            "step_rises_m": [_num(v) for v in self.step_rises_m],
            "step_runs_m": [_num(v) for v in self.step_runs_m],
            "first_nosing_left": _vec(self.first_nosing_left),
            "first_nosing_right": _vec(self.first_nosing_right),
            "left_edge_distance_m": _num(self.left_edge_distance_m),
            "right_edge_distance_m": _num(self.right_edge_distance_m),
            "railing_left": bool(self.railing_left),
            "railing_right": bool(self.railing_right),
            "railing_height_m": _num(self.railing_height_m, 3),
            "plane": [round(float(c), 5) for c in self.plane],
            "climb_direction": _vec(self.climb_direction),
            "confidence": _num(self.confidence, 3),
            "nosings": [[_vec(left), _vec(right)] for left, right in self.nosings],
            "railings": [r.to_dict() for r in self.railings],
        }


@dataclass
class DetectionResult:
    points_in: int  # finite points handed to the detector
    runtime_ms: float
    floor: Optional[Floor]
    staircases: list  # [Staircase], the most confident first
    up: Vec3  # unit up vector used, cloud frame
    method: str = "default"
    stage_ms: dict = field(default_factory=dict)  # time of each stage, for profiling

    def to_dict(self, source=None, frame_id=None, stamp=None) -> dict:
        return {
            "source": source,
            "frame_id": frame_id,
            "stamp": stamp,
            "method": self.method,
            "points_in": int(self.points_in),
            "runtime_ms": round(float(self.runtime_ms), 2),
            "up": _vec(self.up),
            "floor": None if self.floor is None else self.floor.to_dict(),
            "staircases": [s.to_dict() for s in self.staircases],
        }
