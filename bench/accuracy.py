"""Match a detection to a simulated frame's ground truth and score it; aggregate the scores.

    row = evaluate(result, truth)            # one frame: DetectionResult (or its to_dict()) vs GroundTruth (or dict)
    summary = summarize(rows)                # recall, precision, error percentiles, exact rates
    checks = check_targets(summary)          # {metric: {"value", "target", "pass"}}
    print(format_table({"all": summary}))

Numpy only (plus the result and truth dicts), so a test can import it: `sys.path` needs `bench/`.

Matching. On a staircase scene every reported staircase is a candidate; one is localised on the
flight when the midpoint of its first nosing lies within `match_radius_m` of one of the truth's
nosings (steps ahead of the sensor), taken as the segment between its ends: a flight seen in part
across (a lidar on the top landing sees the near half of the treads below under its field of
view) is found where its seen part lies, and its width is scored as an error. A detection without
nosing points (the thesis method when its lines fail) is localised when the truth's nosing
midpoints lie within
`plane_tolerance_m` of its plane (median). The nearest localised candidate is the true positive;
every other reported staircase is a false positive, and on a ramp or room scene every reported
staircase is one. Errors are taken on the true positive only; height is compared with the truth's
`visible_height_m` (the contract's height is floor to the last visible nosing), steps with
`steps_visible`, railing sides with (railing_left, railing_right).
"""
from __future__ import annotations

import math
from typing import Iterable, Optional

import numpy as np

MATCH_RADIUS_M = 0.5
PLANE_TOLERANCE_M = 0.3
ERROR_KEYS = ("width_m", "rise_m", "run_m", "slope_deg", "height_m")
TRUTH_KEY = {"width_m": "width_m", "rise_m": "rise_m", "run_m": "run_m", "slope_deg": "slope_deg",
             "height_m": "visible_height_m"}
# Median absolute error targets; the 90th percentile may be P90_FACTOR times as large.
MEDIAN_TARGETS = {"width_m": 0.03, "rise_m": 0.01, "run_m": 0.02, "slope_deg": 1.5}
P90_FACTOR = 3.0
RATE_TARGETS = {"recall": 0.95, "precision": 0.98, "steps_exact": 0.90, "railing_exact": 0.90}


def _as_dict(obj) -> dict:
    if isinstance(obj, dict):
        return obj
    if hasattr(obj, "to_dict"):
        return obj.to_dict()
    raise TypeError(f"expected a dict or an object with to_dict(), got {type(obj).__name__}")


def _vec(v) -> Optional[np.ndarray]:
    if v is None:
        return None
    a = np.asarray(v, dtype=float)
    return a if a.shape == (3,) and np.all(np.isfinite(a)) else None


def _midpoint(left, right) -> Optional[np.ndarray]:
    a, b = _vec(left), _vec(right)
    return None if a is None or b is None else (a + b) / 2.0


def _truth_segments(truth: dict) -> np.ndarray:
    """(N, 2, 3) ends of the truth's nosings, the first nosing alone when no list is given."""
    pairs = [(_vec(a), _vec(b)) for a, b in truth.get("nosings") or []]
    pairs = [(a, b) for a, b in pairs if a is not None and b is not None]
    if not pairs:
        a, b = _vec(truth.get("first_nosing_left")), _vec(truth.get("first_nosing_right"))
        pairs = [] if a is None or b is None else [(a, b)]
    return np.array(pairs).reshape(-1, 2, 3)


def _distance_to_segments(p: np.ndarray, segments: np.ndarray) -> float:
    a, b = segments[:, 0], segments[:, 1]
    ab = b - a
    along = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
    return float(np.min(np.linalg.norm(p - (a + along[:, None] * ab), axis=1)))


def _locate(stair: dict, truth_segments: np.ndarray, match_radius_m: float,
            plane_tolerance_m: float) -> Optional[float]:
    """Distance used to match (smaller is better), or None when the staircase is not on the flight."""
    if len(truth_segments) == 0:
        return 0.0  # nothing to localise against: accept
    mid = _midpoint(stair.get("first_nosing_left"), stair.get("first_nosing_right"))
    if mid is not None:
        d = _distance_to_segments(mid, truth_segments)
        return d if d <= match_radius_m else None
    plane = stair.get("plane")
    if plane is not None and len(plane) == 4 and np.all(np.isfinite(plane)):
        p = np.asarray(plane, dtype=float)
        n = np.linalg.norm(p[:3])
        if n > 0:
            d = float(np.median(np.abs(truth_segments.mean(axis=1) @ p[:3] + p[3]) / n))
            return d if d <= plane_tolerance_m else None
    return None


MIN_VISIBLE_STEPS = 2  # the detector's default min_steps
MIN_RAILING_HITS = 10  # the detector's default railing.min_points


