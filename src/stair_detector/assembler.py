"""Tilting-laser assembly: 2D scans + the laser's pose over time -> 3D sweeps (numpy only).

A URG-04LX on a tilt unit gives one 2D line per scan; a sweep (the laser nodding from one end of
its travel to the other) of those lines, each put into a fixed frame with the laser's pose at the
scan's time, is one 3D cloud. This module does the arithmetic that laser_geometry's projection and
laser_assembler's rolling buffer do in C++, for the ROS node and for offline bag analysis alike:

- `project_scan`: LaserScan ranges -> (K, 3) points in the laser frame.
- `PoseInterpolator`: tf samples of one transform -> the transform at any time in between
  (translation linear, rotation slerp), None outside.
- `SweepAssembler`: scans + transforms -> complete sweeps (cut where the tilt reverses, at
  `max_scans`, or on demand), plus a rolling buffer answering time-window queries like
  laser_assembler's `assemble_scans2`.
"""
from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from .errors import StairDetectorError

_LOG = logging.getLogger(__name__)


class AssemblerError(StairDetectorError):
    """A scan or transform cannot be used (wrong ranges length, bad angles, non-finite pose)."""


# --------------------------------------------------------------------------------------------
# Scan projection

_TRIG_CACHE: dict = {}
_TRIG_CACHE_MAX = 16


def _check_scan_geometry(n: int, angle_min: float, angle_increment: float,
                         angle_max: Optional[float]) -> None:
    if not (math.isfinite(angle_min) and math.isfinite(angle_increment)) or angle_increment == 0.0:
        raise AssemblerError(f"scan rejected: angle_min {angle_min!r} and angle_increment {angle_increment!r} "
                             "must be finite and the increment non-zero")
    if angle_max is not None:
        if not math.isfinite(angle_max):
            raise AssemblerError(f"scan rejected: angle_max {angle_max!r} is not finite")
        expected = int(round((angle_max - angle_min) / angle_increment)) + 1
        if n != expected:
            raise AssemblerError(
                f"scan rejected: {n} ranges, but angle_min {angle_min:.6f} to angle_max {angle_max:.6f} "
                f"in steps of {angle_increment:.6f} rad gives {expected} beams")


def scan_trig(n: int, angle_min: float, angle_increment: float) -> tuple:
    """(cos, sin) of the n beam angles, cached: a laser's scans share one geometry."""
    key = (int(n), float(angle_min), float(angle_increment))
    hit = _TRIG_CACHE.get(key)
    if hit is None:
        angles = key[1] + key[2] * np.arange(key[0], dtype=np.float64)
        hit = (np.cos(angles), np.sin(angles))
        if len(_TRIG_CACHE) >= _TRIG_CACHE_MAX:
            _TRIG_CACHE.pop(next(iter(_TRIG_CACHE)))
        _TRIG_CACHE[key] = hit
    return hit


def _valid_ranges(r: np.ndarray, range_min: float, range_max: float) -> np.ndarray:
    # laser_geometry's rule: range_min <= r < range_max; NaN and inf compare False and drop out.
    with np.errstate(invalid="ignore"):
        return (r >= range_min) & (r < range_max)


def project_scan(ranges, angle_min: float, angle_increment: float, range_min: float, range_max: float,
                 angle_max: Optional[float] = None) -> np.ndarray:
    """(K, 3) float64 points in the laser frame (z = 0), beams in scan order.

    Beams whose range is NaN, inf or outside [range_min, range_max) are dropped; a scan of only
    such beams gives (0, 3). With `angle_max` (as a LaserScan has), the number of ranges must be
    round((angle_max - angle_min) / angle_increment) + 1, else AssemblerError says why.
    """
    r = np.asarray(ranges)
    if r.ndim != 1:
        raise AssemblerError(f"scan rejected: ranges must be one-dimensional, got shape {r.shape}")
    _check_scan_geometry(len(r), angle_min, angle_increment, angle_max)
    cos_a, sin_a = scan_trig(len(r), angle_min, angle_increment)
    keep = _valid_ranges(r, range_min, range_max)
    rk = r[keep]
    out = np.zeros((len(rk), 3))
    np.multiply(rk, cos_a[keep], out=out[:, 0])
    np.multiply(rk, sin_a[keep], out=out[:, 1])
    return out


