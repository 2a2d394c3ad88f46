#!/usr/bin/env python3
"""Test helper: the ROS side of the assembler node's tests, in its own process.

rospy binds a process to one node and one master while every pytest test gets its own master, so
each test starts this probe and drives it with JSON lines on stdin; each answer is one stdout line
starting with "PROBE " (other stdout lines are rospy chatter).

Commands ({"cmd": ...}):
  wait_connected {timeout}                  -> the assembler subscribes `scan`, we subscribe its cloud
  play {bag, rate}                          -> publish a bag's /scan, /tf, /tf_static with their
                                               stamps, paced by bag time / rate
  scan {stamp, beams, value?, angle_max?}   -> one LaserScan (frame laser, URG geometry, ranges value)
  tf {stamp, tilt_deg}                      -> base_link -> laser at that stamp
  clouds {count, timeout, save}             -> wait for `count` clouds; each saved as npz in `save`
  staircases {count, timeout}               -> wait for ~staircases JSON messages of the detector
  assemble {begin, end, save}               -> call assemble_scans2, save the cloud
  rosout {node}                             -> every /rosout message of that node so far
  quit {}
"""
from __future__ import annotations

import inspect
import json
import math
import os
import sys
import threading
import time

SRC = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "src")
if os.path.isdir(SRC):
    sys.path.insert(0, SRC)

import numpy as np  # noqa: E402
import rospy  # noqa: E402
from geometry_msgs.msg import TransformStamped  # noqa: E402
from rosgraph_msgs.msg import Log  # noqa: E402
from sensor_msgs.msg import LaserScan, PointCloud2  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

from stair_detector.assembler import matrix_to_quat  # noqa: E402
from stair_detector.io.pointcloud2 import decode  # noqa: E402
from stair_detector.ros.assembler_node import assemble_scans2_class  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from probe_server import serve  # noqa: E402

BEAMS = 683
ANGLE_MIN = -math.radians(120.0)
ANGLE_INC = math.radians(240.0 / (BEAMS - 1))



def _time(t: float) -> rospy.Time:
    sec = int(math.floor(t))
    return rospy.Time(sec, int(round((t - sec) * 1e9)) % 1_000_000_000)


