"""Scene simulator: staircases, ramps and rooms seen by a Velodyne HDL-32E or a tilting Hokuyo URG-04LX.

    spec = random_scene("ascending", seed=3)          # or SceneSpec(kind=..., stairs=StairSpec(...))
    frame = simulate(spec, sensor="hdl32e")            # points in the sensor frame + ground truth
    frame.truth.to_dict()                              # JSON-able truth

World frame W: z up, floor z = 0. An ascending flight's first riser is at x = start_distance_m,
climbing along +x, centred at y = lateral_offset_m, yawed by yaw_deg about that riser's centre.
A descending flight's drop edge is at x = start_distance_m and the sensor stands on its top landing.
Everything a frame returns is in its cloud's frame: the HDL-32E's sensor frame, or the tilting
URG's pan-tilt base frame (REP 103). Truth conventions (step numbering, left/right, a step visible
with VISIBLE_MIN_HITS = 8 returns on its riser or on the two levels it joins) are in
`stair_detector.simulate.truth`.
Deterministic: the same spec and seed give identical arrays. Core layer: numpy and open3d only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterator, Optional

import numpy as np

from .scenes import (KINDS, LABEL_NAMES, RAILINGS, SENSORS, STAIR_KINDS, SceneMesh, SceneSpec, SimulationError,
                     StairSpec, build_mesh, flight_pose_W, random_scene, scene_from_dict, sensor_pose_W,
                     transform, validate_spec)
from .sensors import (HDL32E_COLUMNS, HDL32E_NOISE_M, HDL32E_RANGE_MAX_M, HDL32E_RANGE_MIN_M, HDL32E_VERTICAL_DEG,
                      URG_ANGLE_INCREMENT_RAD, URG_ANGLE_MIN_RAD, URG_BEAMS, URG_RANGE_MAX_M, URG_RANGE_MIN_M,
                      URG_SCAN_HZ, Scan, TiltSweep, reproject, scan_hdl32e, scan_tilting_urg, urg_noise_sigma)
from .truth import VISIBLE_MIN_HITS, GroundTruth, compute_truth

__all__ = [
    "KINDS", "STAIR_KINDS", "SENSORS", "RAILINGS", "LABEL_NAMES", "VISIBLE_MIN_HITS", "SimulationError",
    "StairSpec", "SceneSpec", "SceneMesh", "Scan", "TiltSweep", "GroundTruth", "SimFrame",
    "random_scene", "validate_spec", "scene_from_dict", "build_mesh", "scan_hdl32e", "scan_tilting_urg",
    "reproject", "compute_truth", "simulate", "simulate_drive", "sensor_pose_W", "flight_pose_W",
    "HDL32E_VERTICAL_DEG", "HDL32E_COLUMNS", "HDL32E_NOISE_M", "HDL32E_RANGE_MIN_M", "HDL32E_RANGE_MAX_M",
    "URG_BEAMS", "URG_ANGLE_MIN_RAD", "URG_ANGLE_INCREMENT_RAD", "URG_RANGE_MIN_M", "URG_RANGE_MAX_M",
    "URG_SCAN_HZ", "urg_noise_sigma",
]

DRIVE_STOP_M = 1.0  # simulate_drive stops this far (horizontally) short of the flight


@dataclass
class SimFrame:
    points: np.ndarray  # (N, 3) float64, the cloud's frame (HDL-32E: sensor; URG: base)
    fields: dict  # extra per-point fields for PCD / PointCloud2: hdl32e {"ring": uint16, "intensity": float32}
    truth: GroundTruth
    spec: SceneSpec
    sensor: str
    labels: np.ndarray  # (N,) uint8 class each point hit (LABEL_NAMES)
    steps: np.ndarray  # (N,) int16 1-based flight riser / tread number, else 0
    sensor_pose_W: np.ndarray  # (4, 4) the cloud frame in the world
    sweep: Optional[TiltSweep] = None  # urg04lx: the raw scans
    scan: Optional[Scan] = field(default=None, repr=False)  # hdl32e: the raw scan
    stamp_s: float = 0.0  # time of the frame (simulate_drive), from the first one


def _check_sensor(sensor: str) -> None:
    if sensor not in SENSORS:
        raise SimulationError(f"sensor: {sensor!r} is not allowed; choose one of {', '.join(SENSORS)}")


def _frame(mesh: SceneMesh, sensor: str, T: np.ndarray, rng: np.random.Generator, seed: int,
           stamp_s: float = 0.0, urg_options: Optional[dict] = None) -> SimFrame:
    if sensor == "hdl32e":
        scan = scan_hdl32e(mesh, T, rng)
        truth = compute_truth(mesh, sensor, T, scan.points, scan.labels, scan.steps, seed, frame="sensor")
        return SimFrame(points=scan.points, fields={"ring": scan.ring, "intensity": scan.intensity}, truth=truth,
                        spec=mesh.spec, sensor=sensor, labels=scan.labels, steps=scan.steps, sensor_pose_W=T,
                        scan=scan, stamp_s=stamp_s)
    try:
        sweep = scan_tilting_urg(mesh, T, rng, **(urg_options or {}))
    except TypeError as exc:
        raise SimulationError(f"urg_options: {exc}") from None
    truth = compute_truth(mesh, sensor, T, sweep.points, sweep.labels, sweep.steps, seed, frame="base")
    return SimFrame(points=sweep.points, fields={}, truth=truth, spec=mesh.spec, sensor=sensor, labels=sweep.labels,
                    steps=sweep.steps, sensor_pose_W=T, sweep=sweep, stamp_s=stamp_s)


def _seed(spec: SceneSpec, seed) -> int:
    seed = spec.seed if seed is None else seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SimulationError(f"seed: {seed!r} must be a non-negative integer")
    return int(seed)


def simulate(spec: SceneSpec, sensor: str = "hdl32e", seed: Optional[int] = None,
             urg_options: Optional[dict] = None) -> SimFrame:
    """Build the scene, scan it once from the spec's sensor pose, and compute the truth.

    `seed` (default: spec.seed) seeds the sensor noise; the scene's clutter always follows spec.seed.
    For "urg04lx" the spec's sensor pose is the pan-tilt base's, and the cloud is one nod, by
    default 150 scans from -45 to +15 deg; `urg_options` are passed to scan_tilting_urg
    (tilt_min_deg, tilt_max_deg, tilt_period_s, laser_offset, scans_per_sweep).
    """
    _check_sensor(sensor)
    seed = _seed(spec, seed)
    mesh = build_mesh(spec)
    rng = np.random.default_rng([seed, 11])
    return _frame(mesh, sensor, mesh.sensor_pose_W, rng, seed, urg_options=urg_options)


def simulate_drive(spec: SceneSpec, n_frames: int, speed_mps: float = 0.3, rate_hz: float = 10.0,
                   seed: Optional[int] = None) -> Iterator[SimFrame]:
    """HDL-32E frames of a robot driving straight, level, towards the flight at `speed_mps`.

    The robot keeps the spec's orientation and drives horizontally towards the first riser's
    centre (descending: the drop edge's centre; no stairs: straight ahead), stopping DRIVE_STOP_M
    short of it; frames after the stop repeat the pose with fresh noise.
    """
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
        raise SimulationError(f"n_frames: {n_frames!r} must be a positive integer")
    if not (math.isfinite(speed_mps) and 0.0 <= speed_mps <= 5.0):
        raise SimulationError(f"speed_mps: {speed_mps} is out of range; allowed 0 to 5")
    if not (math.isfinite(rate_hz) and 0.1 <= rate_hz <= 100.0):
        raise SimulationError(f"rate_hz: {rate_hz} is out of range; allowed 0.1 to 100")
    seed = _seed(spec, seed)
    mesh = build_mesh(spec)
    T0 = mesh.sensor_pose_W
    if mesh.flight_pose_W is not None:
        s = spec.stairs
        target_F = [(s.steps - 1) * s.run_m, 0.0, 0.0] if spec.kind == "descending" else [0.0, 0.0, 0.0]
        target = transform(mesh.flight_pose_W, target_F)
        d = target[:2] - T0[:2, 3]
        dist = float(np.linalg.norm(d))
        heading = d / dist if dist > 1e-9 else np.zeros(2)
        travel = max(0.0, dist - DRIVE_STOP_M)
    else:
        fwd = T0[:2, 0]
        heading = fwd / max(np.linalg.norm(fwd), 1e-9)
        travel = 2.0
    rng = np.random.default_rng([seed, 12])

    def frames():
        for i in range(int(n_frames)):
            t = i / rate_hz
            T = T0.copy()
            T[:2, 3] += heading * min(speed_mps * t, travel)
            yield _frame(mesh, "hdl32e", T, rng, seed, stamp_s=t)

    return frames()
