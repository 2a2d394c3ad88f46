"""Offline analysis of a bag: every cloud through `detect()`, results to files, a report.

`analyze_bag(bag, out_dir)` writes into `out_dir`:

- `frames.jsonl`: one JSON object per frame, the detection contract `DetectionResult.to_dict()`
  plus `frame_index` (the message's position on its topic in the bag) and `bag_time`; a frame whose
  cloud cannot be decoded or analysed gets `{"frame_index", "stamp", ..., "error": "..."}`. Lines
  are written and flushed one by one, so an interrupted or crashed run leaves a valid file.
- `frames.csv`: one row per frame and staircase with the scalar parameters (and the track id).
- `summary.json`: the staircases tracked over the frames (median and spread of each parameter,
  the frames each was seen in), counts, throughput, the configuration, the truth when the bag has
  a `<bag>.truth.json` beside it.
- `report.png`: see `stair_detector.io.report`.

Frames go through a process pool with `jobs > 1` ('forkserver' or 'spawn': open3d and fork do not
mix); results are written in bag order.
"""
from __future__ import annotations

import csv
import heapq
import json
import logging
import math
import os
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from stair_detector import detect as detect_module
from stair_detector.config import MAX_SENSOR_HEIGHT_M, Config, sensor_height_from_translation, with_sensor_height
from stair_detector.errors import StairDetectorError
from stair_detector.geometry import gravity_from_rotation_matrix, unit_or_none
from stair_detector.io.files import finite_or_none, write_json
from stair_detector.io.recording import truth_path
from stair_detector.io.bags import LASERSCAN, POINTCLOUD2, BagError, BagReader, ResultBagWriter, pick_cloud_topic

log = logging.getLogger(__name__)

OUTPUT_FILES = ("frames.jsonl", "frames.csv", "summary.json", "report.png")
# Scalar staircase parameters summarised over the frames (median, spread) and written to the CSV.
PARAMETERS = ("steps", "rise_m", "run_m", "width_m", "slope_deg", "height_m", "left_edge_distance_m",
              "right_edge_distance_m", "railing_height_m", "confidence")
CSV_COLUMNS = ("frame_index", "stamp", "points_in", "runtime_ms", "error", "staircase", "track", "direction",
               *PARAMETERS, "railing_left", "railing_right", "nosing_x", "nosing_y", "nosing_z")
# How many of the most confident frames keep their full result (points) for the report.
_KEEP_BEST = 6


@dataclass
class FrameTask:
    index: int  # position on the topic in the bag
    time_ns: int  # bag time
    msgtype: str
    raw: Optional[bytes] = None  # a serialized PointCloud2, decoded in the worker
    xyz: Optional[np.ndarray] = None  # an assembled cloud (LaserScan topics)
    frame_id: Optional[str] = None
    stamp_ns: Optional[int] = None


@dataclass
class FrameOutcome:
    index: int
    time_ns: int
    record: dict  # the frames.jsonl object
    result: object = None  # DetectionResult, or None for a frame with an error
    frame_id: str = ""
    stamp_ns: int = 0


@dataclass
class AnalysisSummary:
    bag: str
    topic: str
    msgtype: str
    out_dir: Path
    frames: int = 0  # frames written to frames.jsonl
    frames_failed: int = 0  # of which with an "error"
    frames_with_staircase: int = 0
    staircases: list = field(default_factory=list)  # tracks, the most often seen first
    elapsed_s: float = 0.0
    frames_per_s: float = 0.0
    detect_ms_median: Optional[float] = None
    files: dict = field(default_factory=dict)  # name -> path written
    result_bag: Optional[str] = None
    damage: Optional[str] = None  # why reading stopped early (a damaged bag)
    interrupted: bool = False
    truth: Optional[dict] = None  # the static staircase truth of a simulated recording
    up: Optional[list] = None
    method: str = "default"
    tf: Optional[dict] = None  # the tf frames named and how many frames went without their transform

    @property
    def staircase(self) -> Optional[dict]:
        """The staircase seen in the most frames, or None."""
        return self.staircases[0] if self.staircases else None

    def to_dict(self) -> dict:
        return {
            "source": self.bag, "topic": self.topic, "msgtype": self.msgtype, "method": self.method,
            "up": self.up,
            "frames": {"processed": self.frames, "with_error": self.frames_failed,
                       "with_staircase": self.frames_with_staircase},
            "complete": not (self.damage or self.interrupted), "damage": self.damage,
            "interrupted": self.interrupted,
            "staircase": self.staircase, "staircases": self.staircases,
            "truth": self.truth, "tf": self.tf,
            "throughput": {"elapsed_s": round(self.elapsed_s, 3), "frames_per_s": round(self.frames_per_s, 2),
                           "detect_ms_median": self.detect_ms_median},
            "files": self.files, "result_bag": self.result_bag,
        }


