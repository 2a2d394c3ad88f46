"""Offline assembly of tilting-laser bags: simulated recordings against the simulator's direct cloud,
and hand-made bags for bad input (missing tf, wrong ranges length, all no-return, time jumps)."""
from __future__ import annotations

import json
import logging
import math

import numpy as np
import pytest

from stair_detector.assembler import make_transform, matrix_to_quat
from stair_detector.io.bags import typestore
from stair_detector.io.scan_source import AssembledCloud, ScanSourceError, TfTree, iter_assembled_clouds
from stair_detector.io.tilt_recording import load_truth_points, write_tilt_bag

SCANS_PER_SWEEP = 60
# Assembled and direct clouds differ only by interpolating tf samples (a chord of the laser's arc
# between two samples, < 1e-6 m here) and float rounding: far below the URG's 1 cm range noise.
POINT_TOL_M = 1e-4


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("tilt") / "tilt.bag"
    truth = write_tilt_bag(path, seed=0, sweeps=3, scans_per_sweep=SCANS_PER_SWEEP, odom=True)
    return path, truth, load_truth_points(path)


def to_frame(T, pts):
    T = np.asarray(T)
    return pts @ T[:3, :3].T + T[:3, 3]


# ------------------------------------------------------------------------------ simulated recordings

def test_recording_and_truth_files(recording):
    path, truth, points = recording
    assert path.is_file()
    on_disk = json.loads(path.with_name(path.name + ".truth.json").read_text())
    assert on_disk == truth
    assert truth["scan_topic"] == "/scan" and truth["laser_frame"] == "laser"
    assert [s["direction"] for s in truth["sweeps"]] == ["up", "down", "up"]
    assert [s["scans"] for s in truth["sweeps"]] == [SCANS_PER_SWEEP] * 3
    assert truth["truth"]["is_staircase"] and truth["truth"]["frame"] == "base"
    for i, s in enumerate(truth["sweeps"]):
        assert points[f"sweep_{i}"].shape == (s["points"], 3)


def test_sweeps_match_the_simulators_direct_cloud_point_to_point(recording):
    path, truth, points = recording
    clouds = list(iter_assembled_clouds(path, "/scan", fixed_frame="base_link"))
    assert [c.reason for c in clouds] == ["reversal", "reversal", "flush"]
    assert [c.scans for c in clouds] == [SCANS_PER_SWEEP] * 3
    for i, (cloud, info) in enumerate(zip(clouds, truth["sweeps"])):
        assert isinstance(cloud, AssembledCloud) and cloud.frame_id == "base_link"
        assert cloud.start_s == pytest.approx(info["start_s"]) and cloud.stamp_s == pytest.approx(info["end_s"])
        ref = points[f"sweep_{i}"]
        assert cloud.points.shape == ref.shape  # same points, same order: scan by scan, beam by beam
        assert np.abs(cloud.points - ref).max() < POINT_TOL_M
        assert cloud.skipped == {"no_transform": 0, "rejected": 0}
        assert cloud.time_ns == int(round(info["end_s"] * 1e9))
        stamp_s, xyz, frame_id = cloud
        assert (stamp_s, frame_id) == (cloud.stamp_s, "base_link") and xyz is cloud.points


def test_default_fixed_frame_is_the_tf_root(recording):
    path, truth, points = recording
    clouds = list(iter_assembled_clouds(path, "/scan"))
    assert [c.frame_id for c in clouds] == ["odom"] * 3
    assert truth["fixed_frame"] == "odom"
    ref = to_frame(truth["base_pose_world"], points["sweep_1"])
    assert np.abs(clouds[1].points - ref).max() < POINT_TOL_M
    # odom is the simulator's world: the floor is at z = 0
    assert np.percentile(clouds[0].points[:, 2], 5) == pytest.approx(0.0, abs=0.05)


