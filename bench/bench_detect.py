#!/usr/bin/env python3
"""Detection accuracy and speed on simulated scenes, against the project's targets.

Accuracy: `--scenes` seeded scenes (default 120) cycling through the kinds ascending, descending,
pitched, ramp, room and the sensors hdl32e (one revolution, sensor frame) and urg04lx (one nod of
the tilting laser: the simulator's direct sweep cloud, base frame; and, when
`stair_detector.assembler` and `stair_detector.io.scan_source` exist, the same nod's raw scans put
through `SweepAssembler` as the "urg04lx/assembled" source). Each cloud goes through `detect()`;
`accuracy.evaluate` matches the reported staircases to the truth. Printed per method, split by
kind and source: recall (over the flights in sight, "seen": at least 2 steps visible by the
simulator's rule: 8 returns on a step's riser or on the two levels it joins) and precision (any
staircase reported on a ramp or room scene is a false positive), median / p90 |error| of width,
rise, run, slope and height, exact visible step count, exact railing sides, exact direction; then
each target (recall >= 0.95, precision >= 0.98, median width <= 3 cm, rise <= 1 cm, run <= 2 cm,
slope <= 1.5 deg, p90 within 3x those, steps and railing exact >= 90 %) marked PASS or FAIL. The
thesis method runs on the first `--thesis-scenes` scenes only (default 20: it takes seconds per
cloud).

Speed: median `detect()` time and the median of every stage (DetectionResult.stage_ms) over
`--speed-frames` HDL-32E frames (about 69,000 points) and as many tilting-laser sweeps, in this
process, one at a time (thesis: `--thesis-speed-frames`).

By default `gravity` is not passed: the detector estimates up from the cloud. `--gravity` passes
the truth's down vector, as a robot with an IMU or tf would. `--sensor-height` sets
`floor.sensor_height_m` to the truth's height of the sensor above its floor, as a robot that knows
its mount would. Writes out/bench/detect.json.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import multiprocessing
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(REPO, "src"))
sys.path.insert(0, HERE)

import accuracy  # noqa: E402
from stair_detector.config import config_from_dict  # noqa: E402
from stair_detector.detect import detect  # noqa: E402
from stair_detector.errors import StairDetectorError  # noqa: E402
from stair_detector.result import DetectionResult  # noqa: E402
from stair_detector.simulate import KINDS, SENSORS, random_scene, simulate  # noqa: E402

OUT_JSON = os.path.join(REPO, "out", "bench", "detect.json")
ASSEMBLED = "urg04lx/assembled"
SPEED_SEED_OFFSET = 100_000  # speed frames are other scenes than the accuracy ones


def have_assembler() -> bool:
    return all(importlib.util.find_spec(m) is not None
               for m in ("stair_detector.assembler", "stair_detector.io.scan_source"))


def scene_list(n: int, seed: int) -> list:
    """(kind, sensor, seed): kinds cycle fastest, then sensors, so any prefix mixes both."""
    return [(KINDS[i % len(KINDS)], SENSORS[(i // len(KINDS)) % len(SENSORS)], seed + i) for i in range(n)]


def assembled_points(frame) -> np.ndarray:
    """The URG nod's raw scans through SweepAssembler (the offline bag path), in the base frame."""
    from stair_detector.assembler import SweepAssembler
    sw = frame.sweep
    asm = SweepAssembler(max_scans=len(sw.stamps_s) + 1, buffer_s=0.0)
    done = asm.add_scans(sw.stamps_s, sw.ranges, sw.angle_min, sw.angle_increment, sw.range_min, sw.range_max,
                         sw.laser_poses_base).sweeps
    last = asm.flush()
    chunks = [s.points for s in done] + ([last.points] if last is not None else [])
    return np.vstack(chunks) if chunks else np.empty((0, 3))


def _run(points: np.ndarray, method: str, seed: int, gravity, sensor_height_m: float = 0.0) -> tuple:
    cfg = config_from_dict({"method": method, "seed": int(seed),
                            "floor": {"sensor_height_m": float(sensor_height_m)}})
    try:
        return detect(points, cfg, gravity=gravity), None
    except StairDetectorError as exc:
        empty = DetectionResult(points_in=len(points), runtime_ms=0.0, floor=None, staircases=[],
                                up=(0.0, 0.0, 1.0), method=method)
        return empty, str(exc)