# ------------------------------------------------------------------------------------ per frame

@dataclass(frozen=True)
class FramePriors:
    """What the robot knew of each cloud besides its points, as the live node takes it from tf:
    gravity, fixed (`up`) or from the tf frame `gravity_frame` (its -z) at the cloud's stamp, and
    floor.sensor_height_m from the tf frame `floor_frame` (the cloud frame's origin's z in it).
    A cloud whose transform the bag lacks is detected as without the frame (up estimated, the
    height as configured), and its record says so."""
    gravity: Optional[np.ndarray] = None
    tf: object = None  # stair_detector.io.scan_source.TfTree of the bag, when a frame is named
    gravity_frame: Optional[str] = None
    floor_frame: Optional[str] = None

    def for_cloud(self, frame_id: str, stamp_ns: int, config: Config) -> tuple:
        """(gravity or None, config, {"gravity_from", "sensor_height_m"} or None) for one cloud."""
        if self.tf is None:
            return self.gravity, config, None
        stamp_s = stamp_ns / 1e9
        gravity = self.gravity  # `up` (with floor_frame alone), or from tf below
        used = {"gravity_from": "estimated" if gravity is None else "up", "sensor_height_m": None}
        if self.gravity_frame:
            transform = self._transform(self.gravity_frame, frame_id, stamp_s)
            if transform is not None:
                gravity = gravity_from_rotation_matrix(transform)
                used["gravity_from"] = "tf"
        if self.floor_frame:
            transform = self._transform(self.floor_frame, frame_id, stamp_s)
            height = None if transform is None else sensor_height_from_translation(transform[2, 3])
            if height is not None:
                config = with_sensor_height(config, height)
                used["sensor_height_m"] = round(height, 4)
        return gravity, config, used

    def _transform(self, target: str, source: str, stamp_s: float) -> Optional[np.ndarray]:
        from stair_detector.io.scan_source import ScanSourceError
        try:
            transforms, valid = self.tf.lookup_many(target, source, [stamp_s])
        except ScanSourceError:
            return None  # no tf path from this cloud's frame: counted from the records
        return transforms[0] if valid[0] else None


def read_priors(bag: BagReader, gravity: Optional[np.ndarray] = None, gravity_frame: Optional[str] = None,
                floor_frame: Optional[str] = None) -> FramePriors:
    """The FramePriors of `analyze_bag`'s arguments (the bag's tf read when a frame is named);
    BagError when a named frame is not in the bag's tf."""
    if not (gravity_frame or floor_frame):
        return FramePriors(gravity=gravity)
    from stair_detector.io.scan_source import read_tf

    tree = read_tf(bag)
    known = tree.frames()
    named = [(name, frame.lstrip("/")) for name, frame in (("gravity_frame", gravity_frame),
                                                           ("floor_frame", floor_frame)) if frame]
    for name, frame in named:
        if frame not in known:
            where = f"its tf frames: {', '.join(sorted(known))}" if known else "it has no /tf or /tf_static transforms"
            raise BagError(f"{bag.name}: {name} '{frame}' is not in the bag's tf ({where})")
    return FramePriors(gravity=gravity, tf=tree, gravity_frame=dict(named).get("gravity_frame"),
                       floor_frame=dict(named).get("floor_frame"))


