"""`stair-detector simulate`: a random scene's cloud as binary PCD plus its ground truth as JSON,
or (--bag) a simulated recording."""
from __future__ import annotations

from pathlib import Path

from stair_detector.errors import StairDetectorError


def add_parser(sub) -> None:
    from stair_detector.simulate.scenes import KINDS, SENSORS

    p = sub.add_parser("simulate", help="simulate a scene: cloud (PCD) and ground truth (JSON), or a bag",
                       description=__doc__.replace("\n", " "))
    p.add_argument("--kind", choices=KINDS, default="ascending", help="scene kind (default: ascending)")
    p.add_argument("--sensor", choices=SENSORS, default="hdl32e", help="sensor model (default: hdl32e)")
    p.add_argument("--seed", type=int, default=0, help="scene and noise seed (default: 0)")
    p.add_argument("--out", metavar="PCD", help="cloud file (default: scene.pcd; with --bag only if given)")
    p.add_argument("--truth", metavar="JSON", help="ground truth file (default: the PCD's name with .json)")
    p.add_argument("--bag", metavar="BAG", help="write a simulated recording (rosbag) instead of / besides the PCD")
    p.add_argument("--tf", action="store_true",
                   help="with --bag: also record /tf and /tf_static (odom -> base_footprint -> velodyne) as a robot "
                        "publishes them, for analyze --gravity-frame/--floor-frame (the tilting laser's bag always "
                        "has its tf)")
    p.set_defaults(run=run)


def _write_json(path: Path, data: dict) -> None:
    from stair_detector.io.files import write_json

    try:
        write_json(path, data, indent=2, allow_nan=True)
    except OSError as exc:
        raise StairDetectorError(f"{path}: cannot write the truth ({exc.strerror or exc})") from None


def run(args) -> int:
    from stair_detector.simulate import random_scene, simulate

    if args.seed < 0:
        raise StairDetectorError(f"--seed: {args.seed} must be a non-negative integer")
    if args.bag:
        try:
            from stair_detector.io.recording import write_simulated_bag
        except ImportError as exc:
            raise StairDetectorError(f"--bag: bag recording is not available ({exc})") from None
        info = write_simulated_bag(args.bag, sensor=args.sensor, seed=args.seed, tf=args.tf)
        brief = {k: v for k, v in (info or {}).items() if isinstance(v, (str, int, float, bool))}
        print(f"bag {args.bag}: " + ", ".join(f"{k}={v}" for k, v in brief.items()))
        if not args.out:
            return 0
    from stair_detector.io.files import write_pcd

    out = Path(args.out or "scene.pcd")
    truth_file = Path(args.truth) if args.truth else out.with_suffix(".json")
    spec = random_scene(args.kind, args.seed, args.sensor)
    frame = simulate(spec, sensor=args.sensor, seed=args.seed)
    write_pcd(out, frame.points, frame.fields)
    data = frame.truth.to_dict()
    data["spec"] = spec.to_dict()
    _write_json(truth_file, data)
    t = frame.truth
    what = (f"{t.direction} {t.steps_visible}/{t.steps_total} steps visible, rise {t.rise_m:.3f} m, "
            f"run {t.run_m:.3f} m, width {t.width_m:.3f} m" if t.is_staircase else "no staircase")
    print(f"{out}: {len(frame.points)} points ({args.kind}, {args.sensor}, seed {args.seed}: {what}); "
          f"truth {truth_file}")
    return 0
