"""The stair detector as a ROS 1 node (rospy). `scripts/stair_detector_node` only calls `main()`.

Topics (names relative to the node's namespace; `~` = private):

- subscribes `input` (sensor_msgs/PointCloud2). Only the newest cloud is kept: a cloud that arrives
  while the previous one waits is dropped (counted), so the node never builds a backlog.
- publishes, for every cloud processed, with the input's header (stamp and frame_id):
  `pod` (PointCloud2, floor points x y z), `stube` (PointCloud2, stair points x y z + int32 `step`,
  1-based), `~staircases` (std_msgs/String, the detection JSON contract plus `stamp`),
  `~first_step` (geometry_msgs/PoseStamped, centre of the first nosing; x = direction of travel
  onto the flight, z = up; only while a staircase is seen), `~markers`
  (visualization_msgs/MarkerArray: outline, nosings, railings, label; one DELETEALL when the
  flight is gone).
- publishes `/diagnostics` (diagnostic_msgs/DiagnosticArray) at 1 Hz, wall clock.

Parameters: the private namespace holds the detector configuration (the keys of
`stair_detector.config.Config`, nested: `~stairs/rise_min_m`...; the launch file loads
cfg/stair_detector.yaml there) plus three node-only keys: `~gravity_frame` (tf frame whose -z is
gravity, e.g. base_footprint; empty: estimate up from the cloud), `~floor_frame` (tf frame whose
origin lies on the floor the robot stands on, z up, e.g. base_footprint: the cloud frame's height
in it is `floor.sensor_height_m` for each cloud; empty: that key as configured) and
`~gravity_timeout_s` (tf wait per cloud and frame, default 0.05). A bad parameter is fatal at
start (exit code 1, key in the message).
"""
from __future__ import annotations

import collections
import re
import statistics
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Tuple

import numpy as np
import rospy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header, String
from visualization_msgs.msg import MarkerArray

from stair_detector.assembler import quat_to_matrix
from stair_detector.config import (MAX_SENSOR_HEIGHT_M, Config, ConfigError, sensor_height_from_translation,
                                   with_sensor_height)
from stair_detector.detect import DetectionError, detect
from stair_detector.errors import StairDetectorError
from stair_detector.geometry import gravity_from_rotation_matrix
from stair_detector.io.config_file import load_config
from stair_detector.io.pointcloud2 import CloudError, decode
from stair_detector.ros import messages

__all__ = ["NodeOptions", "split_params", "read_options", "param_name", "gravity_from_rotation",
           "error_kind", "DetectorNode", "main", "NODE_ONLY_PARAMS", "BUFF_SIZE"]

NODE_NAME = "stair_detector"
NODE_ONLY_PARAMS = ("gravity_frame", "floor_frame", "gravity_timeout_s")
# rospy's receive chunk: a 2-million-point cloud of up to 48 bytes a point (x y z intensity ring
# time and padding) arrives in one read instead of thousands.
BUFF_SIZE = 2_000_000 * 48
DIAGNOSTICS_PERIOD_S = 1.0
TF_WARN_PERIOD_S = 5.0
ERROR_REPEAT_S = 10.0  # an unexpected error is logged again at most this often (with a count)
WINDOW = 50  # processing times / latencies kept for the diagnostics


@dataclass
class NodeOptions:
    gravity_frame: Optional[str] = None
    floor_frame: Optional[str] = None
    gravity_timeout_s: float = 0.05


def param_name(key: str) -> str:
    """'stairs.rise_min_m' -> '~stairs/rise_min_m', the name a user sets."""
    return "~" + key.replace(".", "/")


def split_params(params: Mapping[str, Any]) -> Tuple[dict, dict]:
    """(detector config overrides, node-only parameters) from the node's private parameter dict."""
    params = dict(params or {})
    node = {k: params.pop(k) for k in NODE_ONLY_PARAMS if k in params}
    return params, node