_WORKER: dict = {}


# One process per core: OpenMP (open3d) and BLAS (numpy) thread pools in every worker would
# oversubscribe the cores, and OpenBLAS' spinning threads make that several times slower. They read
# these variables when they load, so the workers get them from their environment at start.
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _init_worker(config: Config, priors: FramePriors, in_pool: bool) -> None:
    import signal
    if in_pool:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what an interrupt stops
    _WORKER["config"] = config
    _WORKER["priors"] = priors


def _stamp_s(stamp_ns: int) -> float:
    return round(stamp_ns / 1e9, 6)


def process_frame(task: FrameTask, source: str) -> FrameOutcome:
    """Decode and detect one frame; a bad cloud becomes a record with an "error"."""
    config, priors = _WORKER.get("config") or Config(), _WORKER.get("priors") or FramePriors()
    used = None
    frame_id, stamp_ns = task.frame_id or "", task.stamp_ns or task.time_ns
    try:
        if task.raw is not None:
            from stair_detector.io.bags import deserialize
            from stair_detector.io.pointcloud2 import decode
            msg = deserialize(task.raw, task.msgtype)
            frame_id = str(msg.header.frame_id)
            header_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            stamp_ns = header_ns or task.time_ns  # an unstamped cloud gets its bag time
            xyz = decode(msg, fields=()).xyz
        else:
            xyz = task.xyz
        gravity, frame_config, used = priors.for_cloud(frame_id, stamp_ns, config)
        result = detect_module.detect(xyz, frame_config, gravity)
    except Exception as exc:  # noqa: BLE001 - one frame must not end the analysis of a whole bag
        if isinstance(exc, StairDetectorError):
            error = str(exc)
        else:  # a bug rather than a bad cloud: say so, and keep the traceback in the log
            log.warning("frame %d of %s: internal error", task.index, source, exc_info=True)
            error = f"internal error: {type(exc).__name__}: {exc}"
        record = {"source": source, "frame_id": frame_id or None, "stamp": _stamp_s(stamp_ns),
                  "frame_index": task.index, "bag_time": _stamp_s(task.time_ns), "error": error}
        if used is not None:
            record["priors"] = used
        return FrameOutcome(task.index, task.time_ns, record, None, frame_id, stamp_ns)
    record = finite_or_none(result.to_dict(source=source, frame_id=frame_id, stamp=_stamp_s(stamp_ns)))
    record["frame_index"] = task.index
    record["bag_time"] = _stamp_s(task.time_ns)
    if used is not None:
        record["priors"] = used
    return FrameOutcome(task.index, task.time_ns, record, result, frame_id, stamp_ns)


def _run_serial(tasks: Iterator[FrameTask], source: str) -> Iterator[FrameOutcome]:
    for task in tasks:
        yield process_frame(task, source)


def _mp_context():
    import multiprocessing
    methods = multiprocessing.get_all_start_methods()
    # forkserver does not re-run `python -m stair_detector`'s __main__ in the workers; spawn would.
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _run_parallel(tasks: Iterator[FrameTask], source: str, jobs: int, config: Config,
                  priors: FramePriors) -> Iterator[FrameOutcome]:
    """Frames over `jobs` processes, results in task order, at most 2 * jobs frames in flight."""
    saved = {name: os.environ.get(name) for name in _THREAD_VARS}
    for name, value in saved.items():
        if value is None:  # a user's own setting wins
            os.environ[name] = "1"
    try:
        yield from _pool_outcomes(tasks, source, jobs, config, priors)
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)


