#!/usr/bin/env python3
"""Test helper: the publisher/listener side of the detector node's tests, in its own process.

rospy can initialise one node per process, bound to one master; pytest runs many tests (each with
its own master) in one process. So each test starts this probe against its master and drives it
through JSON lines on stdin; each answer is one stdout line starting with "PROBE " (anything else
on stdout is rospy chatter and is ignored).

Commands ({"cmd": ...}):
  wait_connected {timeout}            -> the node subscribes to the input and we to its outputs
  publish {npz, frame, mode, stamp?}  -> publish a cloud (mode: good, missing_x, empty, nan,
                                         truncated); answers {stamp: [secs, nsecs]}
  wait_for {stamp, topics, timeout}   -> the first message with that stamp on each topic
  wait_diag {key, min, timeout}       -> the node's newest diagnostics once values[key] >= min
  rosout {}                           -> every /rosout message of the node so far
  markers {}                          -> every ~markers message so far (summaries)
  static_tf {parent, child, quaternion_xyzw, translation}
  quit {}
"""
from __future__ import annotations

import json
import os
import sys
import threading
import time

SRC = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "src")
if os.path.isdir(SRC):
    sys.path.insert(0, SRC)

import numpy as np  # noqa: E402
import rospy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, TransformStamped  # noqa: E402
from rosgraph_msgs.msg import Log  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from std_msgs.msg import Header, String  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from stair_detector.io.pointcloud2 import decode, to_rospy  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from probe_server import serve  # noqa: E402



def _stamp(header) -> list:
    return [int(header.stamp.secs), int(header.stamp.nsecs)]