def read_options(node_params: Mapping[str, Any]) -> NodeOptions:
    """NodeOptions from the node-only parameters, or ConfigError naming the parameter."""
    opts = NodeOptions()
    for key, empty_means in (("gravity_frame", "to estimate up from the cloud"),
                             ("floor_frame", "to use floor.sensor_height_m as configured")):
        frame = node_params.get(key)
        if frame is not None:
            if not isinstance(frame, str) or any(c.isspace() for c in frame):
                raise ConfigError(f"~{key}: {frame!r} is not allowed; expected a tf frame name "
                                  f"(or empty {empty_means})")
            setattr(opts, key, frame.strip("/") or None)
    timeout = node_params.get("gravity_timeout_s")
    if timeout is not None:
        if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not (0.0 <= timeout <= 10.0):
            raise ConfigError(f"~gravity_timeout_s: {timeout!r} is not allowed; expected seconds from 0 to 10")
        opts.gravity_timeout_s = float(timeout)
    return opts


def load_node_config(params: Mapping[str, Any]) -> Tuple[Config, NodeOptions]:
    """Config and NodeOptions from the private parameter dict; ConfigError on a bad key or value."""
    overrides, node = split_params(params)
    options = read_options(node)
    return load_config(overrides=overrides), options


def describe_config_error(exc: Exception) -> str:
    """The fatal message: the parameter's ROS name first, then the config's own explanation."""
    text = str(exc)
    key = text.split(":", 1)[0].strip()
    if key.startswith("~"):
        return f"bad parameter {key}: {text.split(':', 1)[1].strip()}"
    if re.fullmatch(r"[A-Za-z_][\w.]*", key):
        return f"bad parameter {param_name(key)} ({text})"
    return f"bad parameters: {text}"


def gravity_from_rotation(quaternion_xyzw) -> np.ndarray:
    """Gravity in the cloud frame, from the rotation (a quaternion) of tf's transform cloud frame ->
    gravity frame (geometry.gravity_from_rotation_matrix)."""
    q = np.asarray(quaternion_xyzw, dtype=float)
    r = quat_to_matrix(q) if np.any(q) else np.eye(3)  # tf's all-zero quaternion: no rotation
    return gravity_from_rotation_matrix(r)


def error_kind(exc: BaseException) -> str:
    """A key for 'the same problem again': the class and the message with its numbers blanked."""
    return f"{type(exc).__name__}: {re.sub(r'[-+]?[0-9]+(?:[.][0-9]+)?(?:e[-+]?[0-9]+)?', '#', str(exc))}"


class BadCloud(StairDetectorError):
    """A cloud the node refuses before detection (empty, all NaN) - internal to the node."""


