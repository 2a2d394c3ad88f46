"""Tilting-laser scan assembler as a ROS 1 node (rospy), after laser_assembler's laser_scan_assembler.

`scripts/tilt_scan_assembler_node` only calls `main()`. Names are relative to the node's
namespace (`~` = private):

- subscribes `scan` (sensor_msgs/LaserScan) and tf (tf2_ros listener, `/tf` and `/tf_static`);
- publishes `input` (sensor_msgs/PointCloud2, x y z float32, frame `~fixed_frame`, stamp of the
  sweep's last scan): one cloud per complete sweep - the tilt reversed, or `~max_scans` scans
  were taken - so that stair_detector_node, which subscribes `input`, gets whole sweeps;
- serves `assemble_scans2` (laser_assembler/AssembleScans2: request `time begin`, `time end`;
  response `sensor_msgs/PointCloud2 cloud`): the buffered scans with begin <= stamp <= end.
  laser_assembler is not in Debian: the service class is generated at run time with genpy from
  the same definition, so its md5sum (3070b06ce843fd597804874f2df366a3) is laser_assembler's and
  its real clients work; the installed laser_assembler.srv is used when it exists.

Parameters (laser_assembler's names and meanings):

- `~fixed_frame` (string, required): the frame the scans are put in; missing -> fatal, exit 1.
- `~max_scans` (int, default 400): scans in the rolling buffer the service answers from; also
  the most scans of one published sweep.
- `~tf_cache_time_secs` (double, default 10.0): tf cache length; also how long a scan whose
  transform is not there yet is held before it is dropped (throttled warning).
- `~buffer_secs` (double, default 0 = no limit): also drop buffered scans older than this
  (laser_assembler limits its buffer by max_scans only, as the default does).
- `~cut_on_reversal` (bool, default true): publish a sweep where the tilt reverses.
- `~min_tilt_step_rad` (double, default 1e-4): smaller rotations between scans are a dwell.

Bad input: a scan whose transform is not there yet is held (later scans wait behind it, so the
order stays) for `~tf_cache_time_secs`, then dropped with a throttled warning; one older than
every transform in the tf buffer is dropped at once. A scan whose ranges do not match its angles
is rejected with the reason (throttled warning); a scan of only NaN/inf ranges contributes no
point; a stamp older than the previous scan's (a bag played in a loop) resets the sweep, the
buffer and the tf buffer (static transforms stay) with a warning.
"""
from __future__ import annotations

import collections
import threading
import time
import types
import numpy as np
import rospy
import tf2_ros
from sensor_msgs.msg import LaserScan, PointCloud2
from std_msgs.msg import Header

from stair_detector.assembler import AssemblerError, Sweep, SweepAssembler, make_transform
from stair_detector.io.pointcloud2 import to_rospy

__all__ = ["assemble_scans2_class", "transform_matrix", "AssemblerNode", "main", "ASSEMBLE_SCANS2_MD5",
           "ASSEMBLE_SCANS2_SRV"]

NODE_NAME = "tilt_scan_assembler"
WARN_PERIOD_S = 5.0
DRAIN_PERIOD_S = 0.05  # held scans are retried this often (wall clock) even when no scan arrives
BUFF_SIZE = 2 ** 22

# laser_assembler/srv/AssembleScans2.srv, as laser_assembler ships it (comments do not enter the md5)
ASSEMBLE_SCANS2_SRV = """# The time interval on which we want to aggregate scans
time begin
# The end of the interval on which we want to assemble scans or clouds
time end
---
# The point cloud holding the assembled clouds
sensor_msgs/PointCloud2 cloud
"""
ASSEMBLE_SCANS2_MD5 = "3070b06ce843fd597804874f2df366a3"

_SRV_CLASS = None


def assemble_scans2_class():
    """laser_assembler's AssembleScans2 service class: the installed one, else generated with genpy."""
    global _SRV_CLASS
    if _SRV_CLASS is not None:
        return _SRV_CLASS
    try:
        from laser_assembler.srv import AssembleScans2  # type: ignore
        _SRV_CLASS = AssembleScans2
        return _SRV_CLASS
    except ImportError:
        pass
    import genmsg.msg_loader as loader
    import genpy.generator

    context = loader.MsgContext.create_default()
    # PointCloud2's dependencies come from the installed message's full text: no .msg files needed
    parts = PointCloud2._full_text.split("\n" + "=" * 80 + "\n")
    name = "sensor_msgs/PointCloud2"
    context.register(name, loader.load_msg_from_string(context, parts[0], name))
    for part in parts[1:]:
        first, _, body = part.partition("\n")
        name = first[len("MSG: "):].strip()
        context.register(name, loader.load_msg_from_string(context, body, name))
    spec = loader.load_srv_from_string(context, ASSEMBLE_SCANS2_SRV, "laser_assembler/AssembleScans2")
    source = "\n".join(genpy.generator.srv_generator(context, spec, {}))
    module = types.ModuleType("laser_assembler_srv_generated")
    exec(compile(source, "<laser_assembler/AssembleScans2>", "exec"), module.__dict__)  # noqa: S102 - genpy's own code
    _SRV_CLASS = module.AssembleScans2
    return _SRV_CLASS


