"""A simulated tilting-laser recording: a ROS 1 bag as a URG-04LX on a pan-tilt unit would leave it.

`write_tilt_bag(path, seed, sweeps)` scans a random scene (simulator, `urg04lx`) with `sweeps`
nods, alternately up (tilt_min -> tilt_max) and down, and writes

- `/scan` sensor_msgs/LaserScan, frame `laser`, 10 Hz, one message per simulated scan;
- `/tf` tf2_msgs/TFMessage `base_link` -> `laser` (the tilt joint) at `tf_rate_hz`, sampled half a
  period off the scans so that a scan's pose is an interpolation between two samples, plus one
  sample where each sweep begins and ends (the joint turns there);
- with `odom=True`, `/tf_static` `odom` -> `base_link`: the pan-tilt base in the simulator's world,
  so `odom` is the world frame (z up, floor at z = 0) and the tf root. Without it (the default)
  `base_link` is the root, so that offline analysis (which assembles in the tf root) hands the
  detector clouds with the sensor at the origin, as it expects;

and `<bag>.truth.json` beside it (scene, ground truth in the base frame, sweep timing), with the
simulator's direct 3D cloud of every sweep (base frame, in the bag's scan order) in
`<bag>.truth.npz` as `sweep_<i>` arrays. The returned dict is the JSON's content.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import numpy as np

from stair_detector.errors import StairDetectorError
from stair_detector.io.bags import TF_MSGTYPE, TF_STATIC_TOPIC, TF_TOPIC
from stair_detector.io.files import write_json
from stair_detector.io.recording import truth_path

SCAN_TOPIC = "/scan"
FIXED_FRAME = "odom"
BASE_FRAME = "base_link"
LASER_FRAME = "laser"
START_S = 1000.0  # stamp of the first scan: ROS time 0 means "no stamp" to tf


class TiltRecordingError(StairDetectorError):
    """A tilting-laser recording cannot be written (bad arguments, unwritable path)."""


def tilt_sweeps(mesh, base_pose_W, rng, sweeps: int, scans_per_sweep: Optional[int] = None) -> list:
    """`sweeps` simulated nods, alternately up and down: [(TiltSweep, order of its scans)]."""
    from stair_detector.simulate import scan_tilting_urg

    out = []
    for i in range(sweeps):
        kw = {} if scans_per_sweep is None else {"scans_per_sweep": int(scans_per_sweep)}
        sweep = scan_tilting_urg(mesh, base_pose_W, rng, **kw)
        n = len(sweep.stamps_s)
        # the simulator always nods upwards; a downward nod is the same scans in reverse order
        # (each scan is taken at one instant, so only the order and the stamps change)
        order = np.arange(n) if i % 2 == 0 else np.arange(n)[::-1]
        out.append((sweep, order))
    return out


def write_tilt_bag(path, seed: int = 0, sweeps: int = 2, *, kind: str = "ascending",
                   scans_per_sweep: Optional[int] = None, tf_rate_hz: float = 20.0,
                   tf_missing_scans: int = 0, odom: bool = False) -> dict:
    """Write the recording (see the module doc); return the truth dict also written as JSON.

    kind: the simulator's scene kind (random_scene(kind, seed, "urg04lx")). scans_per_sweep:
    default the simulator's (150, a 30 s nod period). tf_missing_scans: the tilt joint's tf starts
    only after this many scans (their transforms are missing: a recording started before
    robot_state_publisher), for testing. odom: also publish the static odom -> base_link.
    """
    from rosbags.rosbag1 import Writer

    from stair_detector.io.bags import transform_stamped, typestore
    from stair_detector.simulate import build_mesh, compute_truth, random_scene
    from stair_detector.simulate.scenes import pose
    from stair_detector.simulate.sensors import URG_LASER_HEIGHT_M, URG_SCAN_HZ

    if isinstance(sweeps, bool) or not isinstance(sweeps, int) or not 1 <= sweeps <= 100:
        raise TiltRecordingError(f"sweeps: {sweeps!r} is out of range; allowed 1 to 100")
    if not (math.isfinite(tf_rate_hz) and 1.0 <= tf_rate_hz <= 1000.0):
        raise TiltRecordingError(f"tf_rate_hz: {tf_rate_hz!r} is out of range; allowed 1 to 1000")
    path = Path(path)
    spec = random_scene(kind, int(seed), sensor="urg04lx")
    mesh = build_mesh(spec)
    base_W = mesh.sensor_pose_W
    rng = np.random.default_rng([int(seed), 21])
    nods = tilt_sweeps(mesh, base_W, rng, sweeps, scans_per_sweep)

    # the whole recording's scans in time order: stamps, tilt, ranges
    period = 1.0 / URG_SCAN_HZ
    stamps, tilts, ranges, info, truth_points = [], [], [], [], {}
    k = 0
    for i, (sweep, order) in enumerate(nods):
        n = len(order)
        st = START_S + (k + np.arange(n)) * period
        stamps.append(st)
        tilts.append(sweep.tilt_deg[order])
        ranges.append(sweep.ranges[order])
        # the direct cloud, reordered scan by scan to the bag's order (beams stay in order)
        rank = np.empty(n, np.int64)
        rank[order] = np.arange(n)
        idx = np.lexsort((sweep.beam_index, rank[sweep.scan_index]))
        truth_points[f"sweep_{i}"] = sweep.points[idx]
        info.append({"index": i, "direction": "up" if i % 2 == 0 else "down", "scans": int(n),
                     "start_s": float(st[0]), "end_s": float(st[-1]), "points": int(len(idx)),
                     "tilt_start_deg": float(sweep.tilt_deg[order[0]]),
                     "tilt_end_deg": float(sweep.tilt_deg[order[-1]])})
        k += n
    stamps, tilts, ranges = np.concatenate(stamps), np.concatenate(tilts), np.concatenate(ranges)
    if not 0 <= int(tf_missing_scans) < len(stamps):
        raise TiltRecordingError(f"tf_missing_scans: {tf_missing_scans!r} is out of range; allowed 0 to "
                                 f"{len(stamps) - 1}")

    # tilt joint tf: half a tf period off the scan stamps, covering every scan (but the missing ones)
    dt = 1.0 / tf_rate_hz
    tf_first = stamps[int(tf_missing_scans)] - dt / 2 if tf_missing_scans else stamps[0] - dt / 2
    # the tilt moves linearly in time within a sweep and dwells for one scan period at the turning
    # point; the joint's tf also has a sample at each sweep's first and last scan (where the tilt
    # controller turns), so that interpolating between tf samples is exact
    ends = np.array([[d["start_s"], d["end_s"]] for d in info]).ravel()
    tf_stamps = np.union1d(np.arange(tf_first, stamps[-1] + dt, dt), ends[ends >= tf_first])
    tf_tilts = np.interp(tf_stamps, stamps, tilts)
    offset = pose((0.0, 0.0, URG_LASER_HEIGHT_M))

    store = typestore()
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    TFMessage, LaserScan = T[TF_MSGTYPE], T["sensor_msgs/msg/LaserScan"]

    def time_msg(t: float):
        sec = int(math.floor(t))
        return Time(sec=sec, nanosec=int(round((t - sec) * 1e9)) % 1_000_000_000)

    def tf_msg(stamp: float, parent: str, child: str, m: np.ndarray, seq: int):
        return transform_stamped(time_msg(stamp), parent, child, m, seq)

    events = []  # (time, order, topic, message)
    if odom:
        events.append((stamps[0] - 1.0, 0, TF_STATIC_TOPIC,
                       TFMessage(transforms=[tf_msg(stamps[0] - 1.0, FIXED_FRAME, BASE_FRAME, base_W, 0)])))
    for j, (t, a) in enumerate(zip(tf_stamps, tf_tilts)):
        events.append((t, 1, TF_TOPIC, TFMessage(transforms=[tf_msg(t, BASE_FRAME, LASER_FRAME,
                                                                    pose((0, 0, 0), 0.0, a) @ offset, j)])))
    sweep0 = nods[0][0]
    angle_max = float(sweep0.angle_min + (ranges.shape[1] - 1) * sweep0.angle_increment)
    for j, (t, r) in enumerate(zip(stamps, ranges)):
        events.append((t, 2, SCAN_TOPIC, LaserScan(
            header=Header(seq=j, stamp=time_msg(t), frame_id=LASER_FRAME),
            angle_min=float(sweep0.angle_min), angle_max=angle_max,
            angle_increment=float(sweep0.angle_increment), time_increment=0.0, scan_time=period,
            range_min=float(sweep0.range_min), range_max=float(sweep0.range_max),
            ranges=np.asarray(r, dtype=np.float32), intensities=np.zeros(0, np.float32))))
    events.sort(key=lambda e: (e[0], e[1]))

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():
            path.unlink()
        with Writer(path) as writer:
            conns = {} if not odom else {
                TF_STATIC_TOPIC: writer.add_connection(TF_STATIC_TOPIC, TF_MSGTYPE, typestore=store,
                                                       latching=1, callerid="/robot_state_publisher")}
            conns.update({
                TF_TOPIC: writer.add_connection(TF_TOPIC, TF_MSGTYPE, typestore=store,
                                                callerid="/robot_state_publisher"),
                SCAN_TOPIC: writer.add_connection(SCAN_TOPIC, "sensor_msgs/msg/LaserScan", typestore=store,
                                                  callerid="/hokuyo_node"),
            })
            for t, _, topic, msg in events:
                writer.write(conns[topic], int(round(t * 1e9)), store.serialize_ros1(msg, msg.__msgtype__))
    except OSError as exc:
        raise TiltRecordingError(f"{path}: cannot be written ({exc.strerror or exc})") from None

    frame_truth = compute_truth(mesh, "urg04lx", base_W, sweep0.points, sweep0.labels, sweep0.steps, int(seed),
                                frame="base")
    npz = path.with_name(path.name + ".truth.npz")
    np.savez_compressed(npz, **truth_points)
    truth = {
        "bag": path.name, "seed": int(seed), "kind": kind, "sensor": "urg04lx",
        "scan_topic": SCAN_TOPIC, "tf_topic": TF_TOPIC, "fixed_frame": FIXED_FRAME if odom else BASE_FRAME,
        "base_frame": BASE_FRAME,
        "laser_frame": LASER_FRAME, "scan_hz": URG_SCAN_HZ, "tf_rate_hz": float(tf_rate_hz),
        "tf_missing_scans": int(tf_missing_scans), "scans": int(len(stamps)),
        "base_pose_world": [[float(v) for v in row] for row in base_W],
        "sweeps": info, "points_file": npz.name,
        "spec": spec.to_dict(), "truth": frame_truth.to_dict(),
    }
    write_json(truth_path(path), truth, indent=1)
    return truth


def load_truth_points(bag_path) -> dict:
    """{"sweep_0": (N, 3), ...}: the simulator's direct cloud of each sweep, base frame."""
    path = Path(bag_path)
    with np.load(path.with_name(path.name + ".truth.npz")) as data:
        return {k: data[k] for k in data.files}