def _pool_outcomes(tasks, source: str, jobs: int, config: Config, priors: FramePriors) -> Iterator[FrameOutcome]:
    from concurrent.futures import ProcessPoolExecutor
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=_mp_context(), initializer=_init_worker,
                               initargs=(config, priors, True))
    pending: deque = deque()
    clean = False
    damage = None
    tasks = iter(tasks)
    try:
        while True:
            try:
                task = next(tasks)
            except StopIteration:
                break
            except BagError as exc:  # damaged bag: the frames already read still count
                damage = exc
                break
            pending.append(pool.submit(process_frame, task, source))
            while len(pending) >= 2 * jobs:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
        clean = True
    finally:
        # On an interrupt, damage or error: drop what is queued, let running frames end on their own.
        pool.shutdown(wait=clean, cancel_futures=not clean)
    if damage is not None:
        raise damage


# ------------------------------------------------------------------------------------ tracking

def _nosing_centre(s: dict) -> Optional[np.ndarray]:
    left, right = s.get("first_nosing_left"), s.get("first_nosing_right")
    if left is None or right is None:
        return None
    return (np.asarray(left, float) + np.asarray(right, float)) / 2.0


class _Track:
    def __init__(self, track_id: int):
        self.id = track_id
        self.obs: list = []  # (record, staircase index, staircase dict)

    def median(self, key: str) -> float:
        values = [s[key] for _, _, s in self.obs if s.get(key) is not None]
        return float(np.median(values)) if values else float("nan")

    def cost(self, s: dict, stamp: float) -> Optional[float]:
        """How well staircase `s` continues this track (lower is better), None when it cannot."""
        last_rec, _, last = self.obs[-1]
        if s.get("direction") != last.get("direction"):
            return None
        d_rise = abs(s["rise_m"] - self.median("rise_m"))
        d_run = abs(s["run_m"] - self.median("run_m"))
        width = self.median("width_m")
        w_gate = max(0.3, 0.35 * width)
        d_width = abs(s["width_m"] - width)
        if d_rise > 0.04 or d_run > 0.08 or d_width > w_gate:
            return None
        cost = d_rise / 0.04 + d_run / 0.08 + d_width / w_gate
        a, b = unit_or_none(s.get("climb_direction")), unit_or_none(last.get("climb_direction"))
        if a is not None and b is not None:
            angle = math.degrees(math.acos(float(np.clip(a @ b, -1.0, 1.0))))
            if angle > 35.0:
                return None
            cost += angle / 35.0
        p, q = _nosing_centre(s), _nosing_centre(last)
        if p is not None and q is not None:
            # The robot moves: the nosing may shift by what it drives in the time between (up to
            # 2 m/s), plus a run or two when the first visible step changes.
            dt = abs(stamp - (last_rec.get("stamp") or stamp))
            gate = 0.5 + 2.0 * min(dt, 30.0) + 2.0 * max(s["run_m"], 0.0)
            dist = float(np.linalg.norm(p - q))
            if dist > gate:
                return None
            cost += dist / gate
        return cost


def _stats(values: list) -> Optional[dict]:
    if not values:
        return None
    a = np.asarray(values, float)
    q25, q50, q75 = np.percentile(a, [25, 50, 75])
    return {"median": round(float(q50), 4), "iqr": round(float(q75 - q25), 4), "std": round(float(a.std()), 4),
            "min": round(float(a.min()), 4), "max": round(float(a.max()), 4), "n": int(a.size)}


