"""Ray-cast models of the thesis's two sensors: a Velodyne HDL-32E and a tilting Hokuyo URG-04LX.

Both cast their beams into a SceneMesh's open3d RaycastingScene and add Gaussian range noise
along each beam, so the direction of every return is the exact beam direction.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .scenes import (BOX, CEILING, CURB, FLOOR, LANDING, POST, RAILING, RAMP, RISER, SIDE, TREAD, WALL,
                     SceneMesh, SimulationError, pose, transform)

# HDL-32E user's manual: 32 lasers from -30.67 to +10.67 deg, 1.33 deg apart (4/3 deg exactly).
HDL32E_VERTICAL_DEG = np.round(-30.67 + np.arange(32) * (4.0 / 3.0), 2)
HDL32E_COLUMNS = 2170  # ~0.166 deg azimuth steps at 10 Hz (the manual's 0.16 deg at 5 Hz, 0.4 at 20 Hz)
HDL32E_RANGE_MIN_M = 0.5  # the manual says 1 m nominal; closer returns do occur
HDL32E_RANGE_MAX_M = 70.0
HDL32E_NOISE_M = 0.02

# URG-04LX: 240 deg field in 683 beams, 10 Hz, 0.02 to 5.6 m.
URG_BEAMS = 683
URG_ANGLE_MIN_RAD = -math.radians(120.0)
URG_ANGLE_INCREMENT_RAD = math.radians(240.0 / (URG_BEAMS - 1))
URG_RANGE_MIN_M = 0.02
URG_RANGE_MAX_M = 5.6
URG_SCAN_HZ = 10.0
URG_LASER_HEIGHT_M = 0.1  # laser above the pan-tilt foot, on the tilt axis' vertical

# Reflectivity by class, for a plausible intensity.
_REFLECTIVITY = np.zeros(16, np.float32)
for _c, _r in ((FLOOR, 0.30), (TREAD, 0.35), (RISER, 0.40), (LANDING, 0.35), (WALL, 0.60), (CEILING, 0.70),
               (RAILING, 0.85), (POST, 0.80), (BOX, 0.50), (RAMP, 0.35), (SIDE, 0.45), (CURB, 0.40)):
    _REFLECTIVITY[_c] = _r


@dataclass
class Scan:
    """One HDL-32E revolution."""
    points: np.ndarray  # (N, 3) float64, sensor frame (x forward, y left, z up)
    ring: np.ndarray  # (N,) uint16, 0 = lowest beam
    intensity: np.ndarray  # (N,) float32, 0-255
    labels: np.ndarray  # (N,) uint8 class hit (scenes.LABEL_NAMES)
    steps: np.ndarray  # (N,) int16 1-based step of a tread / riser hit, else 0
    column: np.ndarray  # (N,) uint16 azimuth column
    sensor_pose_W: np.ndarray  # (4, 4)


@dataclass
class TiltSweep:
    """One nod of a tilting URG-04LX: raw scans plus their direct 3D cloud in the base frame."""
    stamps_s: np.ndarray  # (S,) time of each scan from the sweep start
    ranges: np.ndarray  # (S, 683) float32, inf = no return
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    laser_poses_base: np.ndarray  # (S, 4, 4) laser pose in the base frame at each scan
    tilt_deg: np.ndarray  # (S,) tilt of each scan, positive = nose up
    points: np.ndarray  # (N, 3) float64, base frame: the finite returns, scan by scan, beam by beam
    labels: np.ndarray  # (N,) uint8
    steps: np.ndarray  # (N,) int16
    scan_index: np.ndarray  # (N,) int32
    beam_index: np.ndarray  # (N,) int32
    base_pose_W: np.ndarray  # (4, 4)

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.ranges.shape[1])

    def to_points(self) -> np.ndarray:
        """Re-project `ranges` with `laser_poses_base`: the same cloud as `points`."""
        return reproject(self.ranges, self.angle_min, self.angle_increment, self.laser_poses_base)


def reproject(ranges: np.ndarray, angle_min: float, angle_increment: float, laser_poses: np.ndarray) -> np.ndarray:
    """(S, B) ranges and (S, 4, 4) laser poses -> (N, 3) finite points in the poses' parent frame."""
    ranges = np.asarray(ranges)
    a = angle_min + angle_increment * np.arange(ranges.shape[1])
    scan_i, beam_i = np.nonzero(np.isfinite(ranges))
    r = ranges[scan_i, beam_i].astype(np.float64)
    local = np.stack([r * np.cos(a[beam_i]), r * np.sin(a[beam_i]), np.zeros_like(r)], axis=1)
    P = laser_poses[scan_i]
    return np.einsum("nij,nj->ni", P[:, :3, :3], local) + P[:, :3, 3]


