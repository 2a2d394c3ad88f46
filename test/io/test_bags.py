"""stair_detector.io.bags: topics, topic choice, windows, damaged bags, result bags for Debian's rosbag."""
from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from bag_helpers import (T0_S, truncate, unindex, write_cloud_bag, write_scan_bag, write_string_bag)
from stair_detector.io.bags import (FLOOR_TOPIC, LASERSCAN, POINTCLOUD2, RESULT_TOPIC, STAIRS_TOPIC, BagError,
                                    BagReader, ResultBagWriter, iter_messages, list_topics, pick_cloud_topic)
from stair_detector.io.pointcloud2 import decode


def _clouds(n, points=200, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.uniform(-5, 5, (points, 3)) for _ in range(n)]


@pytest.fixture
def cloud_bag(tmp_path):
    clouds = _clouds(10)
    return write_cloud_bag(tmp_path / "ten.bag", clouds), clouds


def test_topics_types_counts_and_the_cloud_topic(cloud_bag):
    path, _ = cloud_bag
    topics = {t.name: t for t in list_topics(path)}
    assert set(topics) == {"/velodyne_points", "/chatter"}
    assert topics["/velodyne_points"].msgtype == POINTCLOUD2 and topics["/velodyne_points"].count == 10
    assert topics["/chatter"].msgtype == "std_msgs/String"
    with BagReader(path) as bag:
        assert bag.damage is None
        assert pick_cloud_topic(bag).name == "/velodyne_points"
        assert pick_cloud_topic(bag, "velodyne_points").name == "/velodyne_points"
        assert bag.duration_s == pytest.approx(0.9, abs=1e-6)
        with pytest.raises(BagError, match="/chatter is std_msgs/String"):
            pick_cloud_topic(bag, "/chatter")
        with pytest.raises(BagError, match="no topic /nope.*velodyne_points"):
            pick_cloud_topic(bag, "/nope")


def test_messages_decode_to_the_clouds_written(cloud_bag):
    path, clouds = cloud_bag
    got = list(iter_messages(path, "/velodyne_points"))
    assert [m.index for m in got] == list(range(10))
    for m, xyz in zip(got, clouds):
        msg = m.deserialize()
        assert msg.header.frame_id == "velodyne"
        assert m.time_ns == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        np.testing.assert_allclose(decode(msg).xyz, xyz, atol=1e-5)  # float32 on the wire


def test_window_and_every_keep_the_bag_index(cloud_bag):
    path, _ = cloud_bag
    with BagReader(path) as bag:
        # 10 Hz from the bag's start: 0.25..0.75 s holds frames 3..7
        window = [m.index for m in bag.messages("/velodyne_points", start_s=0.25, end_s=0.75)]
        assert window == [3, 4, 5, 6, 7]
        assert [m.index for m in bag.messages("/velodyne_points", start_s=0.25, end_s=0.75, every=2)] == [3, 5, 7]
        assert [m.index for m in bag.messages("/velodyne_points", every=4)] == [0, 4, 8]
        assert bag.count(["/velodyne_points"], 0.25, 0.75, 2) == 3
        assert bag.count(["/velodyne_points"], every=4) == 3
        both = list(bag.messages(["/velodyne_points", "/chatter"], end_s=0.15))
        assert sorted((m.topic, m.index) for m in both) == [("/chatter", 0), ("/chatter", 1),
                                                           ("/velodyne_points", 0), ("/velodyne_points", 1)]
        with pytest.raises(BagError, match="before start"):
            list(bag.messages("/velodyne_points", start_s=0.5, end_s=0.2))


def test_several_cloud_topics_are_listed_until_one_is_named(tmp_path):
    path = write_cloud_bag(tmp_path / "two.bag", _clouds(2), extra_cloud_topics=["/camera/points"])
    with BagReader(path) as bag:
        with pytest.raises(BagError) as err:
            pick_cloud_topic(bag)
        text = str(err.value)
        assert "two.bag" in text and "--topic" in text
        assert "/camera/points (sensor_msgs/PointCloud2, 2 msgs)" in text and "/velodyne_points" in text
        assert pick_cloud_topic(bag, "/camera/points").name == "/camera/points"


def test_laserscan_topic_is_picked_when_there_is_no_cloud(tmp_path):
    with BagReader(write_scan_bag(tmp_path / "scan.bag")) as bag:
        info = pick_cloud_topic(bag)
        assert (info.name, info.msgtype, info.count) == ("/scan", LASERSCAN, 3)


def test_bag_without_cloud_topic_lists_its_topics(tmp_path):
    with BagReader(write_string_bag(tmp_path / "strings.bag")) as bag:
        with pytest.raises(BagError) as err:
            pick_cloud_topic(bag)
    text = str(err.value)
    assert "strings.bag" in text and "no sensor_msgs/PointCloud2" in text
    assert "/chatter (std_msgs/String, 3 msgs)" in text and "/rosout_like" in text


