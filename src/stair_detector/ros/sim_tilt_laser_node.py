"""A simulated tilting Hokuyo URG-04LX, live: LaserScan on `scan` and tf `base_link` -> `laser`.

`scripts/sim_tilt_laser_node` only calls `main()`. The scene is the simulator's
`random_scene(~kind, ~seed, "urg04lx")`; the laser nods from -45 to +15 deg and back, one scan
per tick at `~rate_hz` (10 Hz, the URG-04LX's rate), each stamped now and sent with the tilt
joint's transform of the same stamp (tf first, so that the assembler usually finds it at once).
Two sweeps (one up, one down) are simulated at start and then repeated.

Parameters: `~kind` (ascending, descending, pitched, ramp, room; default ascending), `~seed`
(default 0), `~rate_hz` (default 10), `~scans_per_sweep` (default 150, a 30 s nod period),
`~frame_id` (laser), `~base_frame` (base_link), `~odom_frame` (default empty: when set, a static
odom -> base_link transform with the base's pose in the simulated world is published too).
"""
from __future__ import annotations

import time

import numpy as np
import rospy
import tf2_ros
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import LaserScan

from stair_detector.assembler import matrix_to_quat
from stair_detector.errors import StairDetectorError

__all__ = ["SimTiltLaser", "main"]

NODE_NAME = "sim_tilt_laser"


def _tf(stamp, parent: str, child: str, m: np.ndarray) -> TransformStamped:
    ts = TransformStamped()
    ts.header.stamp, ts.header.frame_id, ts.child_frame_id = stamp, parent, child
    ts.transform.translation.x, ts.transform.translation.y, ts.transform.translation.z = (float(v) for v in m[:3, 3])
    q = matrix_to_quat(m[:3, :3])
    ts.transform.rotation.x, ts.transform.rotation.y, ts.transform.rotation.z, ts.transform.rotation.w = \
        (float(v) for v in q)
    return ts


class SimTiltLaser:
    """Pre-simulated scans of one up and one down nod, replayed in a loop with fresh stamps."""

    def __init__(self, kind: str = "ascending", seed: int = 0, scans_per_sweep=None, frame_id: str = "laser",
                 base_frame: str = "base_link"):
        from stair_detector.io.tilt_recording import tilt_sweeps
        from stair_detector.simulate import build_mesh, random_scene

        spec = random_scene(kind, int(seed), sensor="urg04lx")
        mesh = build_mesh(spec)
        self.base_pose_W = mesh.sensor_pose_W
        rng = np.random.default_rng([int(seed), 22])
        nods = tilt_sweeps(mesh, self.base_pose_W, rng, 2, scans_per_sweep)
        self.ranges = np.concatenate([s.ranges[o] for s, o in nods])
        self.laser_poses = np.concatenate([s.laser_poses_base[o] for s, o in nods])
        first = nods[0][0]
        self.geometry = dict(angle_min=float(first.angle_min), angle_increment=float(first.angle_increment),
                             angle_max=float(first.angle_min + (first.ranges.shape[1] - 1) * first.angle_increment),
                             range_min=float(first.range_min), range_max=float(first.range_max))
        self.frame_id, self.base_frame = frame_id, base_frame
        self.k = 0

    def __len__(self) -> int:
        return len(self.ranges)

    def next(self, stamp) -> tuple:
        """(TransformStamped base -> laser, LaserScan) of the next scan, both at `stamp`."""
        i = self.k % len(self.ranges)
        self.k += 1
        scan = LaserScan(time_increment=0.0, scan_time=0.1, **self.geometry)
        scan.header.stamp, scan.header.frame_id = stamp, self.frame_id
        scan.ranges = self.ranges[i].tolist()
        return _tf(stamp, self.base_frame, self.frame_id, self.laser_poses[i]), scan


def main(argv=None) -> int:
    rospy.init_node(NODE_NAME, argv=argv)
    kind = str(rospy.get_param("~kind", "ascending"))
    seed = rospy.get_param("~seed", 0)
    rate_hz = float(rospy.get_param("~rate_hz", 10.0))
    scans_per_sweep = rospy.get_param("~scans_per_sweep", None)
    frame_id = str(rospy.get_param("~frame_id", "laser"))
    base_frame = str(rospy.get_param("~base_frame", "base_link"))
    odom_frame = str(rospy.get_param("~odom_frame", ""))
    if not (0.1 <= rate_hz <= 1000.0):
        rospy.logfatal(f"parameter {rospy.resolve_name('~rate_hz')}: {rate_hz!r} is out of range; allowed 0.1 to 1000")
        return 1
    try:
        sim = SimTiltLaser(kind, int(seed), None if scans_per_sweep in (None, "") else int(scans_per_sweep),
                           frame_id, base_frame)
    except (StairDetectorError, TypeError, ValueError) as exc:
        rospy.logfatal(f"cannot simulate the tilting laser: {exc}")
        time.sleep(0.5)
        return 1
    tf_pub = tf2_ros.TransformBroadcaster()
    if odom_frame:
        static = tf2_ros.StaticTransformBroadcaster()
        static.sendTransform(_tf(rospy.Time.now(), odom_frame, base_frame, sim.base_pose_W))
    scan_pub = rospy.Publisher("scan", LaserScan, queue_size=20)
    rospy.loginfo(f"simulated tilting URG-04LX: scene {kind} seed {seed}, {len(sim) // 2} scans per sweep at "
                  f"{rate_hz:g} Hz on '{rospy.resolve_name('scan')}', tf '{base_frame}' -> '{frame_id}'")
    rate = rospy.Rate(rate_hz)
    while not rospy.is_shutdown():
        tf_msg, scan = sim.next(rospy.Time.now())
        tf_pub.sendTransform(tf_msg)
        scan_pub.publish(scan)
        try:
            rate.sleep()
        except rospy.ROSInterruptException:
            break
    return 0