def _cast(mesh: SceneMesh, origins_W: np.ndarray, dirs_W: np.ndarray):
    import open3d as o3d

    rays = np.concatenate([origins_W, dirs_W], axis=1).astype(np.float32)
    ans = mesh.scene.cast_rays(o3d.core.Tensor(rays))
    t = ans["t_hit"].numpy().astype(np.float64)
    prim = ans["primitive_ids"].numpy().astype(np.int64)
    normals = ans["primitive_normals"].numpy().astype(np.float64)
    hit = np.isfinite(t)
    cls = np.zeros(len(t), np.uint8)
    step = np.zeros(len(t), np.int16)
    cls[hit] = mesh.labels[prim[hit]]
    step[hit] = mesh.steps[prim[hit]]
    return t, cls, step, normals


def _check_pose(name: str, T) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise SimulationError(f"{name}: expected a finite 4x4 pose, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
        raise SimulationError(f"{name}: the rotation part is not orthonormal")
    return T


def hdl32e_directions(columns: int = HDL32E_COLUMNS) -> tuple:
    """(32*columns, 3) unit beam directions in the sensor frame, column by column, with ring and column."""
    el = np.radians(HDL32E_VERTICAL_DEG)
    az = np.arange(columns) * (2 * math.pi / columns)
    col, ring = np.meshgrid(np.arange(columns), np.arange(32), indexing="ij")
    col, ring = col.ravel(), ring.ravel()
    ce = np.cos(el[ring])
    d = np.stack([ce * np.cos(az[col]), ce * np.sin(az[col]), np.sin(el[ring])], axis=1)
    return d, ring.astype(np.uint16), col.astype(np.uint16)


def scan_hdl32e(mesh: SceneMesh, sensor_pose_W, rng: np.random.Generator, spin_hz: float = 10.0) -> Scan:
    """One HDL-32E revolution from `sensor_pose_W`; no returns (sky, out of range) are dropped."""
    T = _check_pose("sensor_pose_W", sensor_pose_W)
    if not (5.0 <= spin_hz <= 20.0):
        raise SimulationError(f"spin_hz: {spin_hz} is out of range; the HDL-32E spins at 5 to 20 Hz")
    # the firing rate is fixed, so the azimuth step grows with the spin rate
    d_S, ring, col = hdl32e_directions(int(round(HDL32E_COLUMNS * 10.0 / spin_hz)))
    R = T[:3, :3]
    d_W = d_S @ R.T
    t, cls, step, normals = _cast(mesh, np.broadcast_to(T[:3, 3], d_W.shape), d_W)
    r = t + rng.normal(0.0, HDL32E_NOISE_M, len(t))
    keep = np.isfinite(t) & (t >= HDL32E_RANGE_MIN_M) & (t <= HDL32E_RANGE_MAX_M)
    keep &= (r >= HDL32E_RANGE_MIN_M) & (r <= HDL32E_RANGE_MAX_M)
    cos_inc = np.abs(np.einsum("ij,ij->i", normals[keep], d_W[keep]))
    refl = _REFLECTIVITY[cls[keep]]
    inten = 255.0 * refl * (0.25 + 0.75 * cos_inc) / (1.0 + 0.02 * t[keep])
    inten *= rng.lognormal(0.0, 0.1, len(inten))
    return Scan(points=d_S[keep] * r[keep, None], ring=ring[keep], intensity=np.clip(inten, 0, 255).astype(np.float32),
                labels=cls[keep], steps=step[keep], column=col[keep], sensor_pose_W=T)


def urg_noise_sigma(r: np.ndarray) -> np.ndarray:
    """URG-04LX accuracy: 10 mm below 1 m, 1 % of the range beyond."""
    return np.where(r < 1.0, 0.01, 0.01 * r)


def scan_tilting_urg(mesh: SceneMesh, base_pose_W, rng: np.random.Generator, tilt_min_deg: float = -45.0,
                     tilt_max_deg: float = 15.0, tilt_period_s: Optional[float] = None,
                     laser_offset: Optional[np.ndarray] = None, scans_per_sweep: Optional[int] = None) -> TiltSweep:
    """One nod (tilt_min to tilt_max) of a URG-04LX on a pan-tilt unit standing at `base_pose_W`.

    The tilt joint pitches about the base's y axis through the base origin; `laser_offset` is the
    base->laser transform at zero tilt (default: 0.1 m straight up). A sweep is half the nod period:
    scans_per_sweep = tilt_period_s / 2 * 10 Hz (default 150 scans, a 30 s period). Each scan is
    taken at one instant.
    """
    T = _check_pose("base_pose_W", base_pose_W)
    if not (-90.0 <= tilt_min_deg < tilt_max_deg <= 90.0):
        raise SimulationError(f"tilt_min_deg/tilt_max_deg: {tilt_min_deg}/{tilt_max_deg}; "
                              "need -90 <= tilt_min_deg < tilt_max_deg <= 90")
    if scans_per_sweep is None:
        period = 30.0 if tilt_period_s is None else float(tilt_period_s)
        if not (0.4 <= period <= 600.0):
            raise SimulationError(f"tilt_period_s: {tilt_period_s} is out of range; allowed 0.4 to 600 s")
        scans_per_sweep = int(round(period / 2.0 * URG_SCAN_HZ))
    elif tilt_period_s is not None and abs(tilt_period_s / 2.0 * URG_SCAN_HZ - scans_per_sweep) > 1.0:
        raise SimulationError(f"tilt_period_s/scans_per_sweep: {tilt_period_s} s does not give {scans_per_sweep} "
                              f"scans per sweep at {URG_SCAN_HZ:g} Hz; give one of the two")
    if isinstance(scans_per_sweep, bool) or not isinstance(scans_per_sweep, (int, np.integer)) \
            or not (2 <= scans_per_sweep <= 5000):
        raise SimulationError(f"scans_per_sweep: {scans_per_sweep!r} is out of range; allowed 2 to 5000")
    off = pose((0.0, 0.0, URG_LASER_HEIGHT_M)) if laser_offset is None else _check_pose("laser_offset", laser_offset)
    S = int(scans_per_sweep)
    tilt = np.linspace(tilt_min_deg, tilt_max_deg, S)
    laser_poses = np.stack([pose((0, 0, 0), 0.0, a) @ off for a in tilt])
    stamps = np.arange(S) / URG_SCAN_HZ
    a = URG_ANGLE_MIN_RAD + URG_ANGLE_INCREMENT_RAD * np.arange(URG_BEAMS)
    d_L = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
    P_W = T @ laser_poses  # (S, 4, 4) laser in the world
    d_W = np.einsum("sij,bj->sbi", P_W[:, :3, :3], d_L).reshape(-1, 3)
    o_W = np.repeat(P_W[:, :3, 3], URG_BEAMS, axis=0)
    t, cls, step, _ = _cast(mesh, o_W, d_W)
    inside = np.isfinite(t) & (t >= URG_RANGE_MIN_M) & (t <= URG_RANGE_MAX_M)
    r = np.full(len(t), np.inf)
    r[inside] = t[inside] + rng.normal(0.0, 1.0, int(inside.sum())) * urg_noise_sigma(t[inside])
    r[(r < URG_RANGE_MIN_M) | (r > URG_RANGE_MAX_M)] = np.inf
    ranges = r.astype(np.float32).reshape(S, URG_BEAMS)
    flat = np.isfinite(ranges.ravel())
    scan_i, beam_i = np.nonzero(np.isfinite(ranges))
    # the direct cloud from the world rays, independently of reproject(): an assembler test can
    # compare the two
    r32 = ranges.ravel()[flat].astype(np.float64)
    points = transform(np.linalg.inv(T), o_W[flat] + d_W[flat] * r32[:, None])
    return TiltSweep(stamps_s=stamps, ranges=ranges, angle_min=URG_ANGLE_MIN_RAD,
                     angle_increment=URG_ANGLE_INCREMENT_RAD, range_min=URG_RANGE_MIN_M, range_max=URG_RANGE_MAX_M,
                     laser_poses_base=laser_poses, tilt_deg=tilt,
                     points=points, labels=cls[flat], steps=step[flat], scan_index=scan_i.astype(np.int32),
                     beam_index=beam_i.astype(np.int32), base_pose_W=T)
