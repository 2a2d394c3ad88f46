"""The detector node: pure helpers in-process, then the real node under roslaunch against a real master.

The ROS side of the tests (publishing clouds, listening to the node) runs in `node_probe.py`, a
subprocess per test: rospy binds a process to one node and one master, while every test here gets
its own master (`ros_master`). Clouds are simulated HDL-32E frames of known staircases.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rospy = pytest.importorskip("rospy", reason="Debian's rospy is needed: run `make setup`")

from std_msgs.msg import Header  # noqa: E402

from stair_detector.assembler import quat_to_matrix  # noqa: E402
from stair_detector.config import Config, ConfigError  # noqa: E402
from stair_detector.detect import detect  # noqa: E402
from stair_detector.io.config_file import dump_config, load_config  # noqa: E402
from stair_detector.io.pointcloud2 import INT32, decode, to_rosbags, to_rospy  # noqa: E402
from stair_detector.result import DetectionResult  # noqa: E402
from stair_detector.ros import detector_node as dn  # noqa: E402
from stair_detector.simulate import random_scene, simulate  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "io"))
from bag_helpers import miscalibrate_mount  # noqa: E402
from processes import Probe, Proc  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
PROBE = HERE / "node_probe.py"
LAUNCH = REPO / "launch" / "stair_detector.launch"
REPLAY = REPO / "launch" / "replay.launch"
ROSTEST = HERE / "detector_node.test"
SCRIPT = REPO / "scripts" / "stair_detector_node"
DEFAULT_CFG = REPO / "cfg" / "stair_detector.yaml"
PY = sys.executable

# The detection contract's tolerances against the simulator's truth.
RISE_TOL_M, RUN_TOL_M, WIDTH_TOL_M, STEPS_TOL = 0.02, 0.03, 0.06, 1
ASCENDING, DESCENDING, NO_STAIRS = ("ascending", 7), ("descending", 3), ("room", 1)
FRAME = "velodyne"
ANSWER_TIMEOUT_S = 60.0  # one cloud, detection included, on a busy 2-core machine


# ------------------------------------------------------------------------------------ helpers

_FRAMES: dict = {}


def sim_frame(kind: str, seed: int):
    if (kind, seed) not in _FRAMES:
        _FRAMES[(kind, seed)] = simulate(random_scene(kind, seed, "hdl32e"), "hdl32e", seed)
    return _FRAMES[(kind, seed)]


def save_cloud(path: Path, points: np.ndarray, fields: dict) -> str:
    np.savez(path, points=points, **fields)
    return str(path)


def config_args(tmp_path: Path, overrides_yaml: str = "") -> list:
    """Launch args for the config: the package's cfg/stair_detector.yaml when it exists, else the
    defaults dumped (or a given YAML text)."""
    if overrides_yaml:
        path = tmp_path / "config.yaml"
        path.write_text(overrides_yaml)
        return [f"config:={path}"]
    if DEFAULT_CFG.is_file():
        return []
    path = tmp_path / "defaults.yaml"
    path.write_text(dump_config(Config()))
    return [f"config:={path}"]


def node_probe(tmp_path: Path, node: str = "/stair_detector", input_topic: str = "/velodyne_points") -> Probe:
    return Probe(PROBE, ["--node", node, "--input", input_topic], tmp_path / "probe.log")


def roslaunch(tmp_path: Path, launch_file: Path, *args: str, name: str = "roslaunch") -> Proc:
    return Proc(["roslaunch", str(launch_file), *args], tmp_path / f"{name}.log")


@pytest.fixture
def ros(ros_master, tmp_path):
    """(start_launch, start_probe) factories; everything started is stopped after the test."""
    started = []

    def start_launch(launch_file, *args, name="roslaunch"):
        p = roslaunch(tmp_path, launch_file, *args, name=name)
        started.append(p)
        return p

    def start_probe(**kwargs):
        p = node_probe(tmp_path, **kwargs)
        started.append(p)
        return p

    yield start_launch, start_probe
    for p in reversed(started):
        p.stop()


def connect(probe: Probe, launch: Proc, timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        ready = probe("wait_connected", timeout=2.0)
        if ready["ok"]:
            return
        text = launch.output()
        assert "process has died" not in text, f"the node died at start:\n{text[-3000:]}"
        assert time.monotonic() < deadline, f"node not connected: {ready}\n--- roslaunch:\n{text[-3000:]}"


def wait_for(probe: Probe, launch: Proc, stamp, topics, timeout_s: float = ANSWER_TIMEOUT_S) -> dict:
    """The node's messages with `stamp` on `topics`; gives up early when the node has died."""
    deadline = time.monotonic() + timeout_s
    while True:
        got = probe("wait_for", stamp=list(stamp), topics=list(topics), timeout=2.0)
        if got["ok"] or time.monotonic() >= deadline:
            return got
        text = launch.output()
        assert "process has died" not in text, f"the node died:\n{text[-3000:]}"