def test_max_scans_window_partial_and_readers(recording):
    path, truth, points = recording
    clouds = list(iter_assembled_clouds(path, "/scan", "base_link", max_scans=25))
    assert [c.scans for c in clouds] == [25, 25, 10] * 3
    assert [c.reason for c in clouds[:3]] == ["max_scans", "max_scans", "reversal"]
    assert len(list(iter_assembled_clouds(path, "/scan", include_partial=False))) == 2
    # a window of bag time: the bag starts 1 s before the first scan (with its /tf_static)
    window = list(iter_assembled_clouds(path, "/scan", "base_link", start_s=1.0 + SCANS_PER_SWEEP / 10.0))
    assert [c.scans for c in window] == [SCANS_PER_SWEEP, SCANS_PER_SWEEP]
    assert np.abs(window[0].points - points["sweep_1"]).max() < POINT_TOL_M
    # already-open readers: the project's BagReader and rosbags' AnyReader
    from rosbags.highlevel import AnyReader

    from stair_detector.io.bags import BagReader
    with BagReader(path) as bag:
        assert [c.scans for c in iter_assembled_clouds(bag, "/scan")] == [SCANS_PER_SWEEP] * 3
    with AnyReader([path]) as reader:
        clouds = list(iter_assembled_clouds(reader, "/scan", "base_link"))
    assert np.abs(clouds[2].points - points["sweep_2"]).max() < POINT_TOL_M


def test_missing_transform_scans_are_skipped_with_a_warning(tmp_path, caplog):
    path = tmp_path / "late_tf.bag"
    write_tilt_bag(path, seed=1, sweeps=1, scans_per_sweep=30, tf_missing_scans=7)
    points = load_truth_points(path)["sweep_0"]
    with caplog.at_level(logging.WARNING, logger="stair_detector.io.scan_source"):
        clouds = list(iter_assembled_clouds(path, "/scan"))  # no odom: base_link is the root
    assert len(clouds) == 1 and clouds[0].scans == 23 and clouds[0].frame_id == "base_link"
    assert clouds[0].skipped["no_transform"] == 7
    assert any("no transform" in r.getMessage() for r in caplog.records)
    # the 23 assembled scans are the sweep's last 23: the direct cloud less its first 7 scans
    n = len(clouds[0].points)
    assert np.abs(clouds[0].points - points[-n:]).max() < POINT_TOL_M


def test_bad_topics_and_frames(recording, tmp_path):
    path, _, _ = recording
    with pytest.raises(ScanSourceError, match="no topic '/laser'.*/scan"):
        list(iter_assembled_clouds(path, "/laser"))
    with pytest.raises(ScanSourceError, match="not sensor_msgs/LaserScan"):
        list(iter_assembled_clouds(path, "/tf"))
    with pytest.raises(ScanSourceError, match="no tf path from 'laser' to 'map'"):
        list(iter_assembled_clouds(path, "/scan", fixed_frame="map"))
    from stair_detector.io.bags import BagError
    with pytest.raises(BagError):
        list(iter_assembled_clouds(tmp_path / "missing.bag", "/scan"))


# ------------------------------------------------------------------------------ hand-made bags

BEAMS = 11
ANGLE_MIN, ANGLE_INC = -0.5, 0.1


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def write_bag(path, scans, tf_samples, static_parent="base_link"):
    """scans: [(stamp, ranges, angle_max)], tf_samples: [(stamp, tilt_rad)] base_link -> laser;
    bag (receipt) time increases message by message whatever the stamps say."""
    from rosbags.rosbag1 import Writer

    store = typestore()
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]

    def time_msg(t):
        sec = int(math.floor(t))
        return Time(sec=sec, nanosec=int(round((t - sec) * 1e9)))

    def tf(stamp, tilt):
        m = np.eye(4)
        m[:3, :3] = rot_y(tilt)
        q = matrix_to_quat(m[:3, :3])
        return T["geometry_msgs/msg/TransformStamped"](
            header=Header(seq=0, stamp=time_msg(stamp), frame_id=static_parent), child_frame_id="laser",
            transform=T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.1),
                                                       rotation=T["geometry_msgs/msg/Quaternion"](*q)))

    events = [(s, 0, "/tf", T["tf2_msgs/msg/TFMessage"](transforms=[tf(s, a)])) for s, a in tf_samples]
    for stamp, ranges, angle_max in scans:
        events.append((stamp, 1, "/scan", T["sensor_msgs/msg/LaserScan"](
            header=Header(seq=0, stamp=time_msg(stamp), frame_id="laser"), angle_min=ANGLE_MIN, angle_max=angle_max,
            angle_increment=ANGLE_INC, time_increment=0.0, scan_time=0.1, range_min=0.05, range_max=10.0,
            ranges=np.asarray(ranges, np.float32), intensities=np.zeros(0, np.float32))))
    with Writer(path) as writer:
        conns = {t: writer.add_connection(t, m, typestore=store) for t, m in
                 (("/tf", "tf2_msgs/msg/TFMessage"), ("/scan", "sensor_msgs/msg/LaserScan"))}
        for k, (_, _, topic, msg) in enumerate(events):  # written in list order: scans after all tf
            writer.write(conns[topic], 1_000_000_000 + k * 1000, store.serialize_ros1(msg, msg.__msgtype__))
    return path