class Probe:
    def __init__(self, cloud_topic: str, scan_topic: str, detector: str) -> None:
        self.cond = threading.Condition()
        self.clouds, self.staircases, self.rosout = [], [], []
        self.scan_pub = rospy.Publisher(scan_topic, LaserScan, queue_size=1000)
        self.tf_pub = rospy.Publisher("/tf", TFMessage, queue_size=1000)
        self.tf_static_pub = rospy.Publisher("/tf_static", TFMessage, queue_size=10, latch=True)
        self.subs = [
            rospy.Subscriber(cloud_topic, PointCloud2, self._cloud, queue_size=20, buff_size=2 ** 26),
            rospy.Subscriber(detector + "/staircases", String, self._staircases, queue_size=20),
            rospy.Subscriber("/rosout", Log, self._rosout, queue_size=500),
        ]
        self._service = None

    def _cloud(self, msg: PointCloud2) -> None:
        with self.cond:
            self.clouds.append(msg)
            self.cond.notify_all()

    def _staircases(self, msg: String) -> None:
        with self.cond:
            self.staircases.append(json.loads(msg.data))
            self.cond.notify_all()

    def _rosout(self, msg: Log) -> None:
        with self.cond:
            self.rosout.append({"name": msg.name, "level": int(msg.level), "msg": msg.msg})

    # ---------------------------------------------------------------- commands
    def wait_connected(self, timeout: float = 30.0) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.scan_pub.get_num_connections() > 0 and self.subs[0].get_num_connections() > 0:
                return {"ok": True}
            time.sleep(0.05)
        return {"ok": False, "scan_subscribers": self.scan_pub.get_num_connections(),
                "cloud_publishers": self.subs[0].get_num_connections()}

    def play(self, bag: str, rate: float = 1.0) -> dict:
        from stair_detector.io.bags import BagReader

        counts = {"/scan": 0, "/tf": 0, "/tf_static": 0}
        start_wall, start_bag = None, None
        with BagReader(bag) as reader:
            topics = [t.name for t in reader.topics if t.name in counts]
            for m in reader.messages(topics):
                if start_wall is None:
                    start_wall, start_bag = time.monotonic(), m.time_ns
                delay = (m.time_ns - start_bag) * 1e-9 / rate - (time.monotonic() - start_wall)
                if delay > 0:
                    time.sleep(delay)
                msg = m.deserialize()
                if m.topic == "/scan":
                    self.scan_pub.publish(self._laserscan(msg))
                else:
                    out = TFMessage(transforms=[self._transform(ts) for ts in msg.transforms])
                    (self.tf_static_pub if m.topic == "/tf_static" else self.tf_pub).publish(out)
                counts[m.topic] += 1
        return {"ok": True, "counts": counts}

    @staticmethod
    def _stamp(s) -> rospy.Time:
        return rospy.Time(int(s.sec), int(s.nanosec))

    def _laserscan(self, m) -> LaserScan:
        out = LaserScan(angle_min=m.angle_min, angle_max=m.angle_max, angle_increment=m.angle_increment,
                        time_increment=m.time_increment, scan_time=m.scan_time, range_min=m.range_min,
                        range_max=m.range_max, ranges=np.asarray(m.ranges, dtype=np.float32).tolist())
        out.header.stamp, out.header.frame_id = self._stamp(m.header.stamp), m.header.frame_id
        return out

    def _transform(self, m) -> TransformStamped:
        ts = TransformStamped()
        ts.header.stamp, ts.header.frame_id, ts.child_frame_id = self._stamp(m.header.stamp), m.header.frame_id, \
            m.child_frame_id
        t, q = m.transform.translation, m.transform.rotation
        ts.transform.translation.x, ts.transform.translation.y, ts.transform.translation.z = t.x, t.y, t.z
        ts.transform.rotation.x, ts.transform.rotation.y, ts.transform.rotation.z, ts.transform.rotation.w = \
            q.x, q.y, q.z, q.w
        return ts

    def scan(self, stamp: float, beams: int = BEAMS, value=2.0, angle_max=None) -> dict:
        ranges = [float("inf") if value == "inf" else float("nan") if value == "nan" else float(value)] * beams
        msg = LaserScan(angle_min=ANGLE_MIN, angle_increment=ANGLE_INC,
                        angle_max=ANGLE_MIN + (BEAMS - 1) * ANGLE_INC if angle_max is None else angle_max,
                        time_increment=0.0, scan_time=0.1, range_min=0.02, range_max=5.6, ranges=ranges)
        msg.header.stamp, msg.header.frame_id = _time(stamp), "laser"
        self.scan_pub.publish(msg)
        return {"ok": True}

    def tf(self, stamp: float, tilt_deg: float) -> dict:
        a = math.radians(tilt_deg)
        rot = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
        ts = TransformStamped()
        ts.header.stamp, ts.header.frame_id, ts.child_frame_id = _time(stamp), "base_link", "laser"
        ts.transform.translation.z = 0.1
        q = matrix_to_quat(rot)
        ts.transform.rotation.x, ts.transform.rotation.y, ts.transform.rotation.z, ts.transform.rotation.w = \
            (float(v) for v in q)
        self.tf_pub.publish(TFMessage(transforms=[ts]))
        return {"ok": True}

    @staticmethod
    def _save(msg: PointCloud2, path: str) -> dict:
        xyz = decode(msg).xyz
        np.save(path, xyz)
        return {"stamp": [msg.header.stamp.secs, msg.header.stamp.nsecs], "frame_id": msg.header.frame_id,
                "points": int(len(xyz)), "path": path, "fields": [f.name for f in msg.fields]}

    def clouds_cmd(self, count: int, timeout: float, save: str) -> dict:
        deadline = time.monotonic() + timeout
        with self.cond:
            while len(self.clouds) < count and time.monotonic() < deadline:
                self.cond.wait(0.1)
            got = list(self.clouds)
        return {"ok": len(got) >= count,
                "clouds": [self._save(m, os.path.join(save, f"cloud_{i}.npy")) for i, m in enumerate(got)]}

    def staircases_cmd(self, count: int, timeout: float) -> dict:
        deadline = time.monotonic() + timeout
        with self.cond:
            while len(self.staircases) < count and time.monotonic() < deadline:
                self.cond.wait(0.1)
            return {"ok": len(self.staircases) >= count, "results": list(self.staircases)}

    def assemble(self, begin: float, end: float, save: str, service: str = "/assemble_scans2") -> dict:
        srv = assemble_scans2_class()
        rospy.wait_for_service(service, timeout=10.0)
        proxy = rospy.ServiceProxy(service, srv)
        resp = proxy(begin=_time(begin), end=_time(end))
        return {"ok": True, "md5": srv._md5sum, **self._save(resp.cloud, save)}

    def rosout_cmd(self, node: str) -> dict:
        with self.cond:
            return {"ok": True, "rosout": [r for r in self.rosout if r["name"] == node]}


def main() -> int:
    import argparse
    parser = argparse.ArgumentParser()
    parser.add_argument("--cloud", default="/input")
    parser.add_argument("--scan", default="/scan")
    parser.add_argument("--detector", default="/stair_detector")
    args = parser.parse_args(rospy.myargv()[1:])
    rospy.init_node("assembler_probe", anonymous=True, disable_signals=True)
    probe = Probe(args.cloud, args.scan, args.detector)
    names = {"clouds": "clouds_cmd", "staircases": "staircases_cmd", "rosout": "rosout_cmd"}

    def command(name: str, arguments: dict) -> dict:
        fn = getattr(probe, names.get(name, name))
        if "timeout" not in inspect.signature(fn).parameters:
            arguments.pop("timeout", None)  # the client's answer timeout only
        return fn(**arguments)

    serve(command)
    rospy.signal_shutdown("probe done")
    return 0


if __name__ == "__main__":
    sys.exit(main())
