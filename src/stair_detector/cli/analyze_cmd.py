"""`stair-detector analyze BAG...`: every cloud of a ROS 1 bag through the detector, offline.

Writes frames.jsonl, frames.csv, summary.json and report.png into --out (default out/<bag name>/;
with several bags, one directory per bag inside --out). Needs no ROS installation.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from stair_detector.cli.common import add_config_argument, config_from_args, parse_vector
from stair_detector.errors import StairDetectorError


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {value}")
    return value


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected seconds from the bag's start (>= 0), got {text!r}")
    return value


def add_parser(sub) -> None:
    p = sub.add_parser("analyze", help="analyse the clouds of ROS 1 bags offline (no ROS needed)",
                       description=__doc__.replace("\n", " "))
    p.add_argument("bags", nargs="+", metavar="BAG", help="ROS 1 bag file(s)")
    p.add_argument("--topic", help="PointCloud2 (or LaserScan) topic; default: the only one in the bag")
    add_config_argument(p)
    p.add_argument("--up", type=parse_vector, metavar="X,Y,Z",
                   help="up in the cloud frame (gravity = -up); default: estimated from each cloud")
    p.add_argument("--gravity-frame", metavar="FRAME",
                   help="tf frame of the bag whose -z is gravity (e.g. base_footprint), looked up for each cloud "
                        "as the node's ~gravity_frame; not with --up")
    p.add_argument("--floor-frame", metavar="FRAME",
                   help="tf frame of the bag with its origin on the floor under the robot, z up (base_footprint): "
                        "the cloud frame's height in it is floor.sensor_height_m for each cloud, as the node's "
                        "~floor_frame")
    p.add_argument("--out", metavar="DIR", help="output directory (default: out/<bag name>/)")
    p.add_argument("--every", type=_positive_int, default=1, metavar="N", help="analyse every N-th frame")
    p.add_argument("--start", type=_seconds, metavar="S", help="skip the first S seconds of the bag")
    p.add_argument("--end", type=_seconds, metavar="S", help="stop S seconds after the bag's start")
    p.add_argument("--jobs", type=_positive_int, default=1, metavar="N", help="frames in N processes (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--write-bag", metavar="OUT.bag",
                   help="also write a result bag: /pod, /stube (PointCloud2), /stair_detector/staircases (JSON)")
    p.set_defaults(run=run)


def _fmt(stats, digits: int) -> str:
    return "-" if not stats else f"{stats['median']:.{digits}f}"


def describe(summary) -> str:
    """One line about an analysis, for the terminal."""
    text = (f"{summary.bag}: {summary.frames} frames of {summary.topic} ({summary.frames_failed} with errors) "
            f"at {summary.frames_per_s:.1f} frames/s; ")
    st = summary.staircase
    if st is None:
        text += "no staircase"
    else:
        p = st["parameters"]
        text += (f"staircase {st['direction']} seen in {st['frames_seen']} frames: rise {_fmt(p['rise_m'], 3)} m, "
                 f"run {_fmt(p['run_m'], 3)} m, width {_fmt(p['width_m'], 2)} m, slope {_fmt(p['slope_deg'], 1)} deg")
    return text + f"; results in {summary.out_dir}"


def run(args) -> int:
    from stair_detector.io.analyze import analyze_bag

    if args.start is not None and args.end is not None and args.end < args.start:
        raise StairDetectorError(f"--end {args.end} is before --start {args.start}")
    if args.up is not None and args.gravity_frame:
        raise StairDetectorError("give --up or --gravity-frame, not both: each says where gravity points")
    if args.write_bag and len(args.bags) > 1:
        raise StairDetectorError("--write-bag takes one BAG; analyse the bags one by one")
    config = config_from_args(args)
    failed = 0
    for bag in args.bags:
        if args.out is None:
            out_dir = None
        elif len(args.bags) > 1:
            out_dir = Path(args.out) / Path(bag).stem
        else:
            out_dir = Path(args.out)
        try:
            summary = analyze_bag(bag, out_dir, topic=args.topic, config=config, up=args.up, every=args.every,
                                  start_s=args.start, end_s=args.end, jobs=args.jobs, progress=not args.quiet,
                                  write_bag=args.write_bag, gravity_frame=args.gravity_frame,
                                  floor_frame=args.floor_frame)
        except StairDetectorError as exc:
            if len(args.bags) == 1:
                raise
            print(f"stair-detector: error: {exc}", file=sys.stderr)
            failed += 1
            continue
        print(describe(summary))
        if summary.result_bag:
            print(f"result bag: {summary.result_bag}")
    return 2 if failed else 0