def publish_and_wait(probe: Probe, launch: Proc, npz: str, topics, mode="good", stamp=None) -> dict:
    sent = probe("publish", npz=npz, frame=FRAME, mode=mode, **({"stamp": stamp} if stamp else {}))
    assert sent["ok"], sent
    got = wait_for(probe, launch, sent["stamp"], topics)
    assert got["ok"], (f"missing answers for stamp {sent['stamp']}: {got}\n--- roslaunch:\n"
                       f"{launch.output()[-3000:]}")
    got["stamp"] = sent["stamp"]
    return got


def assert_matches_truth(stair: dict, truth) -> None:
    assert stair["direction"] == truth.direction
    assert abs(stair["rise_m"] - truth.rise_m) <= RISE_TOL_M, (stair["rise_m"], truth.rise_m)
    assert abs(stair["run_m"] - truth.run_m) <= RUN_TOL_M, (stair["run_m"], truth.run_m)
    assert abs(stair["width_m"] - truth.width_m) <= WIDTH_TOL_M, (stair["width_m"], truth.width_m)
    assert abs(stair["steps"] - truth.steps_visible) <= STEPS_TOL, (stair["steps"], truth.steps_visible)


def quat_axes(q) -> np.ndarray:
    return quat_to_matrix(q)


def rotation_between(a, b) -> np.ndarray:
    """The smallest rotation taking direction a to direction b (Rodrigues)."""
    a, b = np.asarray(a, float) / np.linalg.norm(a), np.asarray(b, float) / np.linalg.norm(b)
    v, c = np.cross(a, b), float(np.dot(a, b))
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


def angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


# ------------------------------------------------------------------------------ pure helpers

