#!/usr/bin/env python3
"""PointCloud2 codec speed: decode a 130,000-point Velodyne-layout cloud, rospy-style (bytes) and
rosbags-style (uint8 array), 50 times each, and encode it. Prints median and minimum milliseconds
(goal for decode: median < 5 ms).

Layout (velodyne_pointcloud's PointXYZIR plus a time field, point_step 32 with padding):
x, y, z FLOAT32 at 0, 4, 8; 4 bytes padding (PCL's PointXYZ is 16-byte aligned);
intensity FLOAT32 at 16; ring UINT16 at 20; 2 bytes padding; time FLOAT32 at 24; 4 bytes padding.
"""
from __future__ import annotations

import os
import statistics
import sys
import time
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

from stair_detector.io import pointcloud2 as pc2  # noqa: E402

N_POINTS = 130_000
REPEATS = 50
VELODYNE_FIELDS = [("x", 0, pc2.FLOAT32), ("y", 4, pc2.FLOAT32), ("z", 8, pc2.FLOAT32),
                   ("intensity", 16, pc2.FLOAT32), ("ring", 20, pc2.UINT16), ("time", 24, pc2.FLOAT32)]
VELODYNE_POINT_STEP = 32


def velodyne_cloud(n: int = N_POINTS, seed: int = 0, nan_fraction: float = 0.05):
    """(bytes, xyz) of a Velodyne-layout cloud with `nan_fraction` NaN returns."""
    rng = np.random.default_rng(seed)
    dtype = np.dtype({"names": [f[0] for f in VELODYNE_FIELDS],
                      "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
                      "offsets": [f[1] for f in VELODYNE_FIELDS], "itemsize": VELODYNE_POINT_STEP})
    a = np.zeros(n, dtype=dtype)
    xyz = rng.uniform(-20, 20, (n, 3)).astype(np.float32)
    xyz[rng.random(n) < nan_fraction] = np.nan
    a["x"], a["y"], a["z"] = xyz.T
    a["intensity"] = rng.uniform(0, 255, n)
    a["ring"] = np.arange(n) % 32
    a["time"] = np.linspace(0, 0.1, n)
    return a.tobytes(), xyz


def message(data) -> SimpleNamespace:
    fields = [SimpleNamespace(name=name, offset=off, datatype=dt, count=1) for name, off, dt in VELODYNE_FIELDS]
    return SimpleNamespace(height=1, width=N_POINTS, fields=fields, is_bigendian=False,
                           point_step=VELODYNE_POINT_STEP, row_step=VELODYNE_POINT_STEP * N_POINTS,
                           data=data, is_dense=False)


def timings_ms(fn, repeats: int = REPEATS) -> tuple:
    """(median, min) wall-clock milliseconds; min shows the cost without preemption by other jobs."""
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), min(times)


def main() -> int:
    data, xyz = velodyne_cloud()
    as_bytes = message(data)
    as_array = message(np.frombuffer(data, dtype=np.uint8))
    n_out = len(pc2.decode(as_bytes).xyz)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"bench_codec: {N_POINTS} points, point_step {VELODYNE_POINT_STEP}, {n_out} finite, {REPEATS} runs, "
          f"load average {load:.1f} on {os.cpu_count()} CPUs (decode goal: median < 5 ms)")
    rows = [
        ("decode xyz+intensity+ring+time, bytes (rospy)", lambda: pc2.decode(as_bytes)),
        ("decode xyz+intensity+ring+time, uint8 array (rosbags)", lambda: pc2.decode(as_array)),
        ("decode xyz only, bytes (rospy)", lambda: pc2.decode(as_bytes, fields=[])),
        ("decode organized xyz, bytes", lambda: pc2.decode(as_bytes, fields=[], keep_organized=True)),
    ]
    finite = xyz[np.isfinite(xyz).all(axis=1)]
    extra = {"intensity": np.ones(len(finite), np.float32), "ring": np.zeros(len(finite), np.uint16)}
    rows.append(("encode_fields_and_data xyz+intensity+ring", lambda: pc2.encode_fields_and_data(finite, extra)))
    rows.append(("encode_fields_and_data xyz", lambda: pc2.encode_fields_and_data(finite)))
    try:
        import sensor_msgs.msg  # noqa: F401  Debian's rospy messages, optional here
        rows.append(("encode -> rospy PointCloud2 xyz+intensity+ring", lambda: pc2.encode(finite, extra)))
    except ImportError:
        pass
    try:
        import rosbags  # noqa: F401
        rows.append(("encode -> rosbags PointCloud2 xyz+intensity+ring",
                     lambda: pc2.encode(finite, extra, msg_factory="rosbags")))
    except ImportError:
        pass
    print(f"  {'':55s} {'median':>8s} {'min':>8s}")
    for label, fn in rows:
        med, low = timings_ms(fn)
        print(f"  {label:55s} {med:8.2f} {low:8.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