def project_scans(ranges, angle_min: float, angle_increment: float, range_min: float, range_max: float,
                  angle_max: Optional[float] = None) -> tuple:
    """Many scans of one laser at once: ranges (S, N) -> (points (S, N, 3), valid (S, N))."""
    r = np.asarray(ranges)
    if r.ndim != 2:
        raise AssemblerError(f"scans rejected: ranges must be (scans, beams), got shape {r.shape}")
    _check_scan_geometry(r.shape[1], angle_min, angle_increment, angle_max)
    cos_a, sin_a = scan_trig(r.shape[1], angle_min, angle_increment)
    valid = _valid_ranges(r, range_min, range_max)
    rr = np.where(valid, r, 0.0)
    pts = np.zeros(r.shape + (3,))
    pts[..., 0] = rr * cos_a
    pts[..., 1] = rr * sin_a
    return pts, valid


# --------------------------------------------------------------------------------------------
# Rotations

def quat_to_matrix(q) -> np.ndarray:
    """(..., 4) quaternions (x, y, z, w), any norm -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - z * w)
    m[..., 0, 2] = 2 * (x * z + y * w)
    m[..., 1, 0] = 2 * (x * y + z * w)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - x * w)
    m[..., 2, 0] = 2 * (x * z - y * w)
    m[..., 2, 1] = 2 * (y * z + x * w)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def matrix_to_quat(m) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (x, y, z, w), w >= 0."""
    m = np.asarray(m, dtype=np.float64)
    # Shepperd's method, branch-free: compute all four candidates, keep the best conditioned.
    t = np.stack([1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                  1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
                  1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
                  1 + m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]], axis=-1)
    best = np.argmax(t, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(t, best[..., None], -1)[..., 0], 1e-300)) * 2
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s01, s02, s12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    cands = np.stack([
        np.stack([s / 4, s01 / s, s02 / s, d21 / s], -1),
        np.stack([s01 / s, s / 4, s12 / s, d02 / s], -1),
        np.stack([s02 / s, s12 / s, s / 4, d10 / s], -1),
        np.stack([d21 / s, d02 / s, d10 / s, s / 4], -1),
    ], axis=-2)
    q = np.take_along_axis(cands, best[..., None, None], -2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)


def slerp(q0, q1, u) -> np.ndarray:
    """Spherical interpolation of (..., 4) unit quaternions at fractions u (...,) in [0, 1]."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64).copy()
    u = np.asarray(u, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # the short way round
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    near = sin_t < 1e-9  # nearly equal rotations: linear interpolation is exact enough
    safe = np.where(near, 1.0, sin_t)
    w0 = np.where(near, 1 - u, np.sin((1 - u) * theta) / safe)
    w1 = np.where(near, u, np.sin(u * theta) / safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def make_transform(translation, quaternion) -> np.ndarray:
    """4x4 from translation (x, y, z) and quaternion (x, y, z, w); vectorised over leading axes."""
    t = np.asarray(translation, dtype=np.float64)
    r = quat_to_matrix(quaternion)
    out = np.zeros(r.shape[:-2] + (4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def invert_transform(t) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64)
    out = np.zeros_like(t)
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


class PoseInterpolator:
    """One transform sampled over time (a tf edge): the transform at any time between samples.

    stamps_s (T,) and transforms (T, 4, 4), in any order; a repeated stamp keeps the last sample.
    Translation is interpolated linearly, rotation by slerp between the two neighbouring samples.
    Outside [first stamp - tolerance_s, last stamp + tolerance_s] there is no answer (None),
    as tf2 refuses to extrapolate. `static=True` (tf_static) holds the last sample for all time.
    """

    def __init__(self, stamps_s, transforms, static: bool = False, tolerance_s: float = 0.0):
        stamps = np.asarray(stamps_s, dtype=np.float64).reshape(-1)
        tfs = np.asarray(transforms, dtype=np.float64).reshape(-1, 4, 4)
        if len(stamps) != len(tfs):
            raise AssemblerError(f"{len(stamps)} stamps for {len(tfs)} transforms")
        if len(stamps) == 0:
            raise AssemblerError("a pose interpolator needs at least one transform sample")
        if not (np.all(np.isfinite(stamps)) and np.all(np.isfinite(tfs))):
            raise AssemblerError("transform samples must be finite")
        order = np.argsort(stamps, kind="stable")
        stamps, tfs = stamps[order], tfs[order]
        last_of_run = np.append(stamps[1:] != stamps[:-1], True)
        self.stamps_s = stamps[last_of_run]
        self._t = tfs[last_of_run, :3, 3].copy()
        self._q = matrix_to_quat(tfs[last_of_run, :3, :3])
        # neighbouring samples on the same hemisphere, so slerp between them takes the short way
        for i in range(1, len(self._q)):
            if np.dot(self._q[i - 1], self._q[i]) < 0:
                self._q[i] = -self._q[i]
        self.static = bool(static)
        self.tolerance_s = float(tolerance_s)

    def __len__(self) -> int:
        return len(self.stamps_s)

    @property
    def start_s(self) -> float:
        return -math.inf if self.static else float(self.stamps_s[0])

    @property
    def end_s(self) -> float:
        return math.inf if self.static else float(self.stamps_s[-1])

    def at_many(self, stamps_s) -> tuple:
        """(transforms (M, 4, 4), valid (M,) bool); invalid rows are identity."""
        ts = np.asarray(stamps_s, dtype=np.float64).reshape(-1)
        if self.static:
            t = np.broadcast_to(self._t[-1], (len(ts), 3))
            q = np.broadcast_to(self._q[-1], (len(ts), 4))
            return make_transform(t, q), np.ones(len(ts), bool)
        s = self.stamps_s
        valid = (ts >= s[0] - self.tolerance_s) & (ts <= s[-1] + self.tolerance_s) & np.isfinite(ts)
        tc = np.clip(np.where(np.isfinite(ts), ts, s[0]), s[0], s[-1])
        if len(s) == 1:
            out = make_transform(np.broadcast_to(self._t[0], (len(ts), 3)),
                                 np.broadcast_to(self._q[0], (len(ts), 4)))
        else:
            hi = np.clip(np.searchsorted(s, tc, side="right"), 1, len(s) - 1)
            lo = hi - 1
            u = (tc - s[lo]) / (s[hi] - s[lo])
            trans = self._t[lo] + u[:, None] * (self._t[hi] - self._t[lo])
            out = make_transform(trans, slerp(self._q[lo], self._q[hi], u))
        out[~valid] = np.eye(4)
        return out, valid

    def at(self, stamp_s: float) -> Optional[np.ndarray]:
        """The 4x4 transform at stamp_s, or None outside the samples' time range."""
        tfs, valid = self.at_many([stamp_s])
        return tfs[0] if valid[0] else None

    __call__ = at


