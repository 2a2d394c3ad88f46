#!/usr/bin/env python3
"""The detector node under load, against a real rosmaster started here (loopback only).

1. Latency: a 69,000-point simulated HDL-32E staircase, published one at a time; the time from
   publish() to receiving the matching ~staircases (goal: median <= 80 ms).
2. Overload: 130,000-point clouds (two HDL-32E revolutions) at 20 Hz for --duration s (default
   60): the latency stays bounded (the node drops clouds instead of queueing them), the share of
   clouds answered and dropped, and the node's RSS after the first 10 s and at the end (goal: the
   end within 10 % of the 10 s figure), read from /proc/PID/status.

    .venv/bin/python bench/bench_node.py [--duration 60] [--latency-clouds 30]
"""
from __future__ import annotations

import os
import sys

REPO = os.path.dirname(os.path.dirname(os.path.realpath(__file__)))
if os.path.isdir(os.path.join(REPO, "src")):
    sys.path.insert(0, os.path.join(REPO, "src"))
from stair_detector._bootstrap import ensure_runtime  # noqa: E402

ensure_runtime(("rospy", "numpy", "open3d"))

import argparse  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
import xmlrpc.client  # noqa: E402

import numpy as np  # noqa: E402

LAUNCH = os.path.join(REPO, "launch", "stair_detector.launch")
DEFAULT_CFG = os.path.join(REPO, "cfg", "stair_detector.yaml")
NODE = "/stair_detector"
TOPIC = "/velodyne_points"
LATENCY_POINTS = 69_000
LOAD_POINTS = 130_000
LOAD_HZ = 20.0
GOAL_LATENCY_MS = 80.0
RSS_WINDOW_S = 10.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_master(uri: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if xmlrpc.client.ServerProxy(uri).getSystemState("/bench")[0] == 1:
                return
        except OSError:
            pass
        time.sleep(0.1)
    raise RuntimeError(f"rosmaster at {uri} did not start")


def node_pid(uri: str, timeout_s: float = 60.0) -> int:
    """PID of the node, asked through its own XML-RPC API (roslaunch's child, after any re-exec)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            code, _, node_uri = xmlrpc.client.ServerProxy(uri).lookupNode("/bench", NODE)
            if code == 1:
                code, _, pid = xmlrpc.client.ServerProxy(node_uri).getPid("/bench")
                if code == 1:
                    return int(pid)
        except OSError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"{NODE} did not register with the master")


def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def clouds(seed: int = 1):
    """(69,000-point message parts, 130,000-point message parts) of one simulated staircase."""
    from stair_detector.simulate import random_scene, simulate

    spec = random_scene("ascending", seed, "hdl32e")
    a = simulate(spec, "hdl32e", seed)
    b = simulate(spec, "hdl32e", seed + 1000)  # a second revolution: same scene, new noise
    rng = np.random.default_rng(seed)

    def pick(points, fields, n):
        idx = np.sort(rng.choice(len(points), size=n, replace=False))
        return points[idx], {k: v[idx] for k, v in fields.items()}

    small = pick(a.points, a.fields, min(LATENCY_POINTS, len(a.points)))
    both = np.concatenate([a.points, b.points])
    both_fields = {k: np.concatenate([a.fields[k], b.fields[k]]) for k in a.fields}
    large = pick(both, both_fields, min(LOAD_POINTS, len(both)))
    return small, large


def percentile(values, q):
    return float(np.percentile(values, q)) if values else float("nan")


class Listener:
    """Publishes clouds, matches ~staircases answers to them by stamp, keeps the node's diagnostics."""

    def __init__(self):
        import rospy
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import String

        self.rospy = rospy
        self.lock = threading.Condition()
        self.sent = {}  # (secs, nsecs) -> monotonic publish time
        self.answers = []  # (publish monotonic, latency ms)
        self.diag = {}
        self.pub = rospy.Publisher(TOPIC, PointCloud2, queue_size=1)
        self.sub = rospy.Subscriber(NODE + "/staircases", String, self._answer, queue_size=100)
        self.sub_diag = rospy.Subscriber("/diagnostics", DiagnosticArray, self._diagnostics, queue_size=5)

    def _answer(self, msg) -> None:
        now = time.monotonic()
        stamp = json.loads(msg.data)["stamp"]
        secs = int(stamp)
        key = (secs, int(round((stamp - secs) * 1e9)))
        with self.lock:
            for k in (key, (key[0], key[1] - 1), (key[0], key[1] + 1)):  # float rounding of nsecs
                if k in self.sent:
                    t = self.sent.pop(k)
                    self.answers.append((t, (now - t) * 1000.0))
                    break
            self.lock.notify_all()

    def _diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name.startswith(NODE.lstrip("/") + ":"):
                with self.lock:
                    self.diag = {kv.key: kv.value for kv in status.values}

    def wait_connected(self, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.pub.get_num_connections() and self.sub.get_num_connections():
                return
            time.sleep(0.05)
        raise RuntimeError("the node did not connect")

    def publish(self, msg) -> None:
        rospy = self.rospy
        msg.header.stamp = rospy.Time.now()
        with self.lock:
            self.sent[(msg.header.stamp.secs, msg.header.stamp.nsecs)] = time.monotonic()
        self.pub.publish(msg)

    def wait_answers(self, n: int, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self.lock:
            while len(self.answers) < n and time.monotonic() < deadline:
                self.lock.wait(0.05)
            return len(self.answers) >= n


def bench_latency(listener: Listener, msg, n: int) -> list:
    for _ in range(3):  # warm-up: first calls load open3d's kernels
        listener.publish(msg)
        listener.wait_answers(len(listener.answers) + 1, 60.0)
    with listener.lock:
        listener.answers.clear()
        listener.sent.clear()
    for i in range(n):
        listener.publish(msg)
        if not listener.wait_answers(i + 1, 30.0):
            break
        time.sleep(0.05)  # let the node idle: this is latency, not throughput
    return [ms for _, ms in listener.answers]


def bench_load(listener: Listener, msg, duration_s: float, pid: int) -> dict:
    with listener.lock:
        listener.answers.clear()
        listener.sent.clear()
    diag_before = dict(listener.diag)
    start = time.monotonic()
    period = 1.0 / LOAD_HZ
    published = 0
    rss_10 = None
    next_t = start
    while True:
        now = time.monotonic()
        if now - start >= duration_s:
            break
        if rss_10 is None and now - start >= RSS_WINDOW_S:
            rss_10 = rss_mib(pid)
        listener.publish(msg)
        published += 1
        next_t += period
        time.sleep(max(0.0, next_t - time.monotonic()))
    listener.wait_answers(len(listener.answers) + 1, 5.0)  # the cloud in flight
    time.sleep(1.5)  # one more diagnostics message
    rss_end = rss_mib(pid)
    with listener.lock:
        answers = list(listener.answers)
        diag = dict(listener.diag)
    return {"published": published, "answers": answers, "start": start, "rss_10": rss_10, "rss_end": rss_end,
            "diag_before": diag_before, "diag": diag, "duration_s": duration_s}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="overload phase length, s (default 60)")
    parser.add_argument("--latency-clouds", type=int, default=30, help="clouds for the latency figure")
    args = parser.parse_args(argv)
    for tool in ("rosmaster", "roslaunch"):
        if shutil.which(tool) is None:
            print(f"bench_node: {tool} not found: run `make setup`", file=sys.stderr)
            return 1

    from stair_detector.config import Config
    from stair_detector.io.config_file import dump_config
    from stair_detector.io.pointcloud2 import to_rospy

    tmp = tempfile.mkdtemp(prefix="bench_node_")
    port = free_port()
    uri = f"http://127.0.0.1:{port}/"
    os.environ.update(ROS_MASTER_URI=uri, ROS_HOME=os.path.join(tmp, "ros_home"), ROS_IP="127.0.0.1",
                      ROS_LOG_DIR=os.path.join(tmp, "ros_log"),
                      ROS_PACKAGE_PATH=f"{REPO}:{os.environ.get('ROS_PACKAGE_PATH', '')}".rstrip(":"))
    launch_args = []
    if not os.path.isfile(DEFAULT_CFG):
        cfg = os.path.join(tmp, "defaults.yaml")
        with open(cfg, "w") as fh:
            fh.write(dump_config(Config()))
        launch_args.append(f"config:={cfg}")
    procs = []
    log = open(os.path.join(tmp, "roslaunch.log"), "w")
    try:
        procs.append(subprocess.Popen(["rosmaster", "--core", "-p", str(port)], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, start_new_session=True))
        wait_master(uri)
        procs.append(subprocess.Popen(["roslaunch", LAUNCH, *launch_args, "output:=log"], stdout=log,
                                      stderr=subprocess.STDOUT, start_new_session=True))
        import rospy
        rospy.init_node("bench_node", anonymous=True, disable_signals=True)
        print("simulating clouds ...", flush=True)
        (small_pts, small_fields), (large_pts, large_fields) = clouds()
        from std_msgs.msg import Header
        small = to_rospy(small_pts, small_fields, Header(frame_id="velodyne"))
        large = to_rospy(large_pts, large_fields, Header(frame_id="velodyne"))
        listener = Listener()
        pid = node_pid(uri)
        listener.wait_connected()

        lat = bench_latency(listener, small, args.latency_clouds)
        med = statistics.median(lat) if lat else float("nan")
        time.sleep(1.2)  # the diagnostics after these clouds
        with listener.lock:
            diag = dict(listener.diag)
        print(f"latency, {len(small_pts):,}-point cloud, publish -> ~staircases, {len(lat)} clouds: "
              f"median {med:.1f} ms, p90 {percentile(lat, 90):.1f} ms, max {max(lat, default=float('nan')):.1f} ms "
              f"(goal: median <= {GOAL_LATENCY_MS:.0f} ms: {'met' if med <= GOAL_LATENCY_MS else 'MISSED'})")
        try:
            detect_ms = float(diag.get("detect ms median", "nan"))
        except ValueError:
            detect_ms = float("nan")
        print(f"  of which detect() {detect_ms:.1f} ms (node diagnostics, median of the last clouds); "
              f"node and transport {med - detect_ms:.1f} ms")

        print(f"overload: {len(large_pts):,}-point clouds at {LOAD_HZ:.0f} Hz for {args.duration:.0f} s ...",
              flush=True)
        load = bench_load(listener, large, args.duration, pid)
        answers = load["answers"]
        lat_all = [ms for _, ms in answers]
        first = [ms for t, ms in answers if t - load["start"] < RSS_WINDOW_S]
        last = [ms for t, ms in answers if t - load["start"] >= load["duration_s"] - RSS_WINDOW_S]
        dropped = int(load["diag"].get("clouds dropped", "0")) - int(load["diag_before"].get("clouds dropped", "0"))
        print(f"  published {load['published']}, answered {len(answers)} "
              f"({len(answers) / load['duration_s']:.1f} Hz), dropped by the node {dropped} "
              f"({100.0 * dropped / max(load['published'], 1):.0f} %)")
        print(f"  latency: median {statistics.median(lat_all) if lat_all else float('nan'):.1f} ms, "
              f"p90 {percentile(lat_all, 90):.1f} ms, max {max(lat_all, default=float('nan')):.1f} ms; "
              f"median first {RSS_WINDOW_S:.0f} s {statistics.median(first) if first else float('nan'):.1f} ms, "
              f"last {RSS_WINDOW_S:.0f} s {statistics.median(last) if last else float('nan'):.1f} ms")
        bounded = bool(first and last and statistics.median(last) <= 2.0 * statistics.median(first) + 50.0)
        print(f"  latency bounded (last 10 s median <= 2 x first 10 s + 50 ms): {'yes' if bounded else 'NO'}")
        print(f"  node diagnostics: processing median {load['diag'].get('processing ms median', '-')} ms, "
              f"detect median {load['diag'].get('detect ms median', '-')} ms, "
              f"waiting median {load['diag'].get('waiting ms median', '-')} ms")
        if load["rss_10"]:
            growth = 100.0 * (load["rss_end"] - load["rss_10"]) / load["rss_10"]
            print(f"  node RSS: {load['rss_10']:.0f} MiB after {RSS_WINDOW_S:.0f} s, {load['rss_end']:.0f} MiB at the "
                  f"end ({growth:+.1f} %; goal within 10 %: {'met' if abs(growth) <= 10 else 'MISSED'})")
        else:
            print(f"  node RSS: {load['rss_end']:.0f} MiB at the end (run longer than {RSS_WINDOW_S:.0f} s to compare)")
        return 0
    except (RuntimeError, OSError) as exc:
        print(f"bench_node: {exc}; roslaunch log: {log.name}", file=sys.stderr)
        return 1
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
                try:
                    p.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait()
        log.close()


if __name__ == "__main__":
    sys.exit(main())