def transform_matrix(ts) -> np.ndarray:
    """geometry_msgs/TransformStamped -> 4x4 (target <- source)."""
    t, q = ts.transform.translation, ts.transform.rotation
    return make_transform((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))


class AssemblerNode:
    def __init__(self, fixed_frame: str, max_scans: int = 400, tf_cache_time_s: float = 10.0,
                 cut_on_reversal: bool = True, min_tilt_step_rad: float = 1e-4, buffer_s: float = 0.0):
        self.fixed_frame = fixed_frame.lstrip("/")
        self.cache_s = float(tf_cache_time_s)
        self.assembler = SweepAssembler(max_scans=max_scans, buffer_s=buffer_s if buffer_s > 0 else float("inf"),
                                        cut_on_reversal=cut_on_reversal, min_step_rad=min_tilt_step_rad)
        self.lock = threading.RLock()
        self.pending: collections.deque = collections.deque()  # (LaserScan, wall time received)
        self.stamps: dict = {}  # float stamp -> exact rospy.Time of the scans in the buffer
        self.newest_s = -float("inf")
        self.counts = {"scans": 0, "assembled": 0, "no_transform": 0, "rejected": 0, "sweeps": 0, "resets": 0}
        self.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(self.cache_s))
        self.tf_listener = tf2_ros.TransformListener(self.tf_buffer)
        self.pub = rospy.Publisher("input", PointCloud2, queue_size=4)
        self.srv = rospy.Service("assemble_scans2", assemble_scans2_class(), self._on_assemble)
        self.sub = rospy.Subscriber("scan", LaserScan, self._on_scan, queue_size=1000, buff_size=BUFF_SIZE)
        self._drainer = threading.Thread(target=self._drain_loop, name="held_scans", daemon=True)
        self._drainer.start()

    # -- scans in ------------------------------------------------------------------------------
    def _on_scan(self, msg: LaserScan) -> None:
        stamp_s = msg.header.stamp.to_sec()
        with self.lock:
            self.counts["scans"] += 1
            if stamp_s < self.newest_s:
                rospy.logwarn(f"scan stamp {stamp_s:.3f} s is older than the previous one ({self.newest_s:.3f} s): "
                              "time jumped backwards (a bag played in a loop?); sweep and scan buffer reset")
                self.assembler.reset()
                self.pending.clear()
                self.stamps.clear()
                # tf2 ignores transforms older than its newest ones: without this, the loop's tf
                # would be refused until the stamps catch up (static transforms survive clear())
                self.tf_buffer.clear()
                self.counts["resets"] += 1
            self.newest_s = stamp_s
            self.pending.append((msg, time.monotonic()))
            self._drain()

    def _drain_loop(self) -> None:
        while not rospy.is_shutdown():
            time.sleep(DRAIN_PERIOD_S)
            with self.lock:
                if self.pending:
                    self._drain()

    def _drain(self) -> None:
        """Process held scans in order; the first one still without a transform holds the rest."""
        while self.pending:
            msg, received = self.pending[0]
            frame = msg.header.frame_id.lstrip("/")
            try:
                ts = self.tf_buffer.lookup_transform(self.fixed_frame, frame, msg.header.stamp)
            except (tf2_ros.LookupException, tf2_ros.ConnectivityException, tf2_ros.ExtrapolationException,
                    tf2_ros.InvalidArgumentException) as exc:
                stamp_s = msg.header.stamp.to_sec()
                # older than every transform in the buffer: it will never come (e.g. the first scans
                # after start-up); otherwise it may still arrive, so the scan is held
                too_old = "into the past" in str(exc)
                if too_old or self.newest_s - stamp_s > self.cache_s or time.monotonic() - received > self.cache_s:
                    self.pending.popleft()
                    self.counts["no_transform"] += 1
                    why = "older than the tf buffer" if too_old else f"not there within {self.cache_s:g} s"
                    rospy.logwarn_throttle(WARN_PERIOD_S, f"dropped scan at {stamp_s:.3f} s: no transform "
                                                          f"'{frame}' -> '{self.fixed_frame}' ({why}: "
                                                          f"{str(exc).splitlines()[0][:200]}); "
                                                          f"{self.counts['no_transform']} dropped so far")
                    continue
                return
            self.pending.popleft()
            self._add(msg, transform_matrix(ts))

    def _add(self, msg: LaserScan, transform: np.ndarray) -> None:
        stamp_s = msg.header.stamp.to_sec()
        try:
            res = self.assembler.add_scan(stamp_s, np.asarray(msg.ranges, dtype=np.float32), msg.angle_min,
                                          msg.angle_increment, msg.range_min, msg.range_max, transform,
                                          angle_max=msg.angle_max)
        except AssemblerError as exc:
            self.counts["rejected"] += 1
            rospy.logwarn_throttle(WARN_PERIOD_S, f"{exc} ({self.counts['rejected']} rejected so far)")
            return
        self.counts["assembled"] += 1
        self.stamps[stamp_s] = msg.header.stamp
        if len(self.stamps) > 2 * self.assembler.max_buffer_scans + 16:  # keep those of buffered scans only
            oldest = min(self.assembler.oldest_buffered_s, self.assembler.sweep_start_s)
            for s in [s for s in self.stamps if s < oldest]:
                del self.stamps[s]
        for sweep in res.sweeps:
            self._publish(sweep)

    def _stamp(self, stamp_s: float) -> rospy.Time:
        return self.stamps.get(stamp_s) or rospy.Time.from_sec(stamp_s)

    def _cloud(self, points: np.ndarray, stamp_s: float) -> PointCloud2:
        header = Header(stamp=self._stamp(stamp_s), frame_id=self.fixed_frame)
        return to_rospy(np.asarray(points, dtype=np.float32), None, header)

    def _publish(self, sweep: Sweep) -> None:
        self.counts["sweeps"] += 1
        if self.counts["sweeps"] == 1:
            rospy.loginfo(f"first sweep: {sweep.scans} scans, {len(sweep.points)} points in '{self.fixed_frame}' "
                          f"({sweep.reason})")
        else:
            rospy.logdebug(f"sweep {self.counts['sweeps']}: {sweep.scans} scans, {len(sweep.points)} points "
                           f"({sweep.reason})")
        self.pub.publish(self._cloud(sweep.points, sweep.stamp_s))

    # -- service -------------------------------------------------------------------------------
    def _on_assemble(self, req):
        begin, end = req.begin.to_sec(), req.end.to_sec()
        with self.lock:
            window = self.assembler.assemble(begin, end)
            cloud = self._cloud(window.points, window.stamp_s)
        rospy.logdebug(f"assemble_scans2 [{begin:.3f}, {end:.3f}]: {window.scans} scans, {len(window.points)} points")
        return assemble_scans2_class()._response_class(cloud=cloud)