def _num(v) -> Optional[float]:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def evaluate(result, truth, match_radius_m: float = MATCH_RADIUS_M,
             plane_tolerance_m: float = PLANE_TOLERANCE_M) -> dict:
    """Score one detection against one frame's truth. Both may be objects or their to_dict()."""
    res, gt = _as_dict(result), _as_dict(truth)
    stairs = list(res.get("staircases") or [])
    row = {"kind": gt.get("kind"), "sensor": gt.get("sensor"), "seed": gt.get("seed"),
           "is_staircase": bool(gt.get("is_staircase")), "detections": len(stairs),
           "tp": 0, "fp": len(stairs), "fn": 0, "match_distance_m": None,
           "errors": {k: None for k in ERROR_KEYS}, "values": {}, "truth": {},
           "steps_exact": None, "railing_exact": None, "direction_exact": None}
    if not row["is_staircase"]:
        return row
    # a flight with fewer visible steps than any detector could call a flight (the simulator's
    # rule, truth.step_seen: 8 returns on a step's riser or on the two levels it joins) is out of
    # sight: finding it is a bonus, missing it no miss
    row["in_sight"] = int(gt.get("steps_visible") or 0) >= MIN_VISIBLE_STEPS
    segments = _truth_segments(gt)
    located = [(d, i) for i, s in enumerate(stairs)
               if (d := _locate(s, segments, match_radius_m, plane_tolerance_m)) is not None]
    if not located:
        row["fn"] = int(row["in_sight"])
        return row
    d, best = min(located)
    s = stairs[best]
    row.update(tp=1, fp=len(stairs) - 1, match_distance_m=d)
    for key in ERROR_KEYS:
        det, ref = _num(s.get(key)), _num(gt.get(TRUTH_KEY[key]))
        row["values"][key], row["truth"][key] = det, ref
        row["errors"][key] = None if det is None or ref is None else abs(det - ref)
    if gt.get("steps_visible") is not None:
        row["steps_exact"] = int(s.get("steps") or 0) == int(gt["steps_visible"])
    row["values"]["steps"], row["truth"]["steps"] = s.get("steps"), gt.get("steps_visible")
    if gt.get("railing_left") is not None and gt.get("railing_right") is not None:
        # a railing no return fell on cannot be found: it counts as absent
        left = bool(gt["railing_left"]) and (gt.get("railing_left_hits") is None
                                             or gt["railing_left_hits"] >= MIN_RAILING_HITS)
        right = bool(gt["railing_right"]) and (gt.get("railing_right_hits") is None
                                               or gt["railing_right_hits"] >= MIN_RAILING_HITS)
        row["railing_exact"] = bool(s.get("railing_left")) == left and bool(s.get("railing_right")) == right
    if gt.get("direction") is not None:
        row["direction_exact"] = s.get("direction") == gt["direction"]
    return row


def _rate(flags: list) -> Optional[float]:
    flags = [f for f in flags if f is not None]
    return None if not flags else sum(bool(f) for f in flags) / len(flags)


def summarize(rows: Iterable[dict]) -> dict:
    """Aggregate evaluate() rows: counts, recall, precision, |error| median / p90, exact rates."""
    rows = list(rows)
    stair_scenes = sum(r["is_staircase"] for r in rows)
    in_sight = sum(bool(r.get("in_sight")) for r in rows)
    tp = sum(r["tp"] for r in rows)
    tp_in_sight = sum(r["tp"] for r in rows if r.get("in_sight"))
    fp = sum(r["fp"] for r in rows)
    out = {"scenes": len(rows), "stair_scenes": stair_scenes, "in_sight": in_sight, "tp": tp, "fp": fp,
           "fn": sum(r["fn"] for r in rows),
           "recall": tp_in_sight / in_sight if in_sight else None,
           "precision": tp / (tp + fp) if tp + fp else None, "errors": {}}
    for key in ERROR_KEYS:
        errs = [r["errors"][key] for r in rows if r["tp"] and r["errors"][key] is not None]
        out["errors"][key] = {
            "n": len(errs), "not_measured": sum(1 for r in rows if r["tp"] and r["errors"][key] is None),
            "median": float(np.median(errs)) if errs else None,
            "p90": float(np.percentile(errs, 90)) if errs else None}
    matched = [r for r in rows if r["tp"]]
    out["steps_exact"] = _rate([r["steps_exact"] for r in matched])
    out["railing_exact"] = _rate([r["railing_exact"] for r in matched])
    out["direction_exact"] = _rate([r["direction_exact"] for r in matched])
    return out


