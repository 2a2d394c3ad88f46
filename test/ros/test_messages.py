"""stair_detector.ros.messages: DetectionResult -> ROS messages, no master needed."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

rospy = pytest.importorskip("rospy", reason="Debian's rospy is needed: run `make setup`")

from std_msgs.msg import Header  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from stair_detector.assembler import matrix_to_quat, quat_to_matrix  # noqa: E402
from stair_detector.io.pointcloud2 import INT32, decode  # noqa: E402
from stair_detector.result import DetectionResult, Floor, Railing, Staircase  # noqa: E402
from stair_detector.ros import messages  # noqa: E402

RISE, RUN, WIDTH, STEPS = 0.17, 0.29, 1.2, 4


def _staircase(direction="up", yaw_deg=20.0, start=2.0, railings=True) -> Staircase:
    """A straight flight whose first nosing is `start` m ahead along `yaw_deg`, centred on that line."""
    yaw = math.radians(yaw_deg)
    climb = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    left_dir = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    if direction == "up":
        centres = [start * climb + k * RUN * climb + np.array([0, 0, (k + 1) * RISE]) for k in range(STEPS)]
    else:  # going down away from the sensor: the flight climbs towards it
        centres = [start * -climb + k * RUN * -climb + np.array([0, 0, -k * RISE]) for k in range(STEPS)]
    nosings = [(c + WIDTH / 2 * left_dir, c - WIDTH / 2 * left_dir) for c in centres]
    pts = np.concatenate([np.linspace(a, b, 10) for a, b in nosings])
    rails = []
    if railings:
        h = np.array([0, 0, 0.9])
        rails = [Railing("left", 0.9, tuple(nosings[0][0] + h), tuple(nosings[-1][0] + h)),
                 Railing("right", 0.9, tuple(nosings[0][1] + h), tuple(nosings[-1][1] + h))]
    return Staircase(
        direction=direction, steps=STEPS, rise_m=RISE, run_m=RUN, width_m=WIDTH,
        slope_deg=math.degrees(math.atan2(RISE, RUN)), height_m=STEPS * RISE,
        step_rises_m=[RISE] * STEPS, step_runs_m=[RUN] * (STEPS - 1),
        first_nosing_left=tuple(nosings[0][0]), first_nosing_right=tuple(nosings[0][1]),
        left_edge_distance_m=float(np.linalg.norm(nosings[0][0])),
        right_edge_distance_m=float(np.linalg.norm(nosings[0][1])),
        railing_left=railings, railing_right=railings, railing_height_m=0.9 if railings else None,
        plane=(0.0, 0.0, 1.0, 0.0), climb_direction=tuple(climb), confidence=0.9,
        nosings=nosings, railings=rails, points=pts, step_index=np.repeat(np.arange(1, STEPS + 1), 10))


def _result(*stairs, floor=True) -> DetectionResult:
    floor_pts = np.random.default_rng(0).uniform(-1, 1, (50, 3)) * [1, 1, 0]
    return DetectionResult(points_in=1000, runtime_ms=12.5,
                           floor=Floor((0.0, 0.0, 1.0, 0.0), floor_pts) if floor else None,
                           staircases=list(stairs), up=(0.0, 0.0, 1.0))


def _header(secs=1700000000, nsecs=123456789, frame="velodyne") -> Header:
    return Header(stamp=rospy.Time(secs, nsecs), frame_id=frame)


def test_json_is_the_contract_with_stamp_and_frame():
    result = _result(_staircase())
    msg = messages.staircases_msg(result, _header(), "/velodyne_points")
    data = json.loads(msg.data)
    assert data == json.loads(json.dumps(result.to_dict(source="/velodyne_points", frame_id="velodyne",
                                                        stamp=1700000000.123456789)))
    assert data["stamp"] == pytest.approx(1700000000.123456789, abs=1e-6)
    assert data["frame_id"] == "velodyne" and data["source"] == "/velodyne_points"
    assert data["staircases"][0]["steps"] == STEPS


def test_json_has_no_nan():
    stair = _staircase()
    stair.railing_height_m = float("nan")
    text = messages.result_json(_result(stair), _header(), "in")
    assert "NaN" not in text
    assert json.loads(text)["staircases"][0]["railing_height_m"] is None


def test_clouds_keep_header_and_steps():
    result = _result(_staircase(), _staircase(yaw_deg=-40))
    header = _header()
    stube = messages.stair_cloud(result, header)
    assert stube.header.stamp == header.stamp and stube.header.frame_id == "velodyne"
    step_field = [f for f in stube.fields if f.name == "step"]
    assert len(step_field) == 1 and step_field[0].datatype == INT32
    cloud = decode(stube)
    assert len(cloud) == 2 * STEPS * 10
    assert cloud.extra["step"].dtype == np.int32
    assert sorted(set(cloud.extra["step"].tolist())) == list(range(1, STEPS + 1))
    np.testing.assert_allclose(cloud.xyz[: STEPS * 10], result.staircases[0].points, atol=1e-6)

    pod = messages.floor_cloud(result, header)
    assert len(decode(pod)) == 50 and pod.header.frame_id == "velodyne"
    assert len(decode(messages.floor_cloud(_result(floor=False), header))) == 0
    empty = messages.stair_cloud(_result(), header)
    assert empty.width == 0 and [f.name for f in empty.fields] == ["x", "y", "z", "step"]


@pytest.mark.parametrize("direction", ["up", "down"])
def test_first_step_pose_points_away_along_the_flight(direction):
    stair = _staircase(direction=direction, yaw_deg=30)
    pose = messages.first_step_pose(_result(stair), _header())
    assert pose.header.frame_id == "velodyne"
    centre = (np.array(stair.first_nosing_left) + np.array(stair.first_nosing_right)) / 2
    p = pose.pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], centre, atol=1e-9)
    q = pose.pose.orientation
    assert math.isclose(math.sqrt(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2), 1.0, abs_tol=1e-9)
    r = quat_to_matrix((q.x, q.y, q.z, q.w))
    np.testing.assert_allclose(r[:, 2], [0, 0, 1], atol=1e-9)
    # Away from the sensor: the nosing centre lies ahead along x for both directions.
    assert np.dot(r[:, 0], centre) > 0.9 * np.linalg.norm(centre[:2])
    expected = np.array(stair.climb_direction) * (1 if direction == "up" else -1)
    np.testing.assert_allclose(r[:, 0], expected, atol=1e-9)


def test_pose_axes_follow_a_tilted_up():
    up = np.array([0.2, 0.0, 1.0]) / np.linalg.norm([0.2, 0.0, 1.0])
    r = messages.pose_axes([1.0, 0.0, 0.0], up)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(r[:, 2], up)
    assert abs(np.dot(r[:, 0], up)) < 1e-12
    # the pose's quaternion (matrix_to_quat) round-trips, also through the other branches of Shepperd's method
    for rot in (r, np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])):
        np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(rot)), rot, atol=1e-12)


def test_no_pose_without_staircase():
    assert messages.first_step_pose(_result(), _header()) is None


def test_markers_shapes_and_headers():
    result = _result(_staircase(), _staircase(yaw_deg=-40, railings=False))
    header = _header()
    array = messages.markers(result, header)
    by_key = {(m.ns, m.id): m for m in array.markers}
    assert set(by_key) == {("outline", 0), ("nosings", 0), ("railings", 0), ("label", 0),
                           ("outline", 1), ("nosings", 1), ("label", 1)}
    for m in array.markers:
        assert m.header.stamp == header.stamp and m.header.frame_id == "velodyne"
        assert m.action == Marker.ADD and m.pose.orientation.w == 1.0 and m.color.a == 1.0
    stair = result.staircases[0]
    outline = by_key[("outline", 0)]
    assert outline.type == Marker.LINE_STRIP and len(outline.points) == 2 * STEPS + 1
    assert (outline.points[0].x, outline.points[0].y) == (outline.points[-1].x, outline.points[-1].y)
    nosings = by_key[("nosings", 0)]
    assert nosings.type == Marker.LINE_LIST and len(nosings.points) == 2 * STEPS
    np.testing.assert_allclose([nosings.points[0].x, nosings.points[0].y, nosings.points[0].z],
                               stair.first_nosing_left)
    rails = by_key[("railings", 0)]
    assert rails.type == Marker.LINE_LIST and len(rails.points) == 4
    np.testing.assert_allclose([rails.points[1].x, rails.points[1].y, rails.points[1].z], stair.railings[0].end)
    label = by_key[("label", 0)]
    assert label.type == Marker.TEXT_VIEW_FACING and label.scale.z > 0
    for text in ("4 steps", "width 1.20 m", "slope 30.4 deg", "rise 0.170 m", "run 0.290 m"):
        assert text in label.text


def test_marker_update_deletes_once_when_the_flight_is_gone():
    header = _header()
    two = _result(_staircase(), _staircase(yaw_deg=-40))
    one = _result(_staircase(railings=False))
    none = _result()

    array, keys = messages.marker_update(set(), two, header)
    assert array.markers[0].action == Marker.ADD and len(keys) == 8
    array, keys2 = messages.marker_update(keys, two, header)
    assert all(m.action == Marker.ADD for m in array.markers) and keys2 == keys
    # Fewer shapes than before: DELETEALL first, so nothing stale lingers.
    array, keys = messages.marker_update(keys, one, header)
    assert array.markers[0].action == Marker.DELETEALL == 3 and len(array.markers) == 4
    array, keys = messages.marker_update(keys, none, header)
    assert [m.action for m in array.markers] == [Marker.DELETEALL] and keys == set()
    assert array.markers[0].header.frame_id == "velodyne"
    array, keys = messages.marker_update(keys, none, header)
    assert array is None and keys == set()