def track_staircases(records: list) -> tuple:
    """Associate the staircases of the frames (frames.jsonl objects, in order) into tracks.

    The robot moves, so positions change from frame to frame: a staircase continues a track when it
    has the same direction, a rise, run and width like the track's medians, a similar climb
    direction and a first nosing within reach of the last one seen. Greedy, best pairs first.
    Returns (tracks as dicts with the median and spread of every parameter, the most often seen
    first; {(frame_index, staircase index): track id}).
    """
    tracks: list = []
    for rec in records:
        found = rec.get("staircases") or []
        if rec.get("error") or not found:
            continue
        stamp = rec.get("stamp") or 0.0
        pairs = []
        for k, s in enumerate(found):
            for t in tracks:
                c = t.cost(s, stamp)
                if c is not None:
                    pairs.append((c, k, t.id))
        pairs.sort()
        used_s, used_t = set(), set()
        by_id = {t.id: t for t in tracks}
        for _, k, tid in pairs:
            if k in used_s or tid in used_t:
                continue
            by_id[tid].obs.append((rec, k, found[k]))
            used_s.add(k)
            used_t.add(tid)
        for k, s in enumerate(found):
            if k not in used_s:
                t = _Track(len(tracks))
                t.obs.append((rec, k, s))
                tracks.append(t)
    assignment = {}
    out = []
    for t in tracks:
        for rec, k, _ in t.obs:
            assignment[(rec["frame_index"], k)] = t.id
        stairs = [s for _, _, s in t.obs]
        params = {}
        for key in PARAMETERS:
            params[key] = _stats([s[key] for s in stairs if s.get(key) is not None])
        best_rec, _, best = max(t.obs, key=lambda o: (o[2].get("confidence") or 0.0, o[2].get("steps") or 0))
        out.append({
            "id": t.id,
            "direction": stairs[0].get("direction"),
            "frames_seen": len(t.obs),
            "frame_indices": [rec["frame_index"] for rec, _, _ in t.obs],
            "first_stamp": t.obs[0][0].get("stamp"),
            "last_stamp": t.obs[-1][0].get("stamp"),
            "best_frame_index": best_rec["frame_index"],
            "parameters": params,
            "railing_left_fraction": round(float(np.mean([bool(s.get("railing_left")) for s in stairs])), 3),
            "railing_right_fraction": round(float(np.mean([bool(s.get("railing_right")) for s in stairs])), 3),
            "series": [{"frame_index": rec["frame_index"], "stamp": rec.get("stamp"),
                        **{key: s.get(key) for key in PARAMETERS}} for rec, _, s in t.obs],
        })
    out.sort(key=lambda d: (-d["frames_seen"], -(d["parameters"]["confidence"] or {}).get("median", 0.0), d["id"]))
    return out, assignment


# ------------------------------------------------------------------------------------ outputs

def _csv_rows(records: list, assignment: dict) -> Iterator[dict]:
    for rec in records:
        base = {"frame_index": rec.get("frame_index"), "stamp": rec.get("stamp"),
                "points_in": rec.get("points_in"), "runtime_ms": rec.get("runtime_ms"),
                "error": rec.get("error", "")}
        found = rec.get("staircases") or []
        if not found:
            yield base
            continue
        for k, s in enumerate(found):
            row = dict(base, staircase=k, track=assignment.get((rec.get("frame_index"), k), ""))
            row["direction"] = s.get("direction")
            for key in PARAMETERS + ("railing_left", "railing_right"):
                row[key] = s.get(key)
            c = _nosing_centre(s)
            if c is not None:
                row["nosing_x"], row["nosing_y"], row["nosing_z"] = (round(float(v), 4) for v in c)
            yield row


def write_csv(path: Path, records: list, assignment: dict) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, restval="", extrasaction="ignore")
        writer.writeheader()
        for row in _csv_rows(records, assignment):
            writer.writerow({k: ("" if v is None else v) for k, v in row.items()})


def _dumps(data, **kwargs) -> str:
    return json.dumps(finite_or_none(data), allow_nan=False, **kwargs)


def _write_json(path: Path, data) -> None:
    write_json(path, finite_or_none(data), indent=2)


def load_truth(bag_path) -> Optional[dict]:
    """The `<bag>.truth.json` written beside a simulated recording, or None."""
    path = truth_path(bag_path)
    if not path.is_file():
        return None
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except (OSError, ValueError) as exc:
        log.warning("%s: ignored, not readable JSON (%s)", path, exc)
        return None


def truth_staircase(truth: Optional[dict]) -> Optional[dict]:
    """The static staircase parameters of a truth file: {rise_m, run_m, width_m, ...} or None."""
    if not truth:
        return None
    for key in ("staircase", "stairs", "truth"):
        value = truth.get(key)
        if isinstance(value, dict):
            if isinstance(value.get("staircases"), list) and value["staircases"]:
                return value["staircases"][0]
            return value
    return None