def _sensor_height_m(truth) -> float:
    """The truth's height of the cloud frame's origin above the floor plane under it (a robot's
    known mount height; on a flight, the floor below it: the detector uses it on level ground only)."""
    return float(truth.floor_plane[3])


def run_scene(task: tuple) -> list:
    """Every (method, source) of one scene -> evaluate() rows with timing."""
    kind, sensor, seed, methods, use_gravity, assembled, use_height = task
    frame = simulate(random_scene(kind, seed, sensor), sensor, seed)
    truth = frame.truth
    gravity = -np.asarray(truth.up, dtype=float) if use_gravity else None
    sensor_height_m = _sensor_height_m(truth) if use_height else 0.0
    sources = [(sensor, frame.points)]
    if sensor == "urg04lx" and assembled:
        sources.append((ASSEMBLED, assembled_points(frame)))
    rows = []
    for method in methods:
        for source, pts in sources:
            t0 = time.perf_counter()
            result, error = _run(pts, method, seed, gravity, sensor_height_m)
            wall_ms = (time.perf_counter() - t0) * 1000.0
            row = accuracy.evaluate(result, truth)
            row.update(method=method, source=source, points=int(len(pts)), runtime_ms=round(wall_ms, 1),
                       stage_ms={k: round(float(v), 1) for k, v in result.stage_ms.items()}, error=error)
            rows.append(row)
    return rows


def group_summaries(rows: list, sources: list) -> dict:
    groups = {}
    for source in sources:
        for kind in KINDS:
            sel = [r for r in rows if r["source"] == source and r["kind"] == kind]
            if sel:
                groups[f"{source} {kind}"] = accuracy.summarize(sel)
        sel = [r for r in rows if r["source"] == source]
        if sel:
            groups[f"{source} ALL"] = accuracy.summarize(sel)
    if rows:
        groups["ALL"] = accuracy.summarize(rows)
    return groups


def speed(method: str, sensor: str, frames: int, seed: int, use_gravity: bool) -> dict:
    """Median detect() time and per-stage medians over `frames` clouds of one sensor."""
    totals, per_frame, points = [], [], []
    for i in range(frames):
        frame = simulate(random_scene(KINDS[i % len(KINDS)], seed + SPEED_SEED_OFFSET + i, sensor), sensor)
        gravity = -np.asarray(frame.truth.up, dtype=float) if use_gravity else None
        t0 = time.perf_counter()
        result, _ = _run(frame.points, method, seed, gravity)
        totals.append((time.perf_counter() - t0) * 1000.0)
        points.append(len(frame.points))
        per_frame.append(result.stage_ms)
    names = list(dict.fromkeys(k for st in per_frame for k in st))
    stages = {k: [float(st.get(k, 0.0)) for st in per_frame] for k in names}  # a skipped stage took 0 ms
    return {"method": method, "sensor": sensor, "frames": frames,
            "points_median": int(statistics.median(points)) if points else 0,
            "median_ms": statistics.median(totals) if totals else None,
            "p90_ms": float(np.percentile(totals, 90)) if totals else None,
            "stage_median_ms": {k: statistics.median(v) for k, v in stages.items()}}


