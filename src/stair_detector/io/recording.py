"""Simulated recordings: ROS 1 bags made from the simulator, with their ground truth beside them.

`write_simulated_bag(path)` (HDL-32E) writes a robot driving towards a staircase:
`/velodyne_points` sensor_msgs/PointCloud2 in frame `velodyne` at 10 Hz, laid out like
velodyne_pointcloud's PointXYZIR (x, y, z float32 at 0, 4, 8; intensity float32 at 16; ring
uint16 at 20; point_step 32), and `<bag>.truth.json`: the scene, the static staircase truth and
each frame's truth (in the sensor frame of that frame). With `tf=True` the bag also holds tf as a
robot publishes it (REP 105, REP 120): `/tf_static` `base_footprint` -> `velodyne` (the mount:
the sensor's height, pitch and roll) and `/tf` `odom` -> `base_footprint` at each cloud's stamp
(the robot on the floor, z up). Same arguments, same bytes.
For sensor "urg04lx" it delegates to `stair_detector.io.tilt_recording.write_tilt_bag`.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import numpy as np

from stair_detector.io.bags import POINTCLOUD2, TF_MSGTYPE, TF_STATIC_TOPIC, TF_TOPIC, BagError, BagWriter
from stair_detector.io.files import write_json

CLOUD_TOPIC = "/velodyne_points"
FRAME_ID = "velodyne"
BASE_FRAME = "base_footprint"
ODOM_FRAME = "odom"
RATE_HZ = 10.0
SPEED_MPS = 0.5
START_S = 1_700_000_000.0  # ROS time of the first frame (a fixed date keeps the bag reproducible)
DEFAULT_FRAMES = 30

# velodyne_pointcloud's PointXYZIR: PCL's 16-byte xyz+pad, intensity, ring, padded to 32 bytes.
VELODYNE_DTYPE = np.dtype({"names": ["x", "y", "z", "intensity", "ring"],
                           "formats": ["<f4", "<f4", "<f4", "<f4", "<u2"],
                           "offsets": [0, 4, 8, 16, 20], "itemsize": 32})
_FIELDS = (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 7), ("ring", 20, 4))  # FLOAT32=7, UINT16=4


def truth_path(bag_path) -> Path:
    """Where a simulated recording's truth lies: `<bag>.truth.json`, beside it."""
    return Path(str(bag_path) + ".truth.json")


def sample_scene(seed: int = 0):
    """The sample recording's scene: an 8-step flight (rise 0.17 m, run 0.29 m, width 1.2 m) with a
    railing on the right, 3.5 m ahead and turned a little, in a room with some boxes; `seed` places
    the boxes (the flight is the same for every seed)."""
    from stair_detector.simulate import SceneSpec, StairSpec
    stairs = StairSpec(rise_m=0.17, run_m=0.29, width_m=1.2, steps=8, landing_depth_m=1.5, start_distance_m=3.5,
                       lateral_offset_m=0.3, yaw_deg=8.0, side_walls=False, railing="right",
                       railing_height_m=0.9, railing_posts=True)
    return SceneSpec(kind="ascending", stairs=stairs, room=True, ceiling_height_m=3.0, clutter_boxes=3,
                     sensor_height_m=0.8, sensor_pitch_deg=0.0, sensor_roll_deg=0.0, sensor_yaw_deg=0.0,
                     seed=int(seed))


def velodyne_cloud_msg(points: np.ndarray, intensity: np.ndarray, ring: np.ndarray, frame_id: str,
                       stamp_ns: int):
    """A rosbags PointCloud2 with velodyne_pointcloud's XYZIR layout (unorganized, dense)."""
    from stair_detector.io.bags import ros_time, typestore
    T = typestore().types
    n = len(points)
    cloud = np.zeros(n, dtype=VELODYNE_DTYPE)
    cloud["x"], cloud["y"], cloud["z"] = (points[:, i] for i in range(3))
    cloud["intensity"] = intensity
    cloud["ring"] = ring
    header = T["std_msgs/msg/Header"](seq=0, stamp=ros_time(stamp_ns), frame_id=frame_id)
    fields = [T["sensor_msgs/msg/PointField"](name=name, offset=offset, datatype=datatype, count=1)
              for name, offset, datatype in _FIELDS]
    return T["sensor_msgs/msg/PointCloud2"](header=header, height=1, width=n, fields=fields, is_bigendian=False,
                                            point_step=VELODYNE_DTYPE.itemsize, row_step=VELODYNE_DTYPE.itemsize * n,
                                            data=cloud.view(np.uint8).reshape(-1), is_dense=True)


def _static_truth(truth: dict, spec) -> dict:
    s = spec.stairs
    keys = ("kind", "is_staircase", "direction", "rise_m", "run_m", "width_m", "steps_total", "slope_deg",
            "height_m", "railing_left", "railing_right", "railing_height_m")
    out = {k: truth.get(k) for k in keys}
    out["steps"] = out.pop("steps_total")
    if out.get("slope_deg") is None and s is not None:
        out["slope_deg"] = round(math.degrees(math.atan2(s.rise_m, s.run_m)), 3)
    return out