# ------------------------------------------------------------------------------------ frames in

def _cloud_tasks(bag: BagReader, topic: str, msgtype: str, every: int, start_s, end_s) -> Iterator[FrameTask]:
    for m in bag.messages(topic, start_s=start_s, end_s=end_s, every=every):
        yield FrameTask(m.index, m.time_ns, msgtype, raw=m.raw)


def _scan_tasks(bag: BagReader, topic: str, every: int, start_s, end_s) -> Iterator[FrameTask]:
    """Assembled clouds of a tilting laser (LaserScan + /tf), from stair_detector.io.scan_source."""
    try:
        from stair_detector.io import scan_source
    except ImportError as exc:
        raise BagError(f"{bag.name}: {topic} is a {LASERSCAN} topic, but the tilting-laser assembler "
                       f"(stair_detector.io.scan_source) is not available ({exc})") from None
    for k, cloud in enumerate(scan_source.iter_assembled_clouds(bag, topic, start_s=start_s, end_s=end_s)):
        if k % every:
            continue
        xyz, frame_id, stamp_ns, time_ns = _assembled_parts(cloud)
        yield FrameTask(k, time_ns, LASERSCAN, xyz=xyz, frame_id=frame_id, stamp_ns=stamp_ns)


def _assembled_parts(cloud) -> tuple:
    """(xyz, frame_id, stamp_ns, bag time ns) of what the assembler yields."""
    xyz = getattr(cloud, "xyz", None)
    if xyz is None:
        xyz = getattr(cloud, "points")
    frame_id = str(getattr(cloud, "frame_id", "") or "")
    stamp = getattr(cloud, "stamp_ns", None)
    if stamp is None:
        stamp_s = getattr(cloud, "stamp", None)
        if stamp_s is None:
            stamp_s = getattr(cloud, "stamp_s", 0.0)
        stamp = int(round(float(stamp_s) * 1e9))
    time_ns = getattr(cloud, "time_ns", None)
    return np.asarray(xyz, dtype=np.float64), frame_id, int(stamp), int(time_ns if time_ns is not None else stamp)


# ------------------------------------------------------------------------------------ main entry

def _clear_outputs(out_dir: Path) -> None:
    for name in OUTPUT_FILES:
        path = out_dir / name
        if path.exists():
            path.unlink()