def format_speed(s: dict) -> str:
    if s["median_ms"] is None:
        return f"{s['method']:<8} {s['sensor']:<8} no frames"
    stages = ", ".join(f"{k} {v:.0f}" for k, v in s["stage_median_ms"].items()) or "no stage times"
    return (f"{s['method']:<8} {s['sensor']:<8} {s['frames']:>3} frames of ~{s['points_median']:,} points: "
            f"median {s['median_ms']:.0f} ms (p90 {s['p90_ms']:.0f} ms); stages (median ms): {stages}")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", type=int, default=120, help="accuracy scenes, kinds x sensors mixed (default 120)")
    p.add_argument("--method", choices=("default", "thesis", "both"), default="both")
    p.add_argument("--thesis-scenes", type=int, default=20,
                   help="the thesis method runs on this many of the scenes (it is slow; default 20)")
    p.add_argument("--seed", type=int, default=0, help="first scene seed")
    p.add_argument("--jobs", type=int, default=1, help="worker processes for the accuracy scenes (default 1)")
    p.add_argument("--speed-frames", type=int, default=20, help="frames per sensor for the speed section")
    p.add_argument("--thesis-speed-frames", type=int, default=5, help="the same for the thesis method")
    p.add_argument("--gravity", action="store_true", help="pass the truth's gravity to detect()")
    p.add_argument("--sensor-height", action="store_true",
                   help="set floor.sensor_height_m to the truth's height of the sensor above its floor")
    p.add_argument("--no-assembled", action="store_true", help="skip the assembled-sweep source")
    p.add_argument("--out", default=OUT_JSON, help=f"JSON output (default {os.path.relpath(OUT_JSON, REPO)})")
    args = p.parse_args(argv)
    if args.scenes < 1 or args.jobs < 1 or args.speed_frames < 0 or args.thesis_scenes < 0:
        p.error("--scenes and --jobs must be >= 1, --speed-frames and --thesis-scenes >= 0")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    methods = ["default", "thesis"] if args.method == "both" else [args.method]
    assembled = have_assembler() and not args.no_assembled
    scenes = scene_list(args.scenes, args.seed)
    tasks = []
    for i, (kind, sensor, seed) in enumerate(scenes):
        ms = [m for m in methods if m != "thesis" or i < args.thesis_scenes]
        if ms:
            tasks.append((kind, sensor, seed, ms, args.gravity, assembled, args.sensor_height))
    t_start = time.perf_counter()
    rows = []
    if args.jobs == 1:
        for i, task in enumerate(tasks, 1):
            rows.extend(run_scene(task))
            if i % 10 == 0 or i == len(tasks):
                print(f"  ... {i}/{len(tasks)} scenes ({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)
    else:
        ctx = multiprocessing.get_context("spawn")  # no fork after open3d's threads have started
        with ProcessPoolExecutor(max_workers=args.jobs, mp_context=ctx) as pool:
            for i, part in enumerate(pool.map(run_scene, tasks), 1):
                rows.extend(part)
                if i % 10 == 0 or i == len(tasks):
                    print(f"  ... {i}/{len(tasks)} scenes ({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)
    accuracy_s = time.perf_counter() - t_start

    sources = list(SENSORS) + ([ASSEMBLED] if assembled else [])
    report = {"args": vars(args), "methods": methods, "sources": sources, "gravity_given": args.gravity,
              "sensor_height_given": args.sensor_height,
              "targets": {"rates": accuracy.RATE_TARGETS, "median_abs_error": accuracy.MEDIAN_TARGETS,
                          "p90_factor": accuracy.P90_FACTOR},
              "accuracy_seconds": round(accuracy_s, 1), "summary": {}, "checks": {}, "speed": [], "rows": rows}
    print(f"detection accuracy: {len(scenes)} simulated scenes (seeds {args.seed}..{args.seed + len(scenes) - 1}), "
          f"gravity {'given' if args.gravity else 'estimated from the cloud'}, "
          f"sensor height {'given' if args.sensor_height else 'unknown'}, "
          f"sources {', '.join(sources)}; {accuracy_s:.0f} s")
    for method in methods:
        mrows = [r for r in rows if r["method"] == method]
        n_scenes = len({(r["kind"], r["seed"], r["sensor"]) for r in mrows})
        errors = sorted({r["error"] for r in mrows if r["error"]})
        groups = group_summaries(mrows, sources)
        checks = {name: accuracy.check_targets(s) for name, s in groups.items()}
        report["summary"][method], report["checks"][method] = groups, checks
        print(f"\n== method {method}: {n_scenes} scenes, {len(mrows)} clouds ==")
        print(accuracy.format_table(groups, checks))
        if errors:
            print(f"detect() refused {sum(1 for r in mrows if r['error'])} clouds: {'; '.join(errors[:3])}")
        names = [n for n in [f"{s} ALL" for s in sources] + ["ALL"] if n in checks]
        print(f"\ntargets, method {method}:")
        print(accuracy.format_checks({n: checks[n] for n in names}))

    if args.speed_frames:
        print("\n== speed: detect() in this process, one cloud at a time ==")
        for method in methods:
            frames = args.speed_frames if method != "thesis" else min(args.speed_frames, args.thesis_speed_frames)
            for sensor in SENSORS:
                s = speed(method, sensor, frames, args.seed, args.gravity)
                report["speed"].append(s)
                print(format_speed(s))

    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w", encoding="utf-8") as fh:
        json.dump(report, fh, indent=1, default=float)
    print(f"\nwrote {os.path.relpath(os.path.abspath(args.out), os.getcwd())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
