#!/usr/bin/env python3
"""Offline bag analysis throughput on the sample recording (simulated HDL-32E, 30 frames of about
69,000 points, out/demo/sample.bag; written on first use like `make demo`).

Prints frames/s of `analyze_bag` with --jobs 1 and 2 (goal: >= 15 frames/s with --jobs 2), the
detector's median time per frame, and the adapter's own ceiling: reading, deserializing and
decoding the frames without detection.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

from stair_detector.io.analyze import analyze_bag  # noqa: E402
from stair_detector.io.bags import BagReader  # noqa: E402
from stair_detector.io.pointcloud2 import decode  # noqa: E402

SAMPLE = Path("out") / "demo" / "sample.bag"
GOAL_FPS_JOBS2 = 15.0


def ensure_sample(path: Path) -> Path:
    if not path.is_file() or not Path(str(path) + ".truth.json").is_file():
        from stair_detector.io.recording import write_simulated_bag
        print(f"writing the sample recording {path} ...", flush=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        write_simulated_bag(path, sensor="hdl32e", seed=0)
        print(f"  written in {time.perf_counter() - start:.1f} s", flush=True)
    return path


def read_decode_fps(path: Path) -> tuple:
    """(frames/s, points per frame) of reading + deserializing + decoding alone."""
    start = time.perf_counter()
    n = points = 0
    with BagReader(path) as bag:
        topic = next(t.name for t in bag.topics if t.msgtype == "sensor_msgs/PointCloud2")
        for m in bag.messages(topic):
            points += len(decode(m.deserialize(), fields=()).xyz)
            n += 1
    return n / (time.perf_counter() - start), points / max(n, 1)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bag", type=Path, default=SAMPLE, help=f"recording (default {SAMPLE})")
    parser.add_argument("--jobs", type=int, nargs="+", default=[1, 2], help="job counts to measure")
    parser.add_argument("--end", type=float, default=None, help="only the first END seconds of the bag")
    args = parser.parse_args(argv)

    bag = ensure_sample(args.bag)
    fps, points = read_decode_fps(bag)
    print(f"{bag}: read + deserialize + decode only: {fps:.1f} frames/s ({points:.0f} points/frame)")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for jobs in args.jobs:
            start = time.perf_counter()
            summary = analyze_bag(bag, Path(tmp) / f"jobs{jobs}", jobs=jobs, progress=False, end_s=args.end)
            total = time.perf_counter() - start
            results[jobs] = summary.frames_per_s
            st = summary.staircase
            seen = f"staircase in {st['frames_seen']}/{summary.frames} frames" if st else "no staircase"
            print(f"--jobs {jobs}: {summary.frames} frames, {summary.frames_per_s:.2f} frames/s over the frames "
                  f"({total:.1f} s with report and summary); detect median {summary.detect_ms_median} ms; {seen}")
    if 2 in results:
        verdict = "meets" if results[2] >= GOAL_FPS_JOBS2 else "misses"
        print(f"goal >= {GOAL_FPS_JOBS2:.0f} frames/s with --jobs 2: {verdict} it ({results[2]:.2f} frames/s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
