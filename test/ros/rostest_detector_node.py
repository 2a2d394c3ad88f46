#!/usr/bin/env python3
"""rostest node of detector_node.test: publishes a simulated staircase, expects ~staircases back."""
import os, sys  # noqa: E401
_src = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.realpath(__file__)))), "src")
if os.path.isdir(_src):
    sys.path.insert(0, _src)
from stair_detector._bootstrap import ensure_runtime  # noqa: E402
ensure_runtime(("rospy", "numpy", "open3d", "rostest"), repo=os.path.dirname(_src))  # repo: 3 levels up

import json  # noqa: E402
import threading  # noqa: E402
import unittest  # noqa: E402

import rospy  # noqa: E402
import rostest  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from std_msgs.msg import Header, String  # noqa: E402

from stair_detector.io.pointcloud2 import to_rospy  # noqa: E402
from stair_detector.simulate import random_scene, simulate  # noqa: E402


class DetectorNodeSmoke(unittest.TestCase):
    def test_answers_a_staircase(self):
        rospy.init_node("detector_node_smoke")
        frame = simulate(random_scene("ascending", 7), "hdl32e", 7)
        answers, got = [], threading.Event()

        def on_result(msg):
            answers.append(json.loads(msg.data))
            got.set()

        rospy.Subscriber(rospy.get_param("~staircases"), String, on_result)
        pub = rospy.Publisher(rospy.get_param("~input"), PointCloud2, queue_size=1)
        deadline = rospy.Time.now() + rospy.Duration(120)
        while not got.is_set() and rospy.Time.now() < deadline and not rospy.is_shutdown():
            if pub.get_num_connections():
                header = Header(stamp=rospy.Time.now(), frame_id="velodyne")
                pub.publish(to_rospy(frame.points, frame.fields, header))
            got.wait(3.0)
        self.assertTrue(answers, "no answer on ~staircases")
        self.assertEqual(answers[0]["frame_id"], "velodyne")
        self.assertTrue(answers[0]["staircases"], f"no staircase found: {answers[0]}")
        stair = answers[0]["staircases"][0]
        self.assertEqual(stair["direction"], "up")
        self.assertLess(abs(stair["rise_m"] - frame.truth.rise_m), 0.02)


if __name__ == "__main__":
    rostest.rosrun("stair_detector", "detector_node_smoke", DetectorNodeSmoke)