def analyze_bag(bag_path, out_dir=None, topic: Optional[str] = None, config: Optional[Config] = None,
                up=None, every: int = 1, start_s: Optional[float] = None, end_s: Optional[float] = None,
                jobs: int = 1, progress: bool = True, write_bag=None, report: bool = True,
                gravity_frame: Optional[str] = None, floor_frame: Optional[str] = None) -> AnalysisSummary:
    """Analyse every `every`-th cloud of `topic` (default: the only PointCloud2 topic) of a ROS 1
    bag in the window [start_s, end_s] seconds from its start, and write the outputs into `out_dir`
    (default `out/<bag name>/`).

    up: the up vector in the cloud frame (gravity = -up is given to `detect`); None: estimated.
    gravity_frame, floor_frame: tf frames of the bag's /tf and /tf_static, as the node's
    ~gravity_frame and ~floor_frame: gravity and floor.sensor_height_m for each cloud (FramePriors).
    write_bag: also write a result bag (floor, stairs, JSON per frame) there.
    report: draw report.png (off: faster, e.g. in tests).
    Raises BagError for a bag that cannot be read at all; for a damaged bag, after writing the
    outputs of the frames before the damage (`BagError.summary` holds them).
    KeyboardInterrupt is re-raised after frames.jsonl, frames.csv and summary.json are written.
    """
    config = config or Config()
    if every < 1:
        raise BagError(f"every must be at least 1, got {every}")
    if jobs < 1:
        raise BagError(f"jobs must be at least 1, got {jobs}")
    bag_path = Path(bag_path)
    source = str(bag_path)
    gravity = None
    if up is not None:
        u = np.asarray(up, dtype=float)
        if u.shape != (3,) or not np.all(np.isfinite(u)) or np.linalg.norm(u) < 1e-9:
            raise BagError(f"up must be a non-zero X,Y,Z vector, got {up!r}")
        gravity = -u / np.linalg.norm(u)
        if gravity_frame:
            raise BagError("give up or gravity_frame, not both: each says where gravity points")
    with BagReader(bag_path) as bag:
        info = pick_cloud_topic(bag, topic)
        priors = read_priors(bag, gravity, gravity_frame, floor_frame)
        out_dir = Path(out_dir) if out_dir is not None else Path("out") / bag_path.stem
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(f"{out_dir}: cannot create the output directory ({exc.strerror or exc})") from None
        _clear_outputs(out_dir)
        summary = AnalysisSummary(bag=source, topic=info.name, msgtype=info.msgtype, out_dir=out_dir,
                                  truth=truth_staircase(load_truth(bag_path)), method=config.method,
                                  up=None if gravity is None else [round(float(v), 4) for v in -gravity])
        if info.msgtype == POINTCLOUD2:
            total = bag.count([info.name], start_s, end_s, every)
            tasks = _cloud_tasks(bag, info.name, info.msgtype, every, start_s, end_s)
        else:
            total = None
            tasks = _scan_tasks(bag, info.name, every, start_s, end_s)
        if priors.tf is not None:
            summary.tf = {"gravity_frame": priors.gravity_frame, "floor_frame": priors.floor_frame}
        _run(summary, tasks, source, total, config, priors, jobs, progress, write_bag, report)
    return summary


def _run(summary: AnalysisSummary, tasks, source: str, total, config: Config, priors: FramePriors, jobs: int,
         progress: bool, write_bag, report: bool) -> None:
    from tqdm import tqdm

    out_dir = summary.out_dir
    jsonl_path = out_dir / "frames.jsonl"
    records: list = []
    best: list = []  # heap of (confidence, -frame_index, frame_index, outcome): the most confident frames
    detect_ms: list = []
    interrupted = False
    result_bag = ResultBagWriter(write_bag) if write_bag else None
    if jobs == 1:
        _init_worker(config, priors, False)
        outcomes = _run_serial(tasks, source)
    else:
        outcomes = _run_parallel(tasks, source, jobs, config, priors)
    bar = tqdm(total=total, unit="frame", desc=Path(source).name, file=sys.stderr, disable=not progress,
               dynamic_ncols=True, leave=False)
    start = time.perf_counter()
    try:
        with open(jsonl_path, "w", encoding="utf-8") as fh:
            try:
                for outcome in outcomes:
                    rec = outcome.record
                    fh.write(_dumps(rec) + "\n")
                    fh.flush()  # line by line: an interrupted run leaves whole lines only
                    records.append(rec)
                    if rec.get("error"):
                        summary.frames_failed += 1
                    else:
                        detect_ms.append(rec.get("runtime_ms") or 0.0)
                        if rec.get("staircases"):
                            summary.frames_with_staircase += 1
                            conf = max((s.get("confidence") or 0.0) for s in rec["staircases"])
                            item = (conf, -outcome.index, outcome.index, outcome)
                            if len(best) < _KEEP_BEST:
                                heapq.heappush(best, item)
                            else:
                                heapq.heappushpop(best, item)
                    if result_bag is not None:
                        _write_result_frame(result_bag, outcome)
                    bar.update(1)
            except KeyboardInterrupt:
                interrupted = True
            except BagError as exc:
                summary.damage = str(exc)
    finally:
        outcomes.close()  # stops the pool now, also when the loop above ended by an exception
        bar.close()
        if result_bag is not None:
            result_bag.close()
            summary.result_bag = str(result_bag.path)
    summary.elapsed_s = time.perf_counter() - start
    summary.frames = len(records)
    summary.frames_per_s = summary.frames / summary.elapsed_s if summary.elapsed_s > 0 else 0.0
    summary.detect_ms_median = round(float(np.median(detect_ms)), 2) if detect_ms else None
    summary.interrupted = interrupted
    summary.files["frames.jsonl"] = str(jsonl_path)
    if summary.tf is not None:
        _count_missing_transforms(summary, records)

    tracks, assignment = track_staircases(records)
    summary.staircases = tracks
    write_csv(out_dir / "frames.csv", records, assignment)
    summary.files["frames.csv"] = str(out_dir / "frames.csv")
    if report and not interrupted:  # an interrupted run ends fast: no plot
        from stair_detector.io.report import write_report
        best_outcome = _pick_best(best, tracks)
        write_report(out_dir / "report.png", records, tracks,
                     best_result=None if best_outcome is None else best_outcome.result,
                     best_record=None if best_outcome is None else best_outcome.record,
                     truth=summary.truth, title=f"{Path(source).name}  {summary.topic}")
        summary.files["report.png"] = str(out_dir / "report.png")
    summary.files["summary.json"] = str(out_dir / "summary.json")
    data = summary.to_dict()
    data["config"] = config.to_dict()
    _write_json(out_dir / "summary.json", data)
    if interrupted:
        raise KeyboardInterrupt
    if summary.damage:
        raise BagError(f"{summary.damage}; the results of the {summary.frames} frames analysed before it "
                       f"are in {out_dir}",
                       summary=summary)