ANGLE_MAX = ANGLE_MIN + (BEAMS - 1) * ANGLE_INC


def test_bad_scans_rejected_and_empty_scans_kept(tmp_path, caplog):
    tilts = np.radians(np.concatenate([np.linspace(-20, 20, 9), np.linspace(20, -20, 9)[1:]]))
    tf_samples = [(10.0 + 0.1 * i, a) for i, a in enumerate(tilts)]
    ones = np.ones(BEAMS)
    scans = [(10.0 + 0.1 * i, ones, ANGLE_MAX) for i in range(len(tilts))]
    scans[3] = (scans[3][0], np.ones(BEAMS - 2), ANGLE_MAX)  # 9 ranges for 11 angles
    scans[4] = (scans[4][0], np.full(BEAMS, np.inf), ANGLE_MAX)  # no return at all
    scans[5] = (scans[5][0], np.full(BEAMS, np.nan), ANGLE_MAX)
    path = write_bag(tmp_path / "bad.bag", scans, tf_samples)
    with caplog.at_level(logging.WARNING, logger="stair_detector.io.scan_source"):
        clouds = list(iter_assembled_clouds(path, "/scan"))
    assert [c.frame_id for c in clouds] == ["base_link", "base_link"]
    assert [c.scans for c in clouds] == [8, 8]  # 9 up less the rejected one; 8 down
    assert len(clouds[0].points) == (8 - 2) * BEAMS  # the empty scans count, with no point
    assert clouds[-1].skipped == {"no_transform": 0, "rejected": 1}
    assert any("9 ranges" in r.getMessage() and "11 beams" in r.getMessage() for r in caplog.records)


def test_time_jumping_backwards_resets_the_sweep(tmp_path, caplog):
    tilts = np.radians(np.linspace(-20, 20, 9))
    tf_samples = [(10.0 + 0.1 * i, a) for i, a in enumerate(tilts)]
    ones = np.ones(BEAMS)
    first = [(10.0 + 0.1 * i, ones, ANGLE_MAX) for i in range(9)]
    # the same bag played again: stamps from 10.0 once more (receipt time goes on increasing)
    again = [(10.0 + 0.1 * i, ones, ANGLE_MAX) for i in range(5)]
    path = write_bag(tmp_path / "loop.bag", first + again, tf_samples)
    with caplog.at_level(logging.WARNING):
        clouds = list(iter_assembled_clouds(path, "/scan"))
    assert [c.scans for c in clouds] == [5]  # the sweep before the jump was dropped
    assert clouds[0].start_s == pytest.approx(10.0)
    assert any("backwards" in r.getMessage() for r in caplog.records)


def test_tf_tree_composes_through_the_common_ancestor():
    tree = TfTree()
    a = make_transform([1.0, 0.0, 0.0], matrix_to_quat(rot_y(0.3)))
    b = make_transform([0.0, 2.0, 0.0], [0, 0, 0, 1])
    c = make_transform([0.0, 0.0, 3.0], matrix_to_quat(rot_y(-0.2)))
    tree.add("odom", "base_link", 0.0, a, static=True)
    tree.add("/base_link", "laser", 0.0, b, static=True)
    tree.add("base_link", "camera", 0.0, c, static=True)
    tfs, ok = tree.lookup_many("camera", "laser", [5.0])
    assert ok.all()
    np.testing.assert_allclose(tfs[0], np.linalg.inv(c) @ b, atol=1e-12)
    tfs, _ = tree.lookup_many("odom", "laser", [5.0])
    np.testing.assert_allclose(tfs[0], a @ b, atol=1e-12)
    assert tree.root("laser") == "odom"