class _Stats:
    """Counters and recent timings, shared by the callback, the worker and the diagnostics."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.received = 0
        self.processed = 0
        self.dropped = 0
        self.rejected = 0
        self.failed = 0
        self.staircases_seen = 0
        self.last_error = ""
        self.last_error_wall = 0.0
        self.processing_ms = collections.deque(maxlen=WINDOW)
        self.latency_ms = collections.deque(maxlen=WINDOW)
        self.detect_ms = collections.deque(maxlen=WINDOW)
        self.wait_ms = collections.deque(maxlen=WINDOW)  # received -> processing starts
        self.points_in = 0
        self._rate_count = 0
        self._rate_since = time.monotonic()

    def error(self, text: str) -> None:
        with self.lock:
            self.last_error = text
            self.last_error_wall = time.time()

    def take_rate(self) -> float:
        """Input clouds per second since the last call."""
        with self.lock:
            now = time.monotonic()
            rate = self._rate_count / max(now - self._rate_since, 1e-6)
            self._rate_count, self._rate_since = 0, now
            return rate


def _stat(values) -> str:
    return f"{statistics.median(values):.1f}" if values else "-"


class DetectorNode:
    """Subscriber, worker thread and publishers around `detect()`. Create after rospy.init_node."""

    def __init__(self, config: Config, options: NodeOptions) -> None:
        self._init_state(config, options)
        if options.gravity_frame or options.floor_frame:
            import tf2_ros  # only when asked for: the listener subscribes to /tf and /tf_static
            self.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(10.0))
            self._tf_listener = tf2_ros.TransformListener(self.tf_buffer)

        self.pub_pod = rospy.Publisher("pod", PointCloud2, queue_size=1)
        self.pub_stube = rospy.Publisher("stube", PointCloud2, queue_size=1)
        self.pub_staircases = rospy.Publisher("~staircases", String, queue_size=5)
        self.pub_first_step = rospy.Publisher("~first_step", PoseStamped, queue_size=5)
        self.pub_markers = rospy.Publisher("~markers", MarkerArray, queue_size=5)
        self.pub_diagnostics = rospy.Publisher("/diagnostics", DiagnosticArray, queue_size=2)
        self.sub = rospy.Subscriber("input", PointCloud2, self._on_cloud, queue_size=1, buff_size=BUFF_SIZE)
        self.source = self.sub.resolved_name

        self._worker = threading.Thread(target=self._run_worker, name="stair_detector_worker", daemon=True)
        self._diag = threading.Thread(target=self._run_diagnostics, name="stair_detector_diagnostics", daemon=True)
        self._worker.start()
        self._diag.start()
        rospy.on_shutdown(self.shutdown)

    def _init_state(self, config: Config, options: NodeOptions) -> None:
        """Everything but the rospy plumbing (publishers, subscriber, tf, threads)."""
        self.config = config
        self.options = options
        self.stats = _Stats()
        self._cond = threading.Condition()
        self._pending: Optional[Tuple[PointCloud2, float]] = None
        self._stop = threading.Event()
        self._warned_kinds: set = set()
        self._error_log: dict = {}  # kind -> [last monotonic time logged, occurrences since]
        self._marker_keys: messages.MarkerKeys = set()
        self.tf_buffer = None
        self._tf_warned_at: dict = {}  # parameter -> monotonic time of its last missing-tf warning
        self.source = ""

    # ------------------------------------------------------------------ threads

    def _on_cloud(self, msg: PointCloud2) -> None:
        with self._cond:
            if self._pending is not None:
                with self.stats.lock:
                    self.stats.dropped += 1
            self._pending = (msg, time.monotonic())
            with self.stats.lock:
                self.stats.received += 1
                self.stats._rate_count += 1
            self._cond.notify()

    def _run_worker(self) -> None:
        while not self._stop.is_set():
            with self._cond:
                while self._pending is None and not self._stop.is_set():
                    self._cond.wait(0.5)
                if self._stop.is_set():
                    return
                msg, received = self._pending
                self._pending = None
            self.handle(msg, received)

    def _run_diagnostics(self) -> None:
        while not self._stop.wait(DIAGNOSTICS_PERIOD_S):
            try:
                self.pub_diagnostics.publish(self.diagnostics())
            except Exception as exc:  # e.g. publishing during shutdown
                if not self._stop.is_set():
                    rospy.logdebug(f"diagnostics not published: {exc}")

    def shutdown(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()

    # ------------------------------------------------------------------ processing

    def handle(self, msg: PointCloud2, received_monotonic: Optional[float] = None) -> bool:
        """`process`, logging instead of raising: the node must outlive any cloud and any bug."""
        try:
            return self.process(msg, received_monotonic)
        except Exception as exc:
            self._log_unexpected(exc)
            return False

    def process(self, msg: PointCloud2, received_monotonic: Optional[float] = None) -> bool:
        """Detect in one cloud and publish; False when the cloud was refused (logged once per kind)."""
        start = time.monotonic()
        try:
            cloud = decode(msg, fields=())
            if cloud.height * cloud.width == 0:
                raise BadCloud(f"empty cloud (height {cloud.height}, width {cloud.width})")
            if len(cloud) == 0:
                raise BadCloud(f"all {cloud.height * cloud.width} points are NaN or infinite")
            gravity = self.gravity_for(msg.header)
            config = self.config_for(msg.header)
            t_detect = time.monotonic()
            result = detect(cloud.xyz, config, gravity)
            detect_ms = (time.monotonic() - t_detect) * 1000.0
        except (CloudError, DetectionError, BadCloud) as exc:
            self._refuse(msg, exc)
            return False

        self.publish(msg.header, result)
        now = rospy.get_rostime()
        with self.stats.lock:
            self.stats.processed += 1
            self.stats.points_in = int(result.points_in)
            self.stats.staircases_seen += bool(result.staircases)
            self.stats.detect_ms.append(detect_ms)
            if received_monotonic is not None:
                self.stats.wait_ms.append((start - received_monotonic) * 1000.0)
            self.stats.processing_ms.append((time.monotonic() - start) * 1000.0)
            if not now.is_zero() and not msg.header.stamp.is_zero():
                self.stats.latency_ms.append((now - msg.header.stamp).to_sec() * 1000.0)
        return True

    def publish(self, in_header: Header, result) -> None:
        def header() -> Header:  # one per message: rospy's publish() writes the seq of a header
            return Header(stamp=in_header.stamp, frame_id=in_header.frame_id)

        # The JSON first: it is what most consumers (and the latency figure) wait for.
        self.pub_staircases.publish(messages.staircases_msg(result, header(), self.source))
        pose = messages.first_step_pose(result, header())
        if pose is not None:
            self.pub_first_step.publish(pose)
        array, self._marker_keys = messages.marker_update(self._marker_keys, result, header())
        if array is not None:
            self.pub_markers.publish(array)
        # Encoding clouds costs time: skip it while nobody listens.
        if self.pub_pod.get_num_connections():
            self.pub_pod.publish(messages.floor_cloud(result, header()))
        if self.pub_stube.get_num_connections():
            self.pub_stube.publish(messages.stair_cloud(result, header()))

    def gravity_for(self, header: Header) -> Optional[np.ndarray]:
        """Gravity in the cloud frame from tf, or None (estimate) with a throttled warning."""
        tf = self._transform_to(self.options.gravity_frame, "~gravity_frame", header, "estimating up from the cloud")
        if tf is None:
            return None
        q = tf.transform.rotation
        return gravity_from_rotation((q.x, q.y, q.z, q.w))

    def config_for(self, header: Header) -> Config:
        """The configuration with floor.sensor_height_m from tf (`~floor_frame`), or as configured."""
        tf = self._transform_to(self.options.floor_frame, "~floor_frame", header,
                                "floor.sensor_height_m as configured")
        if tf is None:
            return self.config
        height = sensor_height_from_translation(tf.transform.translation.z)
        if height is None:
            rospy.logwarn_throttle(TF_WARN_PERIOD_S, f"the cloud frame lies {tf.transform.translation.z:.3f} m above "
                                                     f"~floor_frame '{self.options.floor_frame}', outside "
                                                     f"(0, {MAX_SENSOR_HEIGHT_M:g}] m; floor.sensor_height_m as configured")
            return self.config
        return with_sensor_height(self.config, height)

    def _transform_to(self, target: Optional[str], param: str, header: Header, fallback: str):
        """tf's transform of the cloud frame into `target` at the cloud's stamp (else the newest),
        or None with a throttled warning naming `param` and what is done instead."""
        if self.tf_buffer is None or not target:
            return None
        import tf2_ros

        source = header.frame_id.lstrip("/")
        timeout = rospy.Duration(self.options.gravity_timeout_s)
        try:
            if not source:
                raise tf2_ros.TransformException("the cloud has an empty frame_id")
            try:
                return self.tf_buffer.lookup_transform(target, source, header.stamp, timeout)
            except tf2_ros.ExtrapolationException:
                # Not (yet) at the cloud's stamp: the newest transform is a fine estimate (gravity and a
                # mount change slowly).
                return self.tf_buffer.lookup_transform(target, source, rospy.Time(0))
        except tf2_ros.TransformException as exc:
            # throttled per parameter: rospy's logwarn_throttle keys on the calling line, which both share
            now = time.monotonic()
            if now - self._tf_warned_at.get(param, -np.inf) >= TF_WARN_PERIOD_S:
                self._tf_warned_at[param] = now
                reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                rospy.logwarn(f"no tf from '{source}' to {param} '{target}' ({reason}); {fallback}")
            return None

    # ------------------------------------------------------------------ errors

    def _refuse(self, msg: PointCloud2, exc: Exception) -> None:
        kind = error_kind(exc)
        text = f"cloud refused ({type(exc).__name__}): {exc}"
        with self.stats.lock:
            self.stats.rejected += 1
        self.stats.error(text)
        if kind not in self._warned_kinds:
            self._warned_kinds.add(kind)
            rospy.logwarn(f"{text} [frame '{msg.header.frame_id}', stamp {msg.header.stamp.to_sec():.3f}]; "
                          f"this kind of problem is logged once, see /diagnostics")

    def _log_unexpected(self, exc: Exception) -> None:
        kind = error_kind(exc)
        text = f"detection failed ({type(exc).__name__}: {exc})"
        with self.stats.lock:
            self.stats.failed += 1
        self.stats.error(text)
        now = time.monotonic()
        last = self._error_log.get(kind)
        if last is None or now - last[0] >= ERROR_REPEAT_S:
            again = f" ({last[1]} more since last logged)" if last and last[1] else ""
            rospy.logerr(f"{text}{again}; the node keeps running")
            rospy.logdebug(traceback.format_exc())
            self._error_log[kind] = [now, 0]
        else:
            last[1] += 1

    # ------------------------------------------------------------------ diagnostics

    def diagnostics(self) -> DiagnosticArray:
        rate = self.stats.take_rate()
        s = self.stats
        with s.lock:
            recent_error = s.last_error and time.time() - s.last_error_wall < 10 * DIAGNOSTICS_PERIOD_S
            values = [
                ("input topic", self.source),
                ("input rate hz", f"{rate:.2f}"),
                ("clouds received", str(s.received)),
                ("clouds processed", str(s.processed)),
                ("clouds dropped", str(s.dropped)),
                ("clouds refused", str(s.rejected)),
                ("detection failures", str(s.failed)),
                ("clouds with a staircase", str(s.staircases_seen)),
                ("points in last cloud", str(s.points_in)),
                ("processing ms median", _stat(s.processing_ms)),
                ("processing ms max", f"{max(s.processing_ms):.1f}" if s.processing_ms else "-"),
                ("detect ms median", _stat(s.detect_ms)),
                ("waiting ms median", _stat(s.wait_ms)),
                ("latency ms median", _stat(s.latency_ms)),
                ("latency ms max", f"{max(s.latency_ms):.1f}" if s.latency_ms else "-"),
                ("gravity", f"tf frame {self.options.gravity_frame}" if self.options.gravity_frame else "estimated"),
                ("last error", s.last_error or "none"),
            ]
        status = DiagnosticStatus(name=f"{rospy.get_name().lstrip('/')}: detector", hardware_id=self.source,
                                  level=DiagnosticStatus.WARN if recent_error else DiagnosticStatus.OK,
                                  message=("last cloud refused or failed: " + s.last_error) if recent_error
                                  else "ok",
                                  values=[KeyValue(key=k, value=v) for k, v in values])
        return DiagnosticArray(header=Header(stamp=rospy.get_rostime()), status=[status])


def main(argv=None) -> int:
    """Run the node until shutdown; 1 when a parameter is bad."""
    rospy.init_node(NODE_NAME, argv=argv)
    try:
        config, options = load_node_config(rospy.get_param("~", {}))
    except ConfigError as exc:
        rospy.logfatal(describe_config_error(exc))
        rospy.signal_shutdown("bad parameter")
        return 1
    node = DetectorNode(config, options)
    rospy.loginfo(f"stair_detector: listening on {node.source} (method {config.method}, gravity "
                  f"{'from tf frame ' + options.gravity_frame if options.gravity_frame else 'estimated'})")
    rospy.spin()
    node.shutdown()
    return 0