def _count_missing_transforms(summary: AnalysisSummary, records: list) -> None:
    """summary.tf gets how many clouds went without each named frame's transform, and a warning says so."""
    for key, missing_when, why in (
            ("gravity_frame", lambda p: p["gravity_from"] != "tf", "at their stamp: up estimated for them"),
            ("floor_frame", lambda p: p["sensor_height_m"] is None,
             f"at their stamp, or a height outside (0, {MAX_SENSOR_HEIGHT_M:g}] m in it: floor.sensor_height_m as "
             "configured for them")):
        if not summary.tf[key]:
            continue
        missing = sum(1 for rec in records if "priors" in rec and missing_when(rec["priors"]))
        summary.tf[f"{key}_missing"] = missing
        if missing:
            log.warning("%s: %d of %d clouds had no transform to %s '%s' %s", Path(summary.bag).name, missing,
                        len(records), key, summary.tf[key], why)


def _pick_best(best: list, tracks: list) -> Optional[FrameOutcome]:
    """The kept frame where the main track's staircase is most confident, else the most confident."""
    if not best:
        return None
    kept = {item[2]: item[3] for item in best}
    if tracks:
        for frame_index in sorted(tracks[0]["frame_indices"], key=lambda i: -_conf_of(kept.get(i))):
            if frame_index in kept:
                return kept[frame_index]
    return max(best)[3]


def _conf_of(outcome: Optional[FrameOutcome]) -> float:
    if outcome is None or not outcome.record.get("staircases"):
        return -1.0
    return max((s.get("confidence") or 0.0) for s in outcome.record["staircases"])


def _write_result_frame(writer: ResultBagWriter, outcome: FrameOutcome) -> None:
    result = outcome.result
    floor_xyz = stairs_xyz = steps = None  # a frame with an error gets its JSON only
    if result is not None:
        floor_xyz = result.floor.points if result.floor is not None else np.empty((0, 3))
        parts, step_parts = [np.empty((0, 3))], [np.empty(0, np.int32)]
        for s in result.staircases:
            p = np.asarray(s.points, dtype=float).reshape(-1, 3)
            k = np.asarray(s.step_index).reshape(-1)
            parts.append(p)
            step_parts.append(k.astype(np.int32) if len(k) == len(p) else np.zeros(len(p), np.int32))
        stairs_xyz, steps = np.concatenate(parts), np.concatenate(step_parts)
    writer.write(outcome.time_ns, outcome.frame_id, outcome.stamp_ns, floor_xyz, stairs_xyz,
                 _dumps(outcome.record), stairs_step=steps)