def _footprint_pose(sensor_pose_W: np.ndarray) -> np.ndarray:
    """base_footprint in the world: under the sensor on the floor (z = 0), turned by its heading alone."""
    heading = math.atan2(sensor_pose_W[1, 0], sensor_pose_W[0, 0])
    c, s = math.cos(heading), math.sin(heading)
    base = np.eye(4)
    base[:2, :2] = [[c, -s], [s, c]]
    base[:2, 3] = sensor_pose_W[:2, 3]
    return base


def _write_tf(bag: BagWriter, sensor_pose_W: np.ndarray, stamp_ns: int, first: bool) -> None:
    """odom -> base_footprint at the cloud's stamp, and on the first frame the mount base_footprint ->
    velodyne on /tf_static (the simulated robot drives level: its mount stays the same)."""
    from stair_detector.assembler import invert_transform
    from stair_detector.io.bags import ros_time, transform_stamped, typestore
    T = typestore().types
    stamp = ros_time(stamp_ns)
    base_W = _footprint_pose(sensor_pose_W)
    if first:
        mount = invert_transform(base_W) @ sensor_pose_W
        bag.write_msg(TF_STATIC_TOPIC, TF_MSGTYPE, stamp_ns,
                      T[TF_MSGTYPE](transforms=[transform_stamped(stamp, BASE_FRAME, FRAME_ID, mount)]), latching=True)
    odom = T[TF_MSGTYPE](transforms=[transform_stamped(stamp, ODOM_FRAME, BASE_FRAME, base_W)])
    bag.write_msg(TF_TOPIC, TF_MSGTYPE, stamp_ns, odom)


def write_simulated_bag(path, sensor: str = "hdl32e", seed: int = 0, n_frames: Optional[int] = None,
                        spec=None, speed_mps: float = SPEED_MPS, rate_hz: float = RATE_HZ, tf: bool = False) -> dict:
    """Write a deterministic simulated recording to `path` and its truth to `<path>.truth.json`;
    return the truth (the JSON's content).

    hdl32e: `n_frames` (default 30) frames at `rate_hz` of a robot driving at `speed_mps` towards
    the flight of `spec` (default `sample_scene(seed)`); seed also seeds the sensor noise.
    urg04lx: `write_tilt_bag(path, seed)` (n_frames, when given, is the number of tilt sweeps).
    tf: also write /tf and /tf_static (hdl32e only; the tilting laser's bag always has its tf).
    """
    if sensor == "urg04lx":
        from stair_detector.io.tilt_recording import write_tilt_bag
        return write_tilt_bag(path, seed) if n_frames is None else write_tilt_bag(path, seed, sweeps=int(n_frames))
    if sensor != "hdl32e":
        raise BagError(f"sensor: {sensor!r} is not allowed; choose hdl32e or urg04lx")
    from stair_detector.simulate import simulate_drive

    n_frames = DEFAULT_FRAMES if n_frames is None else n_frames
    if isinstance(n_frames, bool) or not isinstance(n_frames, int) or not 1 <= n_frames <= 100000:
        raise BagError(f"n_frames: {n_frames!r} is out of range; allowed 1 to 100000")
    spec = spec if spec is not None else sample_scene(seed)
    path = Path(path)
    frames_truth = []
    static = None
    period_ns = int(round(1e9 / rate_hz))
    start_ns = int(START_S * 1e9)
    start_xy = None
    with BagWriter(path) as bag:
        for i, frame in enumerate(simulate_drive(spec, n_frames, speed_mps=speed_mps, rate_hz=rate_hz, seed=seed)):
            if start_xy is None:
                start_xy = frame.sensor_pose_W[:2, 3].copy()
            stamp_ns = start_ns + i * period_ns
            msg = velodyne_cloud_msg(frame.points, frame.fields["intensity"], frame.fields["ring"], FRAME_ID,
                                     stamp_ns)
            if tf:
                _write_tf(bag, frame.sensor_pose_W, stamp_ns, first=i == 0)
            bag.write_msg(CLOUD_TOPIC, POINTCLOUD2, stamp_ns, msg)
            truth = frame.truth.to_dict()
            if static is None:
                static = _static_truth(truth, spec)
            frames_truth.append({"frame_index": i, "stamp": round(stamp_ns / 1e9, 6), "points": int(len(frame.points)),
                                 "sensor_travel_m": round(float(np.linalg.norm(frame.sensor_pose_W[:2, 3] - start_xy)), 4),
                                 **truth})
    result = {
        "bag": path.name, "sensor": "hdl32e", "seed": int(seed), "topic": CLOUD_TOPIC, "frame_id": FRAME_ID,
        "rate_hz": float(rate_hz), "speed_mps": float(speed_mps), "n_frames": int(n_frames),
        "start_stamp": START_S, "layout": "velodyne_pointcloud XYZIR, point_step 32",
        "tf": {"odom_frame": ODOM_FRAME, "base_frame": BASE_FRAME} if tf else None,
        "spec": spec.to_dict(), "staircase": static, "frames": frames_truth,
    }
    truth_file = truth_path(path)
    try:
        write_json(truth_file, result, indent=1)
    except OSError as exc:
        raise BagError(f"{truth_file}: cannot be written ({exc.strerror or exc})") from None
    return result

