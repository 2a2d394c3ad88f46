"""stair_detector.io.analyze: bag -> detect -> frames.jsonl, frames.csv, summary.json, report.png."""
from __future__ import annotations

import csv
import hashlib
import json
import subprocess

import numpy as np
import pytest

from bag_helpers import (RISE_M, RUN_M, STEPS, WIDTH_M, cloud_msg, copy_bag, miscalibrate_mount, staircase_cloud,
                         truncate, write_cloud_bag)
from stair_detector.io.analyze import CSV_COLUMNS, analyze_bag, track_staircases
from stair_detector.io.bags import (FLOOR_TOPIC, POINTCLOUD2, RESULT_TOPIC, STAIRS_TOPIC, BagError, BagReader,
                                    BagWriter)
from stair_detector.io.pointcloud2 import decode

N_FRAMES = 4
DRIVE_M = 0.05  # per frame: 0.5 m/s at 10 Hz


def _drive(n=N_FRAMES):
    return [staircase_cloud(shift_x=DRIVE_M * i, seed=i) for i in range(n)]


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def _png_ok(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    import matplotlib.image
    img = matplotlib.image.imread(str(path))
    assert img.ndim == 3 and img.shape[0] > 400 and img.shape[1] > 600


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """A 4-frame synthetic drive towards a 5-step flight, analysed once with a result bag."""
    tmp = tmp_path_factory.mktemp("drive")
    bag = write_cloud_bag(tmp / "drive.bag", _drive())
    summary = analyze_bag(bag, tmp / "out", progress=False, write_bag=tmp / "result.bag")
    return bag, tmp / "out", summary


def test_frames_jsonl_follows_the_detection_contract(drive):
    bag, out, summary = drive
    records = _lines(out / "frames.jsonl")
    assert [r["frame_index"] for r in records] == list(range(N_FRAMES))
    for i, r in enumerate(records):
        assert {"source", "frame_id", "stamp", "method", "points_in", "runtime_ms", "up", "floor",
                "staircases", "frame_index"} <= set(r)
        assert r["source"] == str(bag) and r["frame_id"] == "velodyne" and "error" not in r
        assert r["stamp"] == pytest.approx(1_600_000_000 + 0.1 * i, abs=1e-6)
        assert r["points_in"] > 5000
    assert summary.frames == N_FRAMES and summary.frames_failed == 0


def test_every_frame_sees_the_flight_with_its_true_geometry(drive):
    _, out, _ = drive
    for r in _lines(out / "frames.jsonl"):
        assert r["staircases"], f"frame {r['frame_index']}: no staircase"
        s = r["staircases"][0]
        assert s["direction"] == "up"
        assert s["rise_m"] == pytest.approx(RISE_M, abs=0.015)
        assert s["run_m"] == pytest.approx(RUN_M, abs=0.025)
        assert s["width_m"] == pytest.approx(WIDTH_M, abs=0.1)
        assert abs(s["steps"] - STEPS) <= 1
        # the robot drives 5 cm a frame towards the first riser at x = 2 m
        centre = (np.array(s["first_nosing_left"]) + np.array(s["first_nosing_right"])) / 2
        assert centre[0] == pytest.approx(2.0 - DRIVE_M * r["frame_index"], abs=0.06)
        assert centre[2] == pytest.approx(RISE_M - 0.8, abs=0.03)


def test_summary_tracks_one_staircase_over_the_frames(drive):
    _, out, summary = drive
    data = json.loads((out / "summary.json").read_text())
    assert data["complete"] is True and data["damage"] is None and data["frames"]["processed"] == N_FRAMES
    assert data["topic"] == "/velodyne_points" and data["config"]["method"] == "default"
    st = data["staircase"]
    assert st == data["staircases"][0]
    assert st["frames_seen"] == N_FRAMES and st["frame_indices"] == list(range(N_FRAMES))
    assert len(data["staircases"]) == 1
    p = st["parameters"]
    assert p["rise_m"]["median"] == pytest.approx(RISE_M, abs=0.015)
    assert p["run_m"]["median"] == pytest.approx(RUN_M, abs=0.025)
    assert p["width_m"]["median"] == pytest.approx(WIDTH_M, abs=0.1)
    assert 0 <= p["rise_m"]["iqr"] < 0.02 and p["rise_m"]["n"] == N_FRAMES
    assert summary.staircase["id"] == st["id"]


def test_csv_has_a_row_per_frame_and_staircase(drive):
    _, out, _ = drive
    with open(out / "frames.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == CSV_COLUMNS
    assert [int(r["frame_index"]) for r in rows] == list(range(N_FRAMES))
    for r in rows:
        assert r["track"] == "0" and r["direction"] == "up" and r["error"] == ""
        assert float(r["rise_m"]) == pytest.approx(RISE_M, abs=0.015)


def test_report_is_a_png(drive):
    _, out, _ = drive
    _png_ok(out / "report.png")


def test_result_bag_matches_frames_jsonl(drive):
    bag, out, summary = drive
    records = _lines(out / "frames.jsonl")
    assert summary.result_bag and summary.result_bag.endswith("result.bag")
    with BagReader(summary.result_bag) as result:
        assert {t.name: t.count for t in result.topics} == {FLOOR_TOPIC: N_FRAMES, STAIRS_TOPIC: N_FRAMES,
                                                            RESULT_TOPIC: N_FRAMES}
        texts = [json.loads(m.deserialize().data) for m in result.messages(RESULT_TOPIC)]
        floors = [decode(m.deserialize()) for m in result.messages(FLOOR_TOPIC)]
        stairs = [m.deserialize() for m in result.messages(STAIRS_TOPIC)]
    assert texts == records
    assert [len(f) for f in floors] == [r["floor"]["points"] for r in records]
    assert all(s.width > 100 and s.header.frame_id == "velodyne" for s in stairs)
    steps = decode(stairs[0]).extra["step"]  # the 1-based step of each stair point, as the node's stube
    assert steps.dtype == np.int32 and 1 <= steps.min() <= steps.max() <= records[0]["staircases"][0]["steps"]
    info = subprocess.run(["rosbag", "info", summary.result_bag], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0 and RESULT_TOPIC in info.stdout, info.stderr


def test_every_and_window_choose_the_frames(tmp_path):
    bag = write_cloud_bag(tmp_path / "six.bag", _drive(6))
    analyze_bag(bag, tmp_path / "a", progress=False, every=2, report=False)
    assert [r["frame_index"] for r in _lines(tmp_path / "a" / "frames.jsonl")] == [0, 2, 4]
    analyze_bag(bag, tmp_path / "b", progress=False, start_s=0.15, end_s=0.35, report=False)
    assert [r["frame_index"] for r in _lines(tmp_path / "b" / "frames.jsonl")] == [2, 3]


def test_bad_frames_get_an_error_and_the_others_go_on(tmp_path):
    from rosbags.typesys.stores.ros1_noetic import sensor_msgs__msg__PointField as PointField
    good = staircase_cloud()
    t0 = 1_600_000_000 * 10**9
    no_z = cloud_msg(good, t0 + 2 * 10**8)
    no_z.fields = [f if f.name != "z" else PointField(name="height", offset=f.offset, datatype=f.datatype, count=1)
                   for f in no_z.fields]
    msgs = [cloud_msg(good, t0), cloud_msg(good[:20], t0 + 10**8), no_z, cloud_msg(good, t0 + 3 * 10**8)]
    path = tmp_path / "bad_frames.bag"
    with BagWriter(path) as bag:
        for i, m in enumerate(msgs):
            bag.write_msg("/velodyne_points", POINTCLOUD2, t0 + i * 10**8, m)
    summary = analyze_bag(path, tmp_path / "out", progress=False, report=False)
    records = _lines(tmp_path / "out" / "frames.jsonl")
    assert [r["frame_index"] for r in records] == [0, 1, 2, 3]
    assert "error" not in records[0] and "error" not in records[3]
    assert "20 finite points" in records[1]["error"]
    assert "no 'z' field" in records[2]["error"]
    assert records[2]["stamp"] == pytest.approx(1_600_000_000.2)
    assert summary.frames_failed == 2
    with open(tmp_path / "out" / "frames.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [bool(r["error"]) for r in rows] == [False, True, True, False]


def test_two_jobs_give_the_same_frames_in_order(drive, tmp_path):
    bag, out, _ = drive
    analyze_bag(bag, tmp_path / "j2", progress=False, jobs=2, report=False)
    one, two = _lines(out / "frames.jsonl"), _lines(tmp_path / "j2" / "frames.jsonl")
    assert [r["frame_index"] for r in two] == [r["frame_index"] for r in one]
    for a, b in zip(one, two):
        assert len(a["staircases"]) == len(b["staircases"])
        for sa, sb in zip(a["staircases"], b["staircases"]):
            for key in ("rise_m", "run_m", "width_m"):
                assert sb[key] == pytest.approx(sa[key], abs=0.005)


def test_truncated_bag_keeps_the_frames_before_the_damage(tmp_path):
    full = write_cloud_bag(tmp_path / "full.bag", _drive(5), chunk_bytes=200_000)
    cut = truncate(full, tmp_path / "cut.bag", 0.6)
    with pytest.raises(BagError) as err:
        analyze_bag(cut, tmp_path / "out", progress=False)
    text = str(err.value)
    assert "cut.bag" in text and "cut short" in text and str(tmp_path / "out") in text
    records = _lines(tmp_path / "out" / "frames.jsonl")
    assert 1 <= len(records) < 5 and [r["frame_index"] for r in records] == list(range(len(records)))
    summary = err.value.summary
    assert summary.frames == len(records) and "cut short" in summary.damage
    data = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert data["complete"] is False and "cut short" in data["damage"]
    assert data["frames"]["processed"] == len(records)
    _png_ok(tmp_path / "out" / "report.png")


def _rec(i, *stairs):
    return {"frame_index": i, "stamp": 100.0 + 0.1 * i, "staircases": list(stairs)}


def _stair(x, rise=0.17, run=0.29, width=1.2, direction="up", climb=(1.0, 0.0, 0.0), conf=0.9):
    return {"direction": direction, "steps": 5, "rise_m": rise, "run_m": run, "width_m": width, "slope_deg": 30.0,
            "height_m": 5 * rise, "left_edge_distance_m": x, "right_edge_distance_m": x, "railing_height_m": None,
            "confidence": conf, "railing_left": False, "railing_right": True,
            "first_nosing_left": [x, width / 2, -0.6], "first_nosing_right": [x, -width / 2, -0.6],
            "climb_direction": list(climb)}


def test_tracking_follows_a_staircase_as_the_robot_moves():
    # An up flight ahead (coming closer 5 cm a frame), a down flight to the left seen in two
    # frames, one spurious detection with another rise, and an empty frame.
    records = [
        _rec(0, _stair(3.0), _stair(1.0, direction="down", climb=(0, -1, 0))),
        _rec(1, _stair(2.95, rise=0.175)),
        _rec(2),
        _rec(3, _stair(2.85, run=0.30), _stair(2.9, rise=0.24, run=0.2)),
        _rec(4, _stair(1.0, direction="down", climb=(0, -1, 0)), _stair(2.80, width=1.25)),
        {"frame_index": 5, "stamp": 100.5, "error": "bad cloud"},
    ]
    tracks, assignment = track_staircases(records)
    assert [t["frames_seen"] for t in tracks] == [4, 2, 1]
    main = tracks[0]
    assert main["direction"] == "up" and main["frame_indices"] == [0, 1, 3, 4]
    assert main["parameters"]["rise_m"]["median"] == pytest.approx(0.17)
    assert main["parameters"]["width_m"]["max"] == pytest.approx(1.25)
    assert main["railing_right_fraction"] == 1.0 and main["railing_left_fraction"] == 0.0
    assert tracks[1]["direction"] == "down" and tracks[1]["frame_indices"] == [0, 4]
    assert tracks[2]["parameters"]["rise_m"]["median"] == pytest.approx(0.24)
    assert assignment[(4, 1)] == main["id"] and assignment[(4, 0)] == tracks[1]["id"]
    assert [s["frame_index"] for s in main["series"]] == [0, 1, 3, 4]


def test_tracking_splits_a_jump_the_robot_cannot_make():
    records = [_rec(0, _stair(3.0)), _rec(1, _stair(9.0))]  # 6 m in 0.1 s
    tracks, _ = track_staircases(records)
    assert [t["frames_seen"] for t in tracks] == [1, 1]


# ----------------------------------------------------------------------- simulated recordings

@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from stair_detector.io.recording import write_simulated_bag
    tmp = tmp_path_factory.mktemp("rec")
    truth = write_simulated_bag(tmp / "sample.bag", seed=0, n_frames=2)
    return tmp / "sample.bag", truth


def test_sample_recording_is_a_velodyne_bag_with_truth(recording):
    path, truth = recording
    assert json.loads((path.parent / "sample.bag.truth.json").read_text()) == truth
    st = truth["staircase"]
    assert (st["rise_m"], st["run_m"], st["width_m"], st["steps"], st["direction"]) == (0.17, 0.29, 1.2, 8, "up")
    assert len(truth["frames"]) == 2 and truth["frames"][1]["sensor_travel_m"] == pytest.approx(0.05, abs=1e-6)
    with BagReader(path) as bag:
        assert [(t.name, t.msgtype, t.count) for t in bag.topics] == [("/velodyne_points", POINTCLOUD2, 2)]
        msgs = list(bag.messages("/velodyne_points"))
        assert msgs[1].time_ns - msgs[0].time_ns == 100_000_000  # 10 Hz
        msg = msgs[0].deserialize()
    assert msg.header.frame_id == "velodyne" and msg.point_step == 32 and msg.height == 1 and msg.is_dense
    layout = {f.name: (f.offset, f.datatype, f.count) for f in msg.fields}
    assert layout == {"x": (0, 7, 1), "y": (4, 7, 1), "z": (8, 7, 1), "intensity": (16, 7, 1), "ring": (20, 4, 1)}
    cloud = decode(msg)
    assert len(cloud) == truth["frames"][0]["points"] > 30_000
    assert set(np.unique(cloud.extra["ring"])) <= set(range(32)) and len(np.unique(cloud.extra["ring"])) > 20


def test_sample_recording_is_deterministic(recording, tmp_path):
    from stair_detector.io.recording import write_simulated_bag
    path, truth = recording
    again = tmp_path / "sample.bag"
    assert write_simulated_bag(again, seed=0, n_frames=2)["frames"] == truth["frames"]
    digest = [hashlib.sha256(p.read_bytes()).hexdigest() for p in (path, again)]
    assert digest[0] == digest[1]


def test_sample_recording_analysed_against_its_truth(recording, tmp_path):
    path, truth = recording
    summary = analyze_bag(path, tmp_path / "out", progress=False)
    assert summary.truth == truth["staircase"]
    st = summary.staircase
    assert st is not None and st["direction"] == "up" and st["frames_seen"] == 2
    p = st["parameters"]
    assert p["rise_m"]["median"] == pytest.approx(0.17, abs=0.02)
    assert p["run_m"]["median"] == pytest.approx(0.29, abs=0.03)
    assert p["width_m"]["median"] == pytest.approx(1.2, abs=0.15)
    assert st["railing_right_fraction"] == 1.0 and st["railing_left_fraction"] == 0.0
    data = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert data["truth"]["rise_m"] == 0.17
    _png_ok(tmp_path / "out" / "report.png")


def test_tilting_laser_recording_goes_through_the_assembler(tmp_path):
    from stair_detector.io.recording import write_simulated_bag
    # urg04lx is handed to the assembler teammate's tilt_recording (n_frames = sweeps)
    recorded = write_simulated_bag(tmp_path / "tilt.bag", sensor="urg04lx", seed=0, n_frames=1)
    assert recorded["sensor"] == "urg04lx" and len(recorded["sweeps"]) == 1
    truth = recorded["truth"]
    summary = analyze_bag(tmp_path / "tilt.bag", tmp_path / "out", progress=False, report=False)
    assert summary.topic == "/scan" and summary.msgtype == "sensor_msgs/LaserScan"
    records = _lines(tmp_path / "out" / "frames.jsonl")
    assert len(records) == 1 and "error" not in records[0] and records[0]["points_in"] > 10_000
    st = summary.staircase
    assert st is not None and st["direction"] == truth["direction"]
    assert st["parameters"]["rise_m"]["median"] == pytest.approx(truth["rise_m"], abs=0.02)
    assert st["parameters"]["run_m"]["median"] == pytest.approx(truth["run_m"], abs=0.03)


# ----------------------------------------------------------------------- gravity and height from tf

@pytest.fixture(scope="module")
def tf_recording(tmp_path_factory):
    """The sample drive with the sensor mounted pitched and rolled, and the tf a robot publishes."""
    from dataclasses import replace
    from stair_detector.io.recording import sample_scene, write_simulated_bag
    spec = replace(sample_scene(0), sensor_pitch_deg=6.0, sensor_roll_deg=-3.0)
    path = tmp_path_factory.mktemp("tfrec") / "tf.bag"
    return path, write_simulated_bag(path, seed=0, n_frames=3, spec=spec, tf=True)


def test_simulated_recording_with_tf_reads_back_with_both_readers(tf_recording):
    path, truth = tf_recording
    assert truth["tf"] == {"odom_frame": "odom", "base_frame": "base_footprint"}
    with BagReader(path) as bag:
        assert {t.name: t.count for t in bag.topics} == {"/velodyne_points": 3, "/tf": 3, "/tf_static": 1}
    rosbag = pytest.importorskip("rosbag", reason="Debian's python3-rosbag is part of `make setup`")
    with rosbag.Bag(str(path)) as bag:
        tf = [(topic, msg.transforms[0]) for topic, msg, _ in bag.read_messages(topics=["/tf", "/tf_static"])]
    mount = next(t for topic, t in tf if topic == "/tf_static")
    assert (mount.header.frame_id, mount.child_frame_id) == ("base_footprint", "velodyne")
    assert mount.transform.translation.z == pytest.approx(truth["spec"]["sensor_height_m"], abs=1e-9)
    odom = [t for topic, t in tf if topic == "/tf"]
    assert [(t.header.frame_id, t.child_frame_id) for t in odom] == [("odom", "base_footprint")] * 3
    assert all(t.transform.translation.z == 0.0 for t in odom)  # base_footprint lies on the floor


def test_gravity_and_sensor_height_come_from_the_bags_tf(tf_recording, tmp_path):
    path, truth = tf_recording
    # the mount as calibrated 3 deg off in roll: gravity from tf is used as given, not re-estimated
    tilted = tmp_path / "tilted.bag"
    mount = miscalibrate_mount(path, tilted, roll_deg=3.0)
    summary = analyze_bag(tilted, tmp_path / "out", gravity_frame="base_footprint", floor_frame="/base_footprint",
                          progress=False, report=False)
    assert summary.tf == {"gravity_frame": "base_footprint", "floor_frame": "base_footprint",
                          "gravity_frame_missing": 0, "floor_frame_missing": 0}
    up_from_tf = mount[:3, :3].T @ [0.0, 0.0, 1.0]  # base_footprint's z in the velodyne frame
    records = _lines(tmp_path / "out" / "frames.jsonl")
    assert len(records) == 3
    for rec, frame in zip(records, truth["frames"]):
        assert rec["priors"] == {"gravity_from": "tf", "sensor_height_m": pytest.approx(0.8, abs=1e-6)}
        assert rec["up"] == pytest.approx(up_from_tf, abs=2e-4)
        assert np.degrees(np.arccos(np.clip(np.dot(rec["up"], frame["up"]), -1, 1))) == pytest.approx(3.0, abs=0.05)


def test_a_true_mount_in_tf_measures_the_flight(tf_recording, tmp_path):
    path, truth = tf_recording
    analyze_bag(path, tmp_path / "out", gravity_frame="base_footprint", floor_frame="base_footprint",
                progress=False, report=False)
    for rec, frame in zip(_lines(tmp_path / "out" / "frames.jsonl"), truth["frames"]):
        assert rec["up"] == pytest.approx(frame["up"], abs=2e-4)
        (stair,) = rec["staircases"]
        assert stair["steps"] == frame["steps_visible"] and stair["rise_m"] == pytest.approx(0.17, abs=0.01)


def test_clouds_without_their_transform_fall_back_and_are_counted(tf_recording, tmp_path, caplog):
    path, _ = tf_recording
    seen_tf = []

    def first_odom_only(topic, msg):  # /tf (odom -> base_footprint) at the first cloud's stamp alone
        if topic == "/tf":
            seen_tf.append(msg)
            return msg if len(seen_tf) == 1 else None
        return msg

    cut = tmp_path / "tf_once.bag"
    copy_bag(path, cut, first_odom_only)
    with caplog.at_level("WARNING", logger="stair_detector.io.analyze"):
        summary = analyze_bag(cut, tmp_path / "out", gravity_frame="odom", floor_frame="base_footprint",
                              progress=False, report=False)
    assert summary.tf["gravity_frame_missing"] == 2 and summary.tf["floor_frame_missing"] == 0
    records = _lines(tmp_path / "out" / "frames.jsonl")
    assert [r["priors"]["gravity_from"] for r in records] == ["tf", "estimated", "estimated"]
    assert all("error" not in r and len(r["staircases"]) == 1 for r in records)
    assert "2 of 3 clouds had no transform to gravity_frame 'odom'" in caplog.text


def test_tf_frames_the_bag_lacks_are_refused_up_front(tf_recording, recording, tmp_path):
    with pytest.raises(BagError, match=r"gravity_frame 'map' is not in the bag's tf \(its tf frames: "
                                       r"base_footprint, odom, velodyne\)"):
        analyze_bag(tf_recording[0], tmp_path / "a", gravity_frame="map", progress=False, report=False)
    with pytest.raises(BagError, match="floor_frame 'base_footprint' is not in the bag's tf .it has no /tf"):
        analyze_bag(recording[0], tmp_path / "b", floor_frame="base_footprint", progress=False, report=False)
    with pytest.raises(BagError, match="up or gravity_frame, not both"):
        analyze_bag(tf_recording[0], tmp_path / "c", up=(0, 0, 1), gravity_frame="odom", progress=False,
                    report=False)


def test_up_given_keeps_with_the_floor_frame(tf_recording, tmp_path):
    path, truth = tf_recording
    up = truth["frames"][0]["up"]
    analyze_bag(path, tmp_path / "out", up=up, floor_frame="base_footprint", progress=False, report=False)
    for rec in _lines(tmp_path / "out" / "frames.jsonl"):
        assert rec["priors"] == {"gravity_from": "up", "sensor_height_m": pytest.approx(0.8, abs=1e-6)}
        assert rec["up"] == pytest.approx(up, abs=1e-4)