# --------------------------------------------------------------------------------------------
# Sweep assembly

@dataclass
class Sweep:
    """One assembled sweep: every point in the fixed frame, scans in time order."""
    points: np.ndarray  # (N, 3) float64
    stamp_s: float  # stamp of the last scan: the cloud is complete then
    start_s: float  # stamp of the first scan
    scans: int
    scan_index: np.ndarray = field(repr=False, default_factory=lambda: np.empty(0, np.int32))  # (N,) 0-based
    reason: str = "flush"  # why it ended: "reversal", "max_scans" or "flush"


@dataclass
class AddResult:
    """What adding one scan did."""
    sweeps: list  # [Sweep] completed by this scan (usually empty, sometimes one)
    points: int  # points the scan contributed
    reset: bool = False  # time jumped backwards: the sweep and the buffer were emptied first
    warning: Optional[str] = None


def _empty_sweep_arrays():
    return np.empty((0, 3)), np.empty(0, np.int32)


class SweepAssembler:
    """Accumulates projected scans in a fixed frame and cuts them into sweeps.

    A sweep ends when the tilt reverses direction (`cut_on_reversal`), when it holds `max_scans`
    scans, or when `flush()` is called. The direction is the laser's rotation between consecutive
    scans, measured in the laser's own frame (the tilt joint's axis is fixed there), so no tilt
    axis needs configuring; steps smaller than `min_step_rad` (dwell at the ends of travel) keep
    the current direction. The scan at the turning point ends the old sweep; scans that dwell
    after it begin the new one.

    Independently, a rolling buffer keeps the scans of the last `buffer_s` seconds (inf: no time
    limit) and at most `max_buffer_scans` (default `max_scans`, as laser_assembler's max_scans) for
    `assemble()`.
    A stamp older than the previous one (a bag played in a loop) resets the sweep and the buffer
    and says so in the returned AddResult and a logging warning.
    """

    def __init__(self, max_scans: int = 400, buffer_s: float = 10.0, cut_on_reversal: bool = True,
                 min_step_rad: float = 1e-4, max_buffer_scans: Optional[int] = None):
        if int(max_scans) < 1:
            raise AssemblerError(f"max_scans: {max_scans!r} is not allowed; expected at least 1")
        if not buffer_s >= 0.0:
            raise AssemblerError(f"buffer_s: {buffer_s!r} is not allowed; expected a number >= 0 (inf: no time limit)")
        self.max_scans = int(max_scans)
        self.buffer_s = float(buffer_s)
        self.cut_on_reversal = bool(cut_on_reversal)
        self.min_step_rad = float(min_step_rad)
        self.max_buffer_scans = int(max_buffer_scans if max_buffer_scans is not None else max_scans)
        self.reset()

    # -- state ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the sweep in progress, the direction and the rolling buffer."""
        self._stamps: list = []
        self._chunks: list = []
        self._last_moving = 0  # scans of the sweep up to the last one that moved in _dir
        self._dir = 0
        self._ref_axis: Optional[np.ndarray] = None
        self._prev_rot: Optional[np.ndarray] = None
        self._last_stamp = -math.inf
        self._buffer: deque = deque()

    @property
    def scans_in_sweep(self) -> int:
        return len(self._stamps)

    @property
    def buffered_scans(self) -> int:
        return len(self._buffer)

    @property
    def last_stamp_s(self) -> float:
        return self._last_stamp

    @property
    def sweep_start_s(self) -> float:
        """Stamp of the first scan of the sweep in progress (inf when it has none)."""
        return self._stamps[0] if self._stamps else math.inf

    @property
    def oldest_buffered_s(self) -> float:
        """Stamp of the oldest scan in the rolling buffer (inf when it is empty)."""
        return self._buffer[0][0] if self._buffer else math.inf

    # -- input ---------------------------------------------------------------------------------
    def add_scan(self, stamp_s: float, ranges, angle_min: float, angle_increment: float, range_min: float,
                 range_max: float, transform, angle_max: Optional[float] = None) -> AddResult:
        """Project one LaserScan, put it in the fixed frame with `transform` (fixed <- laser, 4x4).

        A scan that cannot be used raises AssemblerError (the assembler's state is unchanged).
        """
        pts = project_scan(ranges, angle_min, angle_increment, range_min, range_max, angle_max)
        return self.add_points(stamp_s, pts, transform)

    def add_points(self, stamp_s: float, points_laser, transform) -> AddResult:
        """Add one scan already projected into the laser frame, (K, 3)."""
        t = np.asarray(transform, dtype=np.float64)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise AssemblerError(f"scan at {stamp_s!r} s rejected: transform must be a finite 4x4 matrix")
        stamp_s = float(stamp_s)
        if not math.isfinite(stamp_s):
            raise AssemblerError(f"scan rejected: stamp {stamp_s!r} is not finite")
        p = np.asarray(points_laser, dtype=np.float64).reshape(-1, 3)
        rot = t[:3, :3]
        pts = p @ rot.T + t[:3, 3]
        return self._add(stamp_s, pts, rot)

    def add_scans(self, stamps_s, ranges, angle_min: float, angle_increment: float, range_min: float,
                  range_max: float, transforms, angle_max: Optional[float] = None) -> AddResult:
        """Many scans of one laser at once (offline): ranges (S, N), transforms (S, 4, 4).

        Projection and transformation are done for all scans in one go; the result gathers the
        sweeps completed on the way (a time jump inside the batch is reported as one reset).
        """
        stamps = np.asarray(stamps_s, dtype=np.float64).reshape(-1)
        tfs = np.asarray(transforms, dtype=np.float64)
        r = np.asarray(ranges)
        if r.ndim != 2 or len(r) != len(stamps) or tfs.shape != (len(stamps), 4, 4):
            raise AssemblerError(f"scans rejected: {len(stamps)} stamps, ranges {r.shape}, transforms {tfs.shape} "
                                 "do not match (expected (S,), (S, N), (S, 4, 4))")
        if not (np.all(np.isfinite(tfs)) and np.all(np.isfinite(stamps))):
            raise AssemblerError("scans rejected: stamps and transforms must be finite")
        _check_scan_geometry(r.shape[1], angle_min, angle_increment, angle_max)
        cos_a, sin_a = scan_trig(r.shape[1], angle_min, angle_increment)
        valid = _valid_ranges(r, range_min, range_max)
        rr = np.where(valid, r, 0.0)
        x, y = rr * cos_a, rr * sin_a
        fixed = np.empty(r.shape + (3,))
        for k in range(3):  # (S, N) planes: far cheaper than a batched matmul on (S, N, 3)
            np.multiply(tfs[:, k, 0, None], x, out=fixed[..., k])
            fixed[..., k] += tfs[:, k, 1, None] * y
            fixed[..., k] += tfs[:, k, 3, None]
        per_scan = np.split(fixed[valid], np.cumsum(valid.sum(axis=1))[:-1])
        total = AddResult(sweeps=[], points=0)
        for i in range(len(stamps)):
            res = self._add(float(stamps[i]), per_scan[i], tfs[i, :3, :3])
            total.sweeps.extend(res.sweeps)
            total.points += res.points
            if res.reset:
                total.reset, total.warning = True, res.warning
        return total

    def _add(self, stamp_s: float, pts: np.ndarray, rot: np.ndarray) -> AddResult:
        result = AddResult(sweeps=[], points=len(pts))
        if stamp_s < self._last_stamp:
            result.reset = True
            result.warning = (f"time jumped backwards from {self._last_stamp:.3f} s to {stamp_s:.3f} s "
                              "(a bag played in a loop?): sweep and scan buffer reset")
            _LOG.warning(result.warning)
            self.reset()
        self._last_stamp = stamp_s
        step = self._direction_step(rot)
        if step != 0 and self._dir != 0 and step != self._dir and self.cut_on_reversal and self._stamps:
            sweep = self._cut(self._last_moving, "reversal")
            if sweep is not None:
                result.sweeps.append(sweep)
        if step != 0:
            self._dir = step
        self._stamps.append(stamp_s)
        self._chunks.append(pts)
        if step != 0:
            self._last_moving = len(self._stamps)
        if len(self._stamps) >= self.max_scans:
            sweep = self._cut(len(self._stamps), "max_scans")
            if sweep is not None:
                result.sweeps.append(sweep)
        self._buffer_append(stamp_s, pts)
        return result

    def _direction_step(self, rot: np.ndarray) -> int:
        prev, self._prev_rot = self._prev_rot, rot
        if prev is None:
            return 0
        rel = prev.T @ rot
        # the rotation vector's direction, from the skew part (sin(angle) * axis)
        v = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]]) * 0.5
        if self._ref_axis is None:
            norm = float(np.linalg.norm(v))
            if norm <= self.min_step_rad:
                return 0
            self._ref_axis = v / norm
        d = float(v @ self._ref_axis)
        if abs(d) <= self.min_step_rad:
            return 0
        return 1 if d > 0 else -1

    def _cut(self, n: int, reason: str) -> Optional[Sweep]:
        """End the sweep after its first n scans; the rest begin the next sweep."""
        stamps, chunks = self._stamps[:n], self._chunks[:n]
        self._stamps, self._chunks = self._stamps[n:], self._chunks[n:]
        self._last_moving = 0
        if not stamps:
            return None
        return self._make_sweep(stamps, chunks, reason)

    @staticmethod
    def _make_sweep(stamps: Sequence[float], chunks: Sequence[np.ndarray], reason: str) -> Sweep:
        counts = np.fromiter((len(c) for c in chunks), dtype=np.int64, count=len(chunks))
        points = np.concatenate(chunks) if counts.sum() else np.empty((0, 3))
        index = np.repeat(np.arange(len(chunks), dtype=np.int32), counts)
        return Sweep(points=points, stamp_s=float(stamps[-1]), start_s=float(stamps[0]), scans=len(stamps),
                     scan_index=index, reason=reason)

    def flush(self) -> Optional[Sweep]:
        """End the sweep in progress now (e.g. at the end of a bag); None if it has no scans."""
        return self._cut(len(self._stamps), "flush")

    # -- rolling buffer ------------------------------------------------------------------------
    def _buffer_append(self, stamp_s: float, pts: np.ndarray) -> None:
        buf = self._buffer
        buf.append((stamp_s, pts))
        oldest = stamp_s - self.buffer_s
        while buf and (len(buf) > self.max_buffer_scans or buf[0][0] < oldest):
            buf.popleft()

    def assemble(self, begin_s: float, end_s: float) -> Sweep:
        """The buffered scans with begin_s <= stamp <= end_s, as laser_assembler's assemble_scans2."""
        sel = [(s, p) for s, p in self._buffer if begin_s <= s <= end_s]
        if not sel:
            pts, idx = _empty_sweep_arrays()
            return Sweep(points=pts, stamp_s=float(end_s), start_s=float(begin_s), scans=0, scan_index=idx,
                         reason="window")
        return self._make_sweep([s for s, _ in sel], [p for _, p in sel], "window")
