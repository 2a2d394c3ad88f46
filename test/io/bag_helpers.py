"""Small generated bags with known geometry, for the bag, analysis and CLI tests."""
from __future__ import annotations

import struct
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from stair_detector.io.bags import (LASERSCAN, POINTCLOUD2, STRING, TF_MSGTYPE, TF_STATIC_TOPIC, BagReader, BagWriter,
                                    string_msg, transform_stamped, typestore)
from stair_detector.io.pointcloud2 import to_rosbags

T0_S = 1_600_000_000
RISE_M, RUN_M, WIDTH_M, STEPS = 0.17, 0.29, 1.2, 5


def staircase_cloud(rise=RISE_M, run=RUN_M, width=WIDTH_M, steps=STEPS, start_x=2.0, sensor_h=0.8,
                    spacing=0.04, seed=0, shift_x=0.0) -> np.ndarray:
    """An ascending flight in front of the sensor (sensor frame, z up, floor at z = -sensor_h):
    `steps` risers of `rise`, treads of `run`, `width` wide, the first riser at x = start_x - shift_x,
    a floor around it; surfaces sampled on a grid of `spacing` with 5 mm noise."""
    rng = np.random.default_rng(seed)

    def grid(a0, a1, b0, b1):
        a, b = np.arange(a0, a1, spacing), np.arange(b0, b1, spacing)
        A, B = np.meshgrid(a, b, indexing="ij")
        return A.ravel(), B.ravel()

    pts = []
    end_x = start_x + steps * run + 1.0
    for x0, x1, y0, y1 in ((0.5, start_x, -2.0, 2.0), (start_x, end_x, -2.0, -width / 2),
                           (start_x, end_x, width / 2, 2.0)):
        x, y = grid(x0, x1, y0, y1)
        pts.append(np.c_[x, y, np.zeros_like(x)])
    for k in range(steps):
        z, y = grid(k * rise, (k + 1) * rise, -width / 2, width / 2)
        pts.append(np.c_[np.full_like(z, start_x + k * run), y, z])
        depth = run if k < steps - 1 else 1.0  # the top tread runs on as the landing
        x, y = grid(start_x + k * run, start_x + k * run + depth, -width / 2, width / 2)
        pts.append(np.c_[x, y, np.full_like(x, (k + 1) * rise)])
    p = np.concatenate(pts)
    p[:, 0] -= shift_x
    p[:, 2] -= sensor_h
    return p + rng.normal(0.0, 0.005, p.shape)


def cloud_msg(xyz: np.ndarray, stamp_ns: int, frame_id: str = "velodyne"):
    n = len(xyz)
    extra = {"intensity": np.linspace(0, 100, n).astype(np.float32), "ring": (np.arange(n) % 32).astype(np.uint16)}
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return to_rosbags(xyz, extra, frame_id, sec, nsec)


def write_cloud_bag(path, clouds: Sequence[np.ndarray], topic: str = "/velodyne_points", rate_hz: float = 10.0,
                    extra_cloud_topics: Sequence[str] = (), chatter: bool = True,
                    chunk_bytes: Optional[int] = None) -> Path:
    """One PointCloud2 message per cloud on `topic` (and the same on each extra topic), and a
    std_msgs/String /chatter message per frame."""
    path = Path(path)
    with BagWriter(path, chunk_bytes=chunk_bytes) as bag:
        for i, xyz in enumerate(clouds):
            t = T0_S * 1_000_000_000 + int(round(i * 1e9 / rate_hz))
            for name in (topic, *extra_cloud_topics):
                bag.write_msg(name, POINTCLOUD2, t, cloud_msg(xyz, t))
            if chatter:
                bag.write_msg("/chatter", STRING, t, string_msg(f"frame {i}"))
    return path


def write_string_bag(path, n: int = 3) -> Path:
    with BagWriter(path) as bag:
        for i in range(n):
            bag.write_msg("/chatter", STRING, (T0_S + i) * 1_000_000_000, string_msg(f"hello {i}"))
            bag.write_msg("/rosout_like", STRING, (T0_S + i) * 1_000_000_000, string_msg("x"))
    return Path(path)


def write_scan_bag(path, n: int = 3) -> Path:
    """LaserScan messages only (no tf): a bag the tilting-laser path would pick."""
    T = typestore().types
    with BagWriter(path) as bag:
        for i in range(n):
            sec = T0_S + i
            header = T["std_msgs/msg/Header"](seq=i, stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=0),
                                              frame_id="laser")
            msg = T["sensor_msgs/msg/LaserScan"](header=header, angle_min=-1.0, angle_max=1.0, angle_increment=0.5,
                                                time_increment=0.0, scan_time=0.1, range_min=0.1, range_max=5.0,
                                                ranges=np.ones(5, np.float32), intensities=np.zeros(0, np.float32))
            bag.write_msg("/scan", LASERSCAN, sec * 1_000_000_000, msg)
    return Path(path)


def truncate(src, dst, fraction: float) -> Path:
    data = Path(src).read_bytes()
    Path(dst).write_bytes(data[:int(len(data) * fraction)])
    return Path(dst)


def unindex(src, dst) -> Path:
    """The bag as a killed `rosbag record` leaves it: chunks written, index_pos 0, no index."""
    data = bytearray(Path(src).read_bytes())
    hlen = struct.unpack_from("<I", data, 13)[0]
    header = bytes(data[17:17 + hlen])
    pos = 0
    index_pos = None
    while pos < len(header):
        size = struct.unpack_from("<I", header, pos)[0]
        name, _, value = header[pos + 4:pos + 4 + size].partition(b"=")
        if name == b"index_pos":
            index_pos = struct.unpack("<Q", value)[0]
            value_at = 17 + pos + 4 + len(name) + 1
            data[value_at:value_at + 8] = b"\0" * 8
        pos += 4 + size
    assert index_pos, "no index_pos in the bag header"
    Path(dst).write_bytes(bytes(data[:index_pos]))
    return Path(dst)


def copy_bag(src, dst, change) -> Path:
    """src's messages into dst in order, each through change(topic, msg) -> msg, or None to drop it."""
    with BagReader(src) as bag, BagWriter(dst) as out:
        kinds = {t.name: t.msgtype for t in bag.topics}
        for m in bag.messages(list(kinds)):
            msg = change(m.topic, m.deserialize())
            if msg is not None:
                out.write_msg(m.topic, kinds[m.topic], m.time_ns, msg, latching=m.topic == TF_STATIC_TOPIC)
    return Path(dst)


def miscalibrate_mount(src, dst, roll_deg: float) -> np.ndarray:
    """src copied to dst with its /tf_static mount turned by roll_deg about the sensor's x (a mount
    calibrated wrong); returns the 4x4 mount written."""
    from stair_detector.assembler import make_transform
    a = np.radians(roll_deg)
    turn = np.array([[1, 0, 0, 0], [0, np.cos(a), -np.sin(a), 0], [0, np.sin(a), np.cos(a), 0], [0, 0, 0, 1.0]])
    mounts = []

    def turned(topic, msg):
        if topic != TF_STATIC_TOPIC:
            return msg
        t = msg.transforms[0]
        q, tr = t.transform.rotation, t.transform.translation
        mounts.append(make_transform([tr.x, tr.y, tr.z], [q.x, q.y, q.z, q.w]) @ turn)
        return typestore().types[TF_MSGTYPE](
            transforms=[transform_stamped(t.header.stamp, t.header.frame_id, t.child_frame_id, mounts[-1])])

    copy_bag(src, dst, turned)
    (mount,) = mounts
    return mount