def check_targets(summary: dict) -> dict:
    """{metric: {"value", "target", "pass"}}; pass is None where the summary has no data for it.

    Recall needs staircase scenes; precision needs a reported staircase; the error and exact-rate
    metrics need a matched staircase (a miss already counts against recall). A metric the method
    never measured on any matched staircase (all None, e.g. the thesis's rise) fails.
    """
    checks = {}
    matched = summary.get("tp", 0) > 0
    for key, target in RATE_TARGETS.items():
        v = summary.get(key)
        if v is None:
            ok = False if key in ("steps_exact", "railing_exact") and matched else None
        else:
            ok = v >= target
        checks[key] = {"value": v, "target": f">= {target}", "pass": ok}
    for key, target in MEDIAN_TARGETS.items():
        e = summary["errors"][key]
        for stat, limit in (("median", target), ("p90", target * P90_FACTOR)):
            v = e[stat]
            if not matched:
                ok = None
            elif v is None:
                ok = False  # matched, but never measured
            else:
                ok = v <= limit
            checks[f"{key}.{stat}"] = {"value": v, "target": f"<= {limit:g}", "pass": ok}
    return checks


# ---------------------------------------------------------------------------------------- table

COLUMNS = [("scenes", 6), ("seen", 4), ("recall", 6), ("prec", 6), ("FP", 4),
           ("width cm", 11), ("rise cm", 11), ("run cm", 11), ("slope deg", 11), ("height cm", 11),
           ("steps%", 6), ("rail%", 6), ("dir%", 6)]


def _fmt(v, scale=1.0, digits=1) -> str:
    return "-" if v is None else f"{v * scale:.{digits}f}"


def _mark(ok) -> str:
    return "" if ok is None or ok else "!"


def format_row(name: str, s: dict, checks: Optional[dict] = None) -> str:
    """One table line; with `checks`, a failing figure carries a '!'."""
    c = checks or {}

    def ok(key):
        return c.get(key, {}).get("pass")

    cells = [str(s["scenes"]), str(s.get("in_sight", "-")), _fmt(s["recall"], 1, 2) + _mark(ok("recall")),
             _fmt(s["precision"], 1, 2) + _mark(ok("precision")), str(s["fp"])]
    for key in ERROR_KEYS:
        e = s["errors"][key]
        scale, digits = (1.0, 2) if key == "slope_deg" else (100.0, 1)
        cell = f"{_fmt(e['median'], scale, digits)}{_mark(ok(key + '.median'))}/" \
               f"{_fmt(e['p90'], scale, digits)}{_mark(ok(key + '.p90'))}"
        cells.append(cell)
    cells += [_fmt(s["steps_exact"], 100, 0) + _mark(ok("steps_exact")),
              _fmt(s["railing_exact"], 100, 0) + _mark(ok("railing_exact")), _fmt(s["direction_exact"], 100, 0)]
    return f"{name:<30}" + " ".join(f"{cell:>{w}}" for cell, (_, w) in zip(cells, COLUMNS))


def format_header() -> str:
    return f"{'group':<30}" + " ".join(f"{h:>{w}}" for h, w in COLUMNS)


def format_table(groups: dict, checks: Optional[dict] = None) -> str:
    """groups: {name: summary}; checks: {name: check_targets(summary)} to mark failures with '!'."""
    lines = [format_header(), "-" * len(format_header())]
    for name, s in groups.items():
        lines.append(format_row(name, s, (checks or {}).get(name)))
    lines.append("errors: median/p90 of |detected - truth| over matched staircases; '-' = no data; "
                 "'!' = misses its target")
    return "\n".join(lines)


CHECK_COLUMNS = [("recall", "recall"), ("precision", "prec"), ("width_m.median", "w.med"), ("width_m.p90", "w.p90"),
                 ("rise_m.median", "r.med"), ("rise_m.p90", "r.p90"), ("run_m.median", "run.med"),
                 ("run_m.p90", "run.p90"), ("slope_deg.median", "s.med"), ("slope_deg.p90", "s.p90"),
                 ("steps_exact", "steps"), ("railing_exact", "rail")]


def format_checks(checks: dict) -> str:
    """checks: {group name: check_targets(summary)} -> a PASS / FAIL table, the targets in its header."""
    first = next(iter(checks.values()), {})
    w = 8
    lines = [f"{'target':<30}" + " ".join(f"{first.get(k, {}).get('target', ''):>{w}}".replace(" ", "")
                                           .rjust(w) for k, _ in CHECK_COLUMNS),
             f"{'group':<30}" + " ".join(f"{h:>{w}}" for _, h in CHECK_COLUMNS)]
    for name, c in checks.items():
        cells = []
        for key, _ in CHECK_COLUMNS:
            ok = c.get(key, {}).get("pass")
            cells.append("n/a" if ok is None else ("PASS" if ok else "FAIL"))
        passed, total = cells.count("PASS"), sum(1 for x in cells if x != "n/a")
        lines.append(f"{name:<30}" + " ".join(f"{x:>{w}}" for x in cells) + f"   {passed}/{total}")
    return "\n".join(lines)
