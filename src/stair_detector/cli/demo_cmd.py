"""`stair-detector demo` (`make demo`): a simulated recording, analysed, compared with its truth.

Generates the sample HDL-32E recording into out/demo/sample.bag on first use (deterministic),
analyses it like `stair-detector analyze`, prints the staircase's parameters beside the truth
and says where the report is.
"""
from __future__ import annotations

import os
from pathlib import Path

DEFAULT_DIR = Path("out") / "demo"

# (label, detected key in the track's parameters, truth key, digits)
_ROWS = (("rise [m]", "rise_m", "rise_m", 3), ("run [m]", "run_m", "run_m", 3),
         ("width [m]", "width_m", "width_m", 3), ("slope [deg]", "slope_deg", "slope_deg", 1),
         ("visible height [m]", "height_m", "visible_height_m", 3), ("visible steps", "steps", "steps_visible", 0),
         ("railing height [m]", "railing_height_m", "railing_height_m", 3))


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="simulate a recording, analyse it, compare with the truth",
                       description=__doc__.replace("\n", " "))
    p.add_argument("--dir", default=str(DEFAULT_DIR), metavar="DIR", help=f"where to work (default {DEFAULT_DIR})")
    p.add_argument("--frames", type=int, default=None, metavar="N", help="frames of a new recording (default 30)")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), metavar="N",
                   help="processes for the analysis (default: 2, or 1 on a single core)")
    p.add_argument("--regenerate", action="store_true", help="write the recording again even when it exists")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def _cell(value, digits: int) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if abs(value) < 0.5 * 10.0 ** -digits:
        value = 0.0  # no "-0.000"
    return f"{value:.{digits}f}" if digits else f"{int(round(value))}"


def table(summary, truth: dict) -> str:
    """The staircase's parameters (median, IQR over the frames) beside the truth, as text."""
    st = summary.staircase
    params = st["parameters"] if st else {}
    lines = [f"{'parameter':<20}{'detected':>10}{'IQR':>9}{'truth':>9}{'error':>9}"]
    for label, key, truth_key, digits in _ROWS:
        stats = params.get(key)
        detected = None if not stats else stats["median"]
        spread = None if not stats else stats["iqr"]
        t = truth.get(truth_key)
        err = None if detected is None or t is None else detected - t
        lines.append(f"{label:<20}{_cell(detected, digits):>10}{_cell(spread, max(digits, 1) if digits else 1):>9}"
                     f"{_cell(t, digits):>9}{_cell(err, digits if digits else 1):>9}")
    if st:
        sides = [s for s in ("left", "right") if st[f"railing_{s}_fraction"] >= 0.5]
        detected_sides = ", ".join(sides) or "none"
    else:
        detected_sides = "-"
    true_sides = ", ".join(s for s in ("left", "right") if truth.get(f"railing_{s}")) or "none"
    lines.append(f"{'railing':<20}{detected_sides:>10}{'':>9}{true_sides:>9}")
    lines.append(f"{'direction':<20}{(st or {}).get('direction') or '-':>10}{'':>9}{truth.get('direction') or '-':>9}")
    return "\n".join(lines)


def _visible_truth(recording: dict) -> dict:
    """Median over the frames of what the sensor could see: visible steps and their height."""
    import statistics
    out = {}
    for key in ("steps_visible", "visible_height_m"):
        values = [f[key] for f in recording.get("frames") or [] if f.get(key) is not None]
        if values:
            out[key] = statistics.median(values)
    return out


def run(args) -> int:
    from stair_detector.io.analyze import analyze_bag, load_truth, truth_path, truth_staircase
    from stair_detector.io.recording import write_simulated_bag

    work = Path(args.dir)
    bag = work / "sample.bag"
    if args.regenerate or not bag.is_file() or not truth_path(bag).is_file():
        print(f"writing the sample recording {bag} (simulated HDL-32E, a robot driving towards a staircase) ...",
              flush=True)
        work.mkdir(parents=True, exist_ok=True)
        write_simulated_bag(bag, sensor="hdl32e", seed=0, n_frames=args.frames)
    else:
        print(f"using the sample recording {bag}", flush=True)
    out_dir = work / bag.stem
    summary = analyze_bag(bag, out_dir, jobs=max(1, args.jobs), progress=not args.quiet)
    recording = load_truth(bag) or {}
    truth = dict(truth_staircase(recording) or {})
    truth.update(_visible_truth(recording))
    st = summary.staircase
    print()
    print(f"{summary.frames} frames analysed at {summary.frames_per_s:.1f} frames/s "
          f"({summary.frames_failed} with errors); staircase seen in "
          f"{st['frames_seen'] if st else 0} of them")
    print(table(summary, truth))
    if st is None:
        print("no staircase was detected")
    print()
    print(f"report:  {out_dir / 'report.png'}")
    print(f"frames:  {out_dir / 'frames.jsonl'}, {out_dir / 'frames.csv'}")
    print(f"summary: {out_dir / 'summary.json'}")
    return 0
