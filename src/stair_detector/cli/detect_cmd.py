"""`stair-detector detect FILE...`: one JSON object per cloud on stdout, logs on stderr."""
from __future__ import annotations

import json
import logging
import os
import sys

from stair_detector.cli.common import add_config_argument, config_from_args, parse_vector
from stair_detector.errors import StairDetectorError

log = logging.getLogger("stair_detector.detect")


def add_parser(sub) -> None:
    p = sub.add_parser("detect", help="detect and measure staircases in cloud files (PCD, PLY, XYZ, NPY)")
    p.add_argument("files", nargs="+", metavar="FILE")
    add_config_argument(p)
    p.add_argument("--up", type=parse_vector, metavar="X,Y,Z",
                   help="up in the cloud's frame (camera frames); estimated from the cloud when omitted")
    p.add_argument("--write-clouds", metavar="DIR", help="write <name>_pod.pcd and <name>_stube.pcd per input")
    p.set_defaults(run=run)


def run(args) -> int:
    from stair_detector.detect import detect
    from stair_detector.io.files import finite_or_none, read_cloud, write_pcd

    cfg = config_from_args(args)
    gravity = None if args.up is None else -args.up
    failed = 0
    for path in args.files:
        try:
            cloud = read_cloud(path)
            result = detect(cloud.xyz, cfg, gravity=gravity)
        except StairDetectorError as exc:
            print(f"stair-detector: error: {path}: {exc}", file=sys.stderr)
            failed += 1
            continue
        except Exception as exc:  # a bug of ours: say so in one line, keep the other files going
            log.debug("%s", path, exc_info=True)
            print(f"stair-detector: error: {path}: internal error ({type(exc).__name__}: {exc}); "
                  "run with -v for the traceback", file=sys.stderr)
            failed += 1
            continue
        # strict JSON, as analyze and the node write it: a value not measured is null, never NaN
        out = finite_or_none(result.to_dict(source=path, frame_id=None, stamp=None))
        sys.stdout.write(json.dumps(out, allow_nan=False) + "\n")
        sys.stdout.flush()
        log.info("%s: %d staircase(s) in %.0f ms", path, len(result.staircases), result.runtime_ms)
        if args.write_clouds:
            _write_clouds(args.write_clouds, path, result, write_pcd)
    return 2 if failed else 0


def _write_clouds(out_dir: str, path: str, result, write_pcd) -> None:
    import numpy as np

    os.makedirs(out_dir, exist_ok=True)
    stem = os.path.splitext(os.path.basename(path))[0]
    floor = result.floor.points if result.floor is not None else np.empty((0, 3))
    write_pcd(os.path.join(out_dir, f"{stem}_pod.pcd"), floor)
    if result.staircases:
        stair_pts = np.concatenate([s.points for s in result.staircases])
        steps = np.concatenate([s.step_index for s in result.staircases]).astype(np.int32)
    else:
        stair_pts, steps = np.empty((0, 3)), np.empty(0, np.int32)
    write_pcd(os.path.join(out_dir, f"{stem}_stube.pcd"), stair_pts, {"step": steps})