class Probe:
    def __init__(self, node: str, input_topic: str) -> None:
        self.node = node if node.startswith("/") else "/" + node
        self.lock = threading.Condition()
        self.seen = {"pod": [], "stube": [], "staircases": [], "first_step": [], "markers": []}
        self.rosout = []
        self.diag = None
        self.diag_count = 0
        self.pub = rospy.Publisher(input_topic, PointCloud2, queue_size=2)
        self.subs = [
            rospy.Subscriber("/pod", PointCloud2, self._cloud, callback_args="pod", queue_size=20,
                             buff_size=2 ** 26),
            rospy.Subscriber("/stube", PointCloud2, self._cloud, callback_args="stube", queue_size=20,
                             buff_size=2 ** 26),
            rospy.Subscriber(self.node + "/staircases", String, self._staircases, queue_size=50),
            rospy.Subscriber(self.node + "/first_step", PoseStamped, self._pose, queue_size=50),
            rospy.Subscriber(self.node + "/markers", MarkerArray, self._markers, queue_size=50),
            rospy.Subscriber("/diagnostics", DiagnosticArray, self._diagnostics, queue_size=10),
            rospy.Subscriber("/rosout", Log, self._rosout, queue_size=200),
        ]
        self.tf_broadcaster = None

    # ---------------------------------------------------------------- callbacks

    def _add(self, topic: str, item: dict) -> None:
        with self.lock:
            self.seen[topic].append(item)
            self.lock.notify_all()

    def _cloud(self, msg: PointCloud2, topic: str) -> None:
        cloud = decode(msg)
        item = {"stamp": _stamp(msg.header), "frame_id": msg.header.frame_id, "points": len(cloud),
                "fields": [[f.name, f.datatype, f.count] for f in msg.fields], "height": msg.height,
                "width": msg.width}
        if "step" in cloud.extra:
            item["steps"] = sorted({int(v) for v in np.unique(cloud.extra["step"])})
        if len(cloud):
            item["mean_xyz"] = cloud.xyz.mean(axis=0).tolist()
        self._add(topic, item)

    def _staircases(self, msg: String) -> None:
        data = json.loads(msg.data)
        stamp = data.get("stamp") or 0.0
        secs = int(stamp)
        self._add("staircases", {"stamp_s": stamp, "approx_stamp": [secs, int(round((stamp - secs) * 1e9))],
                                 "json": data})

    def _pose(self, msg: PoseStamped) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        self._add("first_step", {"stamp": _stamp(msg.header), "frame_id": msg.header.frame_id,
                                 "position": [p.x, p.y, p.z], "orientation": [q.x, q.y, q.z, q.w]})

    def _markers(self, msg: MarkerArray) -> None:
        markers = [{"stamp": _stamp(m.header), "frame_id": m.header.frame_id, "ns": m.ns, "id": m.id,
                    "type": m.type, "action": m.action, "points": [[p.x, p.y, p.z] for p in m.points],
                    "text": m.text} for m in msg.markers]
        self._add("markers", {"stamp": markers[0]["stamp"] if markers else [0, 0], "markers": markers})

    def _diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.startswith(self.node.lstrip("/") + ":"):
                with self.lock:
                    self.diag = {"level": int(status.level), "message": status.message,
                                 "values": {kv.key: kv.value for kv in status.values}}
                    self.diag_count += 1
                    self.lock.notify_all()

    def _rosout(self, msg: Log) -> None:
        if msg.name == self.node:
            with self.lock:
                self.rosout.append({"level": int(msg.level), "msg": msg.msg})
                self.lock.notify_all()

    # ---------------------------------------------------------------- commands

    def _from_node(self, sub) -> bool:
        return any(getattr(c, "callerid_pub", None) == self.node for c in list(sub.impl.connections))

    def wait_connected(self, timeout: float = 30.0) -> dict:
        """The node subscribes to our input; we receive its outputs and its /rosout (warnings)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            outputs = all(s.get_num_connections() > 0 for s in self.subs[:5]) and self._from_node(self.subs[6])
            if self.pub.get_num_connections() > 0 and outputs:
                return {"ok": True}
            time.sleep(0.05)
        return {"ok": False, "input_subscribers": self.pub.get_num_connections(),
                "output_connections": [s.get_num_connections() for s in self.subs[:5]]}

    def publish(self, npz: str, frame: str, mode: str = "good", stamp=None) -> dict:
        data = np.load(npz)
        points = data["points"]
        extra = {k: data[k] for k in data.files if k != "points"}
        if mode == "nan":
            points = np.full_like(points, np.nan)
        t = rospy.Time.now() if stamp is None else rospy.Time(int(stamp[0]), int(stamp[1]))
        msg = to_rospy(points, extra, Header(stamp=t, frame_id=frame))
        if mode == "missing_x":
            msg.fields = [f for f in msg.fields if f.name != "x"]
        elif mode == "empty":
            msg.height, msg.width, msg.row_step, msg.data = 1, 0, 0, b""
        elif mode == "truncated":
            msg.data = msg.data[: len(msg.data) // 2]  # row_step * height > len(data)
        elif mode not in ("good", "nan"):
            return {"ok": False, "error": f"unknown mode {mode}"}
        self.pub.publish(msg)
        return {"ok": True, "stamp": [t.secs, t.nsecs], "points": int(len(points))}

    def _match(self, topic: str, stamp: list):
        for item in self.seen[topic]:
            if topic == "staircases":
                if abs(item["stamp_s"] - (stamp[0] + stamp[1] * 1e-9)) < 2e-6:
                    return item
            elif item["stamp"] == stamp:
                return item
        return None

    def wait_for(self, stamp: list, topics: list, timeout: float = 30.0) -> dict:
        deadline = time.monotonic() + timeout
        with self.lock:
            while True:
                found = {t: self._match(t, stamp) for t in topics}
                if all(v is not None for v in found.values()) or time.monotonic() >= deadline:
                    return {"ok": all(v is not None for v in found.values()), "found": found,
                            "counts": {t: len(v) for t, v in self.seen.items()}}
                self.lock.wait(0.1)

    def wait_diag(self, key: str, min: float, timeout: float = 10.0) -> dict:  # noqa: A002
        deadline = time.monotonic() + timeout
        with self.lock:
            while True:
                value = None
                if self.diag is not None:
                    try:
                        value = float(self.diag["values"].get(key, "nan"))
                    except ValueError:
                        value = None
                if (value is not None and value >= min) or time.monotonic() >= deadline:
                    return {"ok": value is not None and value >= min, "diag": self.diag}
                self.lock.wait(0.1)

    def static_tf(self, parent: str, child: str, quaternion_xyzw, translation=(0.0, 0.0, 0.0)) -> dict:
        import tf2_ros
        if self.tf_broadcaster is None:
            self.tf_broadcaster = tf2_ros.StaticTransformBroadcaster()
        t = TransformStamped()
        t.header.stamp = rospy.Time.now()
        t.header.frame_id, t.child_frame_id = parent, child
        t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = translation
        (t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z,
         t.transform.rotation.w) = quaternion_xyzw
        self.tf_broadcaster.sendTransform(t)
        return {"ok": True}


def main() -> int:
    import argparse
    parser = argparse.ArgumentParser()
    parser.add_argument("--node", default="/stair_detector")
    parser.add_argument("--input", default="/velodyne_points")
    args = parser.parse_args(rospy.myargv()[1:])
    rospy.init_node("node_probe", anonymous=True, disable_signals=True)
    probe = Probe(args.node, args.input)

    def command(name: str, arguments: dict) -> dict:
        if name in ("rosout", "markers"):
            with probe.lock:
                items = probe.rosout if name == "rosout" else probe.seen["markers"]
                return {"ok": True, name: list(items)}
        return getattr(probe, name)(**arguments)

    serve(command)
    rospy.signal_shutdown("probe done")
    return 0


if __name__ == "__main__":
    sys.exit(main())