def test_truncated_bag_yields_the_frames_before_the_damage(tmp_path):
    clouds = _clouds(10, points=3000)
    full = write_cloud_bag(tmp_path / "full.bag", clouds, chunk_bytes=100_000)
    cut = truncate(full, tmp_path / "cut.bag", 0.55)
    with BagReader(cut) as bag:
        assert bag.damage and "cut short" in bag.damage
        got = []
        with pytest.raises(BagError) as err:
            for m in bag.messages("/velodyne_points"):
                got.append(m)
    assert "cut.bag" in str(err.value) and "cut short" in str(err.value)
    assert 3 <= len(got) < 10  # a little over half of the file holds about half of the frames
    assert [m.index for m in got] == list(range(len(got)))
    for m in got:  # each yielded frame is whole
        np.testing.assert_allclose(decode(m.deserialize()).xyz, clouds[m.index], atol=1e-5)


def test_unindexed_bag_is_read_whole_then_reported(tmp_path):
    clouds = _clouds(4)
    raw = unindex(write_cloud_bag(tmp_path / "full.bag", clouds), tmp_path / "noindex.bag")
    with BagReader(raw) as bag:
        assert bag.topic("/velodyne_points").count == 4
        got = []
        with pytest.raises(BagError, match="noindex.bag: bag is not indexed.*reindex"):
            for m in bag.messages("/velodyne_points"):
                got.append(m.index)
    assert got == [0, 1, 2, 3]


def test_corrupt_chunk_in_an_indexed_bag(tmp_path):
    clouds = _clouds(8, points=3000)
    path = write_cloud_bag(tmp_path / "bad.bag", clouds, chunk_bytes=100_000)
    with BagReader(path) as bag:
        positions = sorted(bag._reader.chunks)
    data = bytearray(path.read_bytes())
    start = positions[len(positions) // 2]
    data[start + 60:start + 400] = b"\xff" * 340  # the records at the start of a middle chunk
    path.write_bytes(bytes(data))
    got = []
    with pytest.raises(BagError, match="bad.bag"):
        with BagReader(path) as bag:
            for m in bag.messages("/velodyne_points"):
                got.append(m.index)
    assert 1 <= len(got) < 8


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    (b"", "empty file"),
    (b"hello, I am a text file\n", "not a ROS 1 bag"),
    (b"#ROSBAG V1.2\n" + b"\0" * 100, "version 1.2 is not supported"),
])
def test_not_a_bag(tmp_path, content, message):
    path = tmp_path / "thing.bag"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(BagError, match=message) as err:
        BagReader(path)
    assert "thing.bag" in str(err.value) and "\n" not in str(err.value)


def test_directory_is_not_a_bag(tmp_path):
    with pytest.raises(BagError, match="directory"):
        BagReader(tmp_path)


def _write_result_bag(path, frames=3):
    rng = np.random.default_rng(1)
    records = []
    with ResultBagWriter(path) as out:
        for i in range(frames):
            t = (T0_S + i) * 1_000_000_000
            record = {"frame_index": i, "staircases": [{"rise_m": 0.17}] if i else []}
            records.append(record)
            out.write(t, "velodyne", t + 5, rng.normal(size=(50 + i, 3)), rng.normal(size=(10 * i, 3)),
                      json.dumps(record))
    return records


def test_result_bag_reads_back_with_rosbags(tmp_path):
    path = tmp_path / "result.bag"
    records = _write_result_bag(path)
    with BagReader(path) as bag:
        assert bag.damage is None
        assert {t.name: (t.msgtype, t.count) for t in bag.topics} == {
            FLOOR_TOPIC: (POINTCLOUD2, 3), STAIRS_TOPIC: (POINTCLOUD2, 3), RESULT_TOPIC: ("std_msgs/String", 3)}
        texts = [json.loads(m.deserialize().data) for m in bag.messages(RESULT_TOPIC)]
        floors = [m.deserialize() for m in bag.messages(FLOOR_TOPIC)]
    assert texts == records
    assert [decode(f).xyz.shape[0] for f in floors] == [50, 51, 52]
    assert floors[1].header.frame_id == "velodyne"
    assert floors[1].header.stamp.sec == T0_S + 1 and floors[1].header.stamp.nanosec == 5
    assert not (tmp_path / "result.bag.partial").exists()


def test_result_bag_reads_back_with_debian_rosbag(tmp_path):
    path = tmp_path / "result.bag"
    records = _write_result_bag(path)
    info = subprocess.run(["rosbag", "info", str(path)], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    for topic in (FLOOR_TOPIC, STAIRS_TOPIC, RESULT_TOPIC):
        assert topic in info.stdout
    assert "messages:    9" in info.stdout

    rosbag = pytest.importorskip("rosbag", reason="Debian's python3-rosbag is part of `make setup`")
    with rosbag.Bag(str(path)) as bag:
        got = {}
        for topic, msg, t in bag.read_messages():
            got.setdefault(topic, []).append((msg, t))
    assert [json.loads(m.data) for m, _ in got[RESULT_TOPIC]] == records
    assert [m.width * m.height for m, _ in got[FLOOR_TOPIC]] == [50, 51, 52]
    assert [m.width * m.height for m, _ in got[STAIRS_TOPIC]] == [0, 10, 20]
    assert got[STAIRS_TOPIC][2][1].secs == T0_S + 2
    assert got[FLOOR_TOPIC][0][0].header.frame_id == "velodyne"