def test_params_split_and_node_options():
    overrides, node = dn.split_params({"gravity_frame": "/base_footprint", "gravity_timeout_s": 0.2,
                                       "stairs": {"rise_min_m": 0.1}})
    assert overrides == {"stairs": {"rise_min_m": 0.1}}
    opts = dn.read_options(node)
    assert opts.gravity_frame == "base_footprint" and opts.gravity_timeout_s == 0.2
    assert dn.read_options({"gravity_frame": ""}).gravity_frame is None
    for bad in ({"gravity_frame": 3}, {"gravity_timeout_s": -1}, {"gravity_timeout_s": "x"}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            dn.read_options(bad)
    cfg, _ = dn.load_node_config({"stairs": {"rise_min_m": 0.1}, "gravity_frame": "odom"})
    assert cfg.stairs.rise_min_m == 0.1


def test_floor_frame_option():
    overrides, node = dn.split_params({"floor_frame": "/base_footprint", "floor": {"sensor_height_m": 0.5}})
    assert overrides == {"floor": {"sensor_height_m": 0.5}}
    assert dn.read_options(node).floor_frame == "base_footprint"
    assert dn.read_options({"floor_frame": ""}).floor_frame is None
    with pytest.raises(ConfigError, match="~floor_frame"):
        dn.read_options({"floor_frame": "base footprint"})


def test_config_errors_name_the_ros_parameter():
    with pytest.raises(ConfigError) as info:
        dn.load_node_config({"stairs": {"rise_min_m": 5.0}})
    text = dn.describe_config_error(info.value)
    assert text.startswith("bad parameter ~stairs/rise_min_m") and "stairs.rise_min_m" in text
    with pytest.raises(ConfigError) as info:
        dn.load_node_config({"gravity_timeout_s": 99})
    assert dn.describe_config_error(info.value).startswith("bad parameter ~gravity_timeout_s:")


def test_gravity_from_tf_rotation():
    # cloud frame pitched 20 deg nose-down relative to the gravity frame (rotation about y)
    a = math.radians(20)
    q = (0.0, math.sin(a / 2), 0.0, math.cos(a / 2))
    r = quat_to_matrix(q)
    g = dn.gravity_from_rotation(q)
    np.testing.assert_allclose(r @ g, [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(dn.gravity_from_rotation((0, 0, 0, 1)), [0, 0, -1])


def test_error_kind_ignores_numbers():
    a = dn.error_kind(ValueError("PointCloud2 data has 10 bytes, shorter than row_step*height (4*5 = 20)"))
    b = dn.error_kind(ValueError("PointCloud2 data has 7 bytes, shorter than row_step*height (9*9 = 81)"))
    assert a == b and a != dn.error_kind(KeyError("x"))


class _FakePub:
    def __init__(self):
        self.sent = []

    def publish(self, msg):
        self.sent.append(msg)

    def get_num_connections(self):
        return 1


def _offline_node(monkeypatch, detect_fn) -> dn.DetectorNode:
    """A DetectorNode without rospy plumbing (no master): state only, fake publishers."""
    node = dn.DetectorNode.__new__(dn.DetectorNode)
    node._init_state(Config(), dn.NodeOptions())
    node.source = "/velodyne_points"
    for name in ("pod", "stube", "staircases", "first_step", "markers", "diagnostics"):
        setattr(node, f"pub_{name}", _FakePub())
    monkeypatch.setattr(dn, "detect", detect_fn)
    monkeypatch.setattr(dn.rospy, "get_rostime", lambda: rospy.Time.from_sec(time.time()))  # no init_node
    return node


def test_worker_survives_unexpected_errors(monkeypatch):
    def broken(points, config, gravity):
        raise RuntimeError("boom in the pipeline")

    node = _offline_node(monkeypatch, broken)
    frame = sim_frame(*ASCENDING)
    msg = to_rospy(frame.points, frame.fields, Header(stamp=rospy.Time(5, 0), frame_id=FRAME))
    node.handle(msg)
    node.handle(msg)
    assert node.stats.failed == 2 and "boom in the pipeline" in node.stats.last_error
    assert node.pub_staircases.sent == []

    monkeypatch.setattr(dn, "detect", lambda p, c, g: DetectionResult(len(p), 1.0, None, [], (0, 0, 1)))
    assert node.handle(msg) is True
    data = json.loads(node.pub_staircases.sent[0].data)
    assert data["stamp"] == 5.0 and data["frame_id"] == FRAME and data["staircases"] == []
    diag = node.diagnostics()
    values = {kv.key: kv.value for kv in diag.status[0].values}
    assert values["detection failures"] == "2" and values["clouds processed"] == "1"
    assert "boom in the pipeline" in values["last error"]


def test_callback_keeps_only_the_newest_cloud(monkeypatch):
    node = _offline_node(monkeypatch, detect)  # no worker thread: nothing is taken from the slot
    msgs = [to_rospy(np.zeros((3, 3)), None, Header(stamp=rospy.Time(k, 0), frame_id=FRAME)) for k in range(1, 5)]
    for msg in msgs:
        node._on_cloud(msg)
    assert node.stats.received == 4 and node.stats.dropped == 3
    assert node._pending[0] is msgs[-1]


def test_bad_clouds_are_refused_and_logged_once(monkeypatch):
    node = _offline_node(monkeypatch, detect)
    warnings = []
    monkeypatch.setattr(dn.rospy, "logwarn", lambda text, *a, **k: warnings.append(text))
    header = Header(stamp=rospy.Time(7, 0), frame_id=FRAME)
    good = to_rospy(np.zeros((10, 3)), None, header)
    missing = to_rospy(np.zeros((10, 3)), None, header)
    missing.fields = missing.fields[1:]
    empty = to_rospy(np.zeros((0, 3)), None, header)
    nan = to_rospy(np.full((10, 3), np.nan), None, header)
    truncated = to_rospy(np.zeros((10, 3)), None, header)
    truncated.data = truncated.data[:-5]
    for msg in (missing, empty, nan, truncated, missing, truncated, good):  # good: < min_points
        assert node.handle(msg) is False
    assert node.stats.rejected == 7
    assert len(warnings) == 5, warnings
    for reason in ("no 'x' field", "empty cloud", "NaN", "shorter than row_step*height", "min_points"):
        assert sum(reason in w for w in warnings) == 1, (reason, warnings)


# ------------------------------------------------------------------------------ bootstrap

def _bootstrap_script(tmp_path: Path, modules) -> Path:
    script = tmp_path / "scripts" / "probe_runtime"
    script.parent.mkdir(exist_ok=True)
    script.write_text(f"""#!/usr/bin/env python3
import sys
sys.path.insert(0, {str(REPO / "src")!r})
from stair_detector._bootstrap import ensure_runtime
ensure_runtime({tuple(modules)!r}, repo={str(REPO)!r})
import os
print(sys.executable, os.environ.get("STAIR_DETECTOR_BOOTSTRAP_TRIED", "-"), *sys.argv[1:])
""")
    script.chmod(0o755)
    return script


def test_bootstrap_reexecs_into_an_interpreter_with_rospy(tmp_path):
    from stair_detector import _bootstrap

    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", _bootstrap.TRIED_ENV)}
    for python in {"/usr/bin/env", PY}:  # PATH's python3 (often without rospy), and the venv's
        args = [python, "python3"] if python == "/usr/bin/env" else [python]
        script = _bootstrap_script(tmp_path, ("rospy", "numpy"))
        out = subprocess.run([*args, str(script), "__name:=x"], env=env, capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        executable, tried, arg = out.stdout.split()
        assert arg == "__name:=x" and tried == "-"  # argv kept; the marker is gone once imports work
        check = subprocess.run([executable, "-c", "import rospy, numpy"], capture_output=True, timeout=60)
        assert check.returncode == 0


def test_bootstrap_gives_up_with_one_line(tmp_path):
    from stair_detector import _bootstrap

    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", _bootstrap.TRIED_ENV)}
    script = _bootstrap_script(tmp_path, ("json", "no_such_module_for_the_bootstrap_test"))
    out = subprocess.run([PY, str(script)], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot import no_such_module_for_the_bootstrap_test" in lines[0], out.stderr
    assert "/usr/bin/python3" in lines[0]  # it tried the others before giving up


# ------------------------------------------------------------------------------ files

def test_launch_files_and_rostest_parse(tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_PACKAGE_PATH", f"{REPO}:{os.environ.get('ROS_PACKAGE_PATH', '')}".rstrip(":"))
    cfg = config_args(tmp_path)
    for launch_file, args in ((LAUNCH, cfg), (REPLAY, cfg + ["bag:=/nonexistent.bag"]), (ROSTEST, cfg)):
        out = subprocess.run(["roslaunch", "--nodes", str(launch_file), *args], capture_output=True, text=True,
                             timeout=60)
        assert out.returncode == 0, f"{launch_file.name}: {out.stderr}"
        assert "/stair_detector" in out.stdout.split(), out.stdout
    assert os.access(SCRIPT, os.X_OK)


# ------------------------------------------------------------------------------ the live node

def test_node_publishes_staircases_with_the_input_header(ros, tmp_path):
    start_launch, start_probe = ros
    probe = start_probe()
    launch = start_launch(LAUNCH, *config_args(tmp_path))
    connect(probe, launch)
    topics = ("pod", "stube", "staircases", "first_step", "markers")

    for kind_seed in (ASCENDING, DESCENDING):
        frame = sim_frame(*kind_seed)
        truth = frame.truth
        npz = save_cloud(tmp_path / f"{kind_seed[0]}.npz", frame.points, frame.fields)
        got = publish_and_wait(probe, launch, npz, ("pod", "stube", "staircases"))
        stamp = got["stamp"]
        data = got["found"]["staircases"]["json"]
        assert data["staircases"], f"{kind_seed}: no staircase found; truth {truth.to_dict()}; result {data}"
        # ~first_step and ~markers go out before the clouds: they are here by now
        got = probe("wait_for", stamp=stamp, topics=list(topics), timeout=10.0)
        assert got["ok"], got
        found = got["found"]
        for topic in ("pod", "stube", "first_step"):
            assert found[topic]["stamp"] == stamp and found[topic]["frame_id"] == FRAME
        for m in found["markers"]["markers"]:
            assert m["stamp"] == stamp and m["frame_id"] == FRAME
        data = found["staircases"]["json"]
        assert data["frame_id"] == FRAME and data["source"] == "/velodyne_points"
        assert abs(data["stamp"] - (stamp[0] + stamp[1] * 1e-9)) < 1e-6
        assert found["pod"]["points"] > 100
        stair = data["staircases"][0]
        assert_matches_truth(stair, truth)

        stube = found["stube"]
        assert ["step", INT32, 1] in stube["fields"] and stube["points"] > 0
        # step k is riser k and the tread above it: going down, step 1's tread is the landing (pod)
        first_in_stube = 1 if stair["direction"] == "up" else 2
        assert first_in_stube in stube["steps"] and min(stube["steps"]) >= 1
        assert max(stube["steps"]) <= stair["steps"]

        pose = found["first_step"]
        # the pose sits exactly on the published first nosing ...
        published = (np.array(stair["first_nosing_left"]) + np.array(stair["first_nosing_right"])) / 2
        assert np.linalg.norm(np.array(pose["position"]) - published) < 1e-3, (pose["position"], published)
        # ... which is near the true one: a flight seen from above shows its landing edge only as
        # the last ring arcs before the drop, so there the tolerance is wider (bench: descending)
        centre = (np.array(truth.first_nosing_left) + np.array(truth.first_nosing_right)) / 2
        tolerance_m = 0.15 if truth.direction == "up" else 0.3
        assert np.linalg.norm(np.array(pose["position"]) - centre) < tolerance_m, (pose["position"], centre)
        axes = quat_axes(pose["orientation"])
        travel = np.array(truth.climb_direction) * (1 if truth.direction == "up" else -1)
        assert angle_deg(axes[:, 0], travel) < 10.0
        assert angle_deg(axes[:, 2], truth.up) < 3.0

        shapes = {(m["ns"], m["type"]) for m in found["markers"]["markers"] if m["action"] == 0}
        assert {("outline", 4), ("nosings", 5), ("label", 9)} <= shapes
        label = next(m["text"] for m in found["markers"]["markers"] if m["ns"] == "label")
        for word in ("steps", "width", "slope", "rise", "run"):
            assert word in label

    # The flight is gone: DELETEALL once, no pose; a second empty cloud publishes no markers.
    frame = sim_frame(*NO_STAIRS)
    npz = save_cloud(tmp_path / "room.npz", frame.points, frame.fields)
    got = publish_and_wait(probe, launch, npz, ("staircases", "markers"))
    assert got["found"]["staircases"]["json"]["staircases"] == []
    assert [m["action"] for m in got["found"]["markers"]["markers"]] == [3]
    again = publish_and_wait(probe, launch, npz, ("staircases", "pod"))
    markers = probe("markers")["markers"]
    assert not any(m["stamp"] == again["stamp"] for m in markers)
    assert sum(m["markers"][0]["action"] == 3 for m in markers if m["markers"]) == 1
    assert launch.proc.poll() is None


def test_node_survives_bad_clouds(ros, tmp_path):
    start_launch, start_probe = ros
    probe = start_probe()
    launch = start_launch(LAUNCH, *config_args(tmp_path))
    connect(probe, launch)
    frame = sim_frame(*ASCENDING)
    npz = save_cloud(tmp_path / "good.npz", frame.points, frame.fields)

    refused = 0
    for mode in ("missing_x", "empty", "nan", "truncated", "missing_x"):
        assert probe("publish", npz=npz, frame=FRAME, mode=mode)["ok"]
        refused += 1
        # The node publishes nothing for a refused cloud: its diagnostics count it.
        diag = probe("wait_diag", key="clouds refused", min=refused, timeout=20.0)
        assert diag["ok"], f"{mode}: {diag}\n{launch.output()[-3000:]}"
        assert launch.proc.poll() is None
        got = publish_and_wait(probe, launch, npz, ("staircases",))
        data = got["found"]["staircases"]["json"]
        assert data["staircases"], f"after a {mode} cloud: no staircase"
        assert_matches_truth(data["staircases"][0], frame.truth)

    warnings = [r["msg"] for r in probe("rosout")["rosout"] if r["level"] == 4]  # rosgraph_msgs/Log.WARN
    for reason in ("no 'x' field", "empty cloud", "NaN", "shorter than row_step*height"):
        assert sum(reason in w for w in warnings) == 1, (reason, warnings)
    diag = probe("wait_diag", key="clouds processed", min=5, timeout=5.0)["diag"]
    assert diag["values"]["clouds refused"] == "5"
    assert "no 'x' field" in diag["values"]["last error"] or "row_step" in diag["values"]["last error"]


def test_gravity_from_tf_and_fallback(ros, tmp_path):
    start_launch, start_probe = ros
    probe = start_probe()
    launch = start_launch(LAUNCH, *config_args(tmp_path), "gravity_frame:=base_footprint")
    connect(probe, launch)
    # The lidar is mounted pitched 15 deg nose-down: tf base_footprint -> velodyne holds the rotation.
    a = math.radians(15)
    q = (0.0, math.sin(a / 2), 0.0, math.cos(a / 2))
    r = quat_to_matrix(q)  # p_base = r p_cloud
    frame = sim_frame(*ASCENDING)
    # Level the simulated cloud exactly (its sensor has a small random tilt), then pitch it: rows
    # r^T L p, so that tf's gravity is the truth.
    level = rotation_between(frame.truth.up, [0.0, 0.0, 1.0])
    points = frame.points @ level.T @ r
    npz = save_cloud(tmp_path / "pitched.npz", points, frame.fields)
    expected_up = r.T @ np.array([0.0, 0.0, 1.0])

    got = publish_and_wait(probe, launch, npz, ("staircases",))  # no tf yet: estimated, with a warning
    assert any("no tf" in rec["msg"] and "base_footprint" in rec["msg"] for rec in probe("rosout")["rosout"])
    estimated_up = got["found"]["staircases"]["json"]["up"]

    assert probe("static_tf", parent="base_footprint", child=FRAME, quaternion_xyzw=list(q),
                 translation=[0.0, 0.0, 0.8])["ok"]
    time.sleep(0.5)
    got = publish_and_wait(probe, launch, npz, ("staircases",))
    data = got["found"]["staircases"]["json"]
    assert angle_deg(data["up"], expected_up) < 3.0, (data["up"], expected_up.tolist(), estimated_up)
    assert data["staircases"]
    assert_matches_truth(data["staircases"][0], frame.truth)


def test_sensor_height_from_tf_finds_a_flight_down_from_an_unseen_landing(ros, tmp_path):
    # A lidar on a landing it does not see (simulated scene 22031: 0.97 m over it, its lowest beam
    # meets the ground 1.6 m out, past the landing's edge): tf's base_footprint -> velodyne gives
    # the height over the floor the robot stands on (core: test_known_sensor_height_*)
    start_launch, start_probe = ros
    probe = start_probe()
    launch = start_launch(LAUNCH, *config_args(tmp_path), "gravity_frame:=base_footprint",
                          "floor_frame:=base_footprint")
    connect(probe, launch)
    frame = sim_frame("descending", 22031)
    height = float(frame.truth.floor_plane[3])
    level = rotation_between(frame.truth.up, [0.0, 0.0, 1.0])  # the mount's rotation is the identity
    npz = save_cloud(tmp_path / "landing.npz", frame.points @ level.T, frame.fields)

    publish_and_wait(probe, launch, npz, ("staircases",))  # no tf yet: warned, as configured
    assert any("no tf" in rec["msg"] and "~floor_frame" in rec["msg"] for rec in probe("rosout")["rosout"])

    assert probe("static_tf", parent="base_footprint", child=FRAME, quaternion_xyzw=[0.0, 0.0, 0.0, 1.0],
                 translation=[0.0, 0.0, height])["ok"]
    time.sleep(0.5)
    data = publish_and_wait(probe, launch, npz, ("staircases",))["found"]["staircases"]["json"]
    assert data["floor"]["plane"][3] == pytest.approx(height, abs=0.03)
    assert data["staircases"], data
    assert_matches_truth(data["staircases"][0], frame.truth)


def test_bad_parameter_is_fatal(ros_master, tmp_path):
    # Run the script as a user would, with the test's PATH (whose python3 may lack rospy): the
    # bootstrap finds the venv.
    env = {k: v for k, v in os.environ.items() if k != "VIRTUAL_ENV"}
    out = subprocess.run([str(SCRIPT), "__name:=stair_detector", "_stairs/rise_min_m:=5.0"], env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1, out.stderr
    assert "~stairs/rise_min_m" in out.stderr and "out of range" in out.stderr, out.stderr

    out = subprocess.run([str(SCRIPT), "__name:=other_detector", "_gravity_timeout_s:=-2"], env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1 and "~gravity_timeout_s" in out.stderr, out.stderr

    # Through the launch file: an unknown key in the YAML loaded into the node's namespace.
    launch = roslaunch(tmp_path, LAUNCH, *config_args(tmp_path, "stairs:\n  rise_min_mm: 0.1\n"),
                       "node_name:=yaml_detector")
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and "process has died" not in launch.output():
            time.sleep(0.2)
        text = launch.output()
        assert "process has died" in text and "exit code 1" in text, text[-3000:]
        assert "~stairs/rise_min_mm" in text, text[-3000:]
    finally:
        launch.stop()


def test_replay_bag_gives_the_staircase(ros, tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    start_launch, start_probe = ros
    typestore = get_typestore(Stores.ROS1_NOETIC)
    spec = random_scene(*ASCENDING, "hdl32e")
    bag = tmp_path / "stairs.bag"
    t0 = 1_600_000_000
    clouds = {}
    with Writer(bag) as writer:
        conn = writer.add_connection("/velodyne_points", "sensor_msgs/msg/PointCloud2", typestore=typestore)
        for k in range(3):
            frame = simulate(spec, "hdl32e", seed=100 + k)  # same staircase, new noise each frame
            stamp = (t0 + k, 0)  # 1 s apart: room for a detection per frame
            msg = to_rosbags(frame.points, frame.fields, FRAME, *stamp)
            writer.write(conn, (t0 + k) * 10 ** 9, typestore.serialize_ros1(msg, msg.__msgtype__))
            clouds[stamp] = decode(msg).xyz  # exactly what the node will see (float32 points)
        truth = frame.truth

    probe = start_probe()
    launch = start_launch(REPLAY, *config_args(tmp_path), f"bag:={bag}")
    received = {}
    for stamp in clouds:  # the first waits for the node to start; the others come 1 s apart
        got = wait_for(probe, launch, stamp, ["staircases"], ANSWER_TIMEOUT_S if not received else 20.0)
        if got["ok"]:
            received[stamp] = got["found"]["staircases"]["json"]
    assert len(received) >= 2, f"replayed {len(received)} of 3 frames\n{launch.output()[-3000:]}"

    config = load_config(str(DEFAULT_CFG) if DEFAULT_CFG.is_file() else None)
    for stamp, data in received.items():
        assert data["frame_id"] == FRAME and data["source"] == "/velodyne_points"
        direct = detect(clouds[stamp], config)
        assert len(data["staircases"]) == len(direct.staircases)
        assert data["staircases"], "no staircase replayed"
        mine, ref = data["staircases"][0], direct.staircases[0]
        assert mine["direction"] == ref.direction and abs(mine["steps"] - ref.steps) <= STEPS_TOL
        assert abs(mine["rise_m"] - ref.rise_m) <= RISE_TOL_M / 2
        assert abs(mine["run_m"] - ref.run_m) <= RUN_TOL_M / 2
        assert abs(mine["width_m"] - ref.width_m) <= WIDTH_TOL_M / 2
        assert_matches_truth(mine, truth)


def test_replayed_tf_bag_gives_what_offline_analyze_gives(ros, tmp_path):
    # The same recording (the sensor mounted pitched and rolled, with the robot's tf) replayed
    # through the node with ~gravity_frame and ~floor_frame, and analysed offline with
    # --gravity-frame and --floor-frame: the two take gravity and the sensor height from the same
    # transforms, so they report the same up and the same staircases
    from dataclasses import replace

    from stair_detector.io.analyze import analyze_bag
    from stair_detector.io.recording import sample_scene, write_simulated_bag

    start_launch, start_probe = ros
    recorded_bag = tmp_path / "tf.bag"
    spec = replace(sample_scene(0), sensor_pitch_deg=6.0, sensor_roll_deg=-3.0)
    recorded = write_simulated_bag(recorded_bag, seed=0, n_frames=3, spec=spec, rate_hz=1.0, tf=True)
    # a mount calibrated 3 deg off: both take gravity from tf as it is, where an estimate would not
    bag = tmp_path / "miscalibrated.bag"
    miscalibrate_mount(recorded_bag, bag, roll_deg=3.0)
    config = load_config(str(DEFAULT_CFG) if DEFAULT_CFG.is_file() else None)
    analyze_bag(bag, tmp_path / "offline", config=config, gravity_frame="base_footprint",
                floor_frame="base_footprint", progress=False, report=False)
    offline = [json.loads(line) for line in (tmp_path / "offline" / "frames.jsonl").read_text().splitlines()]
    assert all(rec["priors"]["gravity_from"] == "tf" for rec in offline)

    probe = start_probe()
    launch = start_launch(REPLAY, *config_args(tmp_path), f"bag:={bag}", "gravity_frame:=base_footprint",
                          "floor_frame:=base_footprint", "topics:=/velodyne_points /tf /tf_static")
    compared = 0
    for frame, rec in zip(recorded["frames"], offline):
        stamp = divmod(int(round(frame["stamp"] * 1e9)), 1_000_000_000)
        got = wait_for(probe, launch, stamp, ["staircases"], ANSWER_TIMEOUT_S if not compared else 20.0)
        if not got["ok"]:
            continue
        live = got["found"]["staircases"]["json"]
        assert live["up"] == pytest.approx(rec["up"], abs=1e-4)
        assert angle_deg(live["up"], frame["up"]) == pytest.approx(3.0, abs=0.05)  # the mount's up, not an estimate
        assert len(live["staircases"]) == len(rec["staircases"]) == 1
        mine, ref = live["staircases"][0], rec["staircases"][0]
        assert mine["steps"] == ref["steps"] and mine["direction"] == ref["direction"]
        for key in ("rise_m", "run_m", "width_m", "height_m"):
            assert mine[key] == pytest.approx(ref[key], abs=1e-3), key
        compared += 1
    assert compared >= 2, f"compared {compared} of 3 frames\n{launch.output()[-3000:]}"