def _param(name: str, default, kind, check, allowed: str):
    value = rospy.get_param(name, default)
    try:
        if kind is bool:
            if not isinstance(value, bool):
                raise ValueError
            out = value
        else:
            if isinstance(value, bool):
                raise ValueError
            out = kind(value)
        if not check(out):
            raise ValueError
    except (TypeError, ValueError):
        raise ValueError(f"parameter {rospy.resolve_name(name)}: {value!r} is not allowed; {allowed}") from None
    return out


def main(argv=None) -> int:
    rospy.init_node(NODE_NAME, argv=argv)
    fixed_frame = rospy.get_param("~fixed_frame", None)
    if not isinstance(fixed_frame, str) or not fixed_frame.strip("/ "):
        rospy.logfatal(f"parameter {rospy.resolve_name('~fixed_frame')} is required (the frame to assemble the "
                       "scans in, e.g. base_link or odom), as for laser_assembler")
        time.sleep(0.5)  # let /rosout carry the message before the process ends
        return 1
    try:
        max_scans = _param("~max_scans", 400, int, lambda v: v >= 1, "expected an integer >= 1")
        cache = _param("~tf_cache_time_secs", 10.0, float, lambda v: 0.0 < v < 1e6, "expected seconds > 0")
        cut = _param("~cut_on_reversal", True, bool, lambda v: True, "expected true or false")
        step = _param("~min_tilt_step_rad", 1e-4, float, lambda v: 0.0 <= v < 1.0, "expected 0 to 1 rad")
        buffer_s = _param("~buffer_secs", 0.0, float, lambda v: 0.0 <= v < 1e9, "expected seconds >= 0 (0: no limit)")
    except ValueError as exc:
        rospy.logfatal(str(exc))
        time.sleep(0.5)
        return 1
    AssemblerNode(fixed_frame.strip(), max_scans=max_scans, tf_cache_time_s=cache, cut_on_reversal=cut,
                  min_tilt_step_rad=step, buffer_s=buffer_s)
    rospy.loginfo(f"assembling '{rospy.resolve_name('scan')}' in '{fixed_frame}' -> '{rospy.resolve_name('input')}' "
                  f"(max_scans {max_scans}, tf cache {cache:g} s); service '{rospy.resolve_name('assemble_scans2')}'")
    rospy.spin()
    return 0
