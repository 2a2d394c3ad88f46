#!/usr/bin/env python3
"""Tilting-laser assembler speed: URG-04LX scans (683 beams, 10 % no return) nodding +-30 deg,
assembled into sweeps scan by scan (`SweepAssembler.add_scan`, the live node's path) and in
batches (`add_scans`, the offline bag path). Prints scans per second (goal: >= 5,000) and the
time of `PoseInterpolator.at_many` for one transform per scan.
"""
from __future__ import annotations

import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

from stair_detector.assembler import PoseInterpolator, SweepAssembler  # noqa: E402

BEAMS = 683
ANGLE_MIN = -2.0862
ANGLE_INCREMENT = 0.006136
RANGE_MIN, RANGE_MAX = 0.02, 5.6
SCANS = 5000
SWEEP_SCANS = 50
REPEATS = 3


def tilt_transforms(n: int) -> np.ndarray:
    """base <- laser for a laser nodding about its y axis, a triangle wave of SWEEP_SCANS scans."""
    phase = (np.arange(n) % (2 * SWEEP_SCANS)) / SWEEP_SCANS
    tilt = np.radians(-30 + 60 * np.where(phase < 1, phase, 2 - phase))
    c, s = np.cos(tilt), np.sin(tilt)
    t = np.zeros((n, 4, 4))
    t[:, 0, 0], t[:, 0, 2], t[:, 2, 0], t[:, 2, 2] = c, s, -s, c
    t[:, 1, 1] = t[:, 3, 3] = 1.0
    t[:, :3, 3] = (0.1, 0.0, 0.8)
    return t


def scans(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.3, 5.0, (n, BEAMS)).astype(np.float32)
    r[rng.random((n, BEAMS)) < 0.1] = np.inf
    return r


def rate(fn, n: int) -> float:
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return n / statistics.median(times)


def main() -> int:
    ranges = scans(SCANS)
    tfs = tilt_transforms(SCANS)
    stamps = np.arange(SCANS) * 0.1

    def one_by_one():
        a = SweepAssembler(max_scans=400, buffer_s=10.0)
        sweeps = 0
        for i in range(SCANS):
            sweeps += len(a.add_scan(stamps[i], ranges[i], ANGLE_MIN, ANGLE_INCREMENT, RANGE_MIN, RANGE_MAX,
                                     tfs[i]).sweeps)
        return sweeps

    def batched():
        a = SweepAssembler(max_scans=400, buffer_s=10.0)
        for lo in range(0, SCANS, 500):
            a.add_scans(stamps[lo:lo + 500], ranges[lo:lo + 500], ANGLE_MIN, ANGLE_INCREMENT, RANGE_MIN,
                        RANGE_MAX, tfs[lo:lo + 500])

    interp = PoseInterpolator(stamps[::5], tfs[::5])
    query = stamps + 0.01

    sweeps = one_by_one()
    print(f"assembler: {SCANS} scans x {BEAMS} beams, {sweeps} sweeps cut at tilt reversals")
    print(f"assembler add_scan (live path): {rate(one_by_one, SCANS):,.0f} scans/s (goal >= 5,000)")
    print(f"assembler add_scans (offline batches of 500): {rate(batched, SCANS):,.0f} scans/s")
    print(f"pose interpolation (slerp), one pose per scan: {rate(lambda: interp.at_many(query), SCANS):,.0f} poses/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
