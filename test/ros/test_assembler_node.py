"""The tilting-laser assembler node: the dynamic laser_assembler service type in-process, then the
real nodes against a real master (`ros_master`): a simulated recording's scans and tf go in, its
sweeps come out on `input` (point to point against the simulator's direct cloud) and the
detector finds the staircase; bad input (missing tf, wrong ranges length, no return, time
jumping backwards, no ~fixed_frame); the simulated live laser under tilt_laser.launch.

The ROS side (publishing, listening, calling the service) runs in `assembler_probe.py`, one
subprocess per test: rospy binds a process to one master, and every test has its own.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rospy = pytest.importorskip("rospy", reason="Debian's rospy is needed: run `make setup`")

from stair_detector.config import Config  # noqa: E402
from stair_detector.io.config_file import dump_config  # noqa: E402
from stair_detector.io.tilt_recording import load_truth_points, write_tilt_bag  # noqa: E402
from stair_detector.ros import assembler_node as an  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from processes import Probe, Proc  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
PROBE = HERE / "assembler_probe.py"
LAUNCH = REPO / "launch" / "tilt_laser.launch"
SCRIPT = REPO / "scripts" / "tilt_scan_assembler_node"
DEFAULT_CFG = REPO / "cfg" / "stair_detector.yaml"
PY = sys.executable

POINT_TOL_M = 1e-4  # float32 coordinates and tf interpolation; the URG's noise is 1 cm
RISE_TOL_M, RUN_TOL_M, WIDTH_TOL_M, STEPS_TOL = 0.02, 0.03, 0.10, 1
DETECT_TIMEOUT_S = 60.0  # one sweep, detection included, on a busy 2-core machine


# ------------------------------------------------------------------------------------ helpers



@pytest.fixture
def ros(ros_master, tmp_path):
    """start(args, name) for processes, probe(*args); all stopped after the test."""
    started = []

    def start(args, name):
        p = Proc(list(args), tmp_path / f"{name}.log")
        started.append(p)
        return p

    def probe(*args):
        p = Probe(PROBE, list(args), tmp_path / "probe.log")
        started.append(p)
        return p

    yield start, probe
    for p in reversed(started):
        p.stop()


def config_args(tmp_path: Path) -> list:
    """The package's cfg/stair_detector.yaml when it exists, else the defaults dumped."""
    if DEFAULT_CFG.is_file():
        return []
    path = tmp_path / "defaults.yaml"
    path.write_text(dump_config(Config()))
    return [f"config:={path}"]


def connect(probe: Probe, proc: Proc) -> None:
    ready = probe("wait_connected", timeout=60.0)
    assert ready["ok"], f"assembler not connected: {ready}\n--- log:\n{proc.output()[-3000:]}"


def warnings_of(probe: Probe, node: str) -> list:
    return [r["msg"] for r in probe("rosout", node=node)["rosout"] if r["level"] >= 4]  # WARN and above


# ------------------------------------------------------------------------------------ in-process

def test_assemble_scans2_is_laser_assemblers_type():
    srv = an.assemble_scans2_class()
    assert srv._type == "laser_assembler/AssembleScans2"
    # laser_assembler's generated code: service, request and response md5sums
    assert srv._md5sum == an.ASSEMBLE_SCANS2_MD5 == "3070b06ce843fd597804874f2df366a3"
    assert srv._request_class._md5sum == "b341004f74e15bf5e1b2053a9183bdc7"
    assert srv._response_class._md5sum == "96cec5374164b3b3d1d7ef5d7628a7ed"
    req = srv._request_class(begin=rospy.Time(5, 1), end=rospy.Time(7, 2))
    from io import BytesIO
    buf = BytesIO()
    req.serialize(buf)
    assert len(buf.getvalue()) == 16
    back = srv._request_class().deserialize(buf.getvalue())
    assert back.begin == rospy.Time(5, 1) and back.end == rospy.Time(7, 2)
    from sensor_msgs.msg import PointCloud2
    assert isinstance(srv._response_class().cloud, PointCloud2)


def test_transform_matrix():
    from geometry_msgs.msg import TransformStamped
    ts = TransformStamped()
    ts.transform.translation.x, ts.transform.translation.z = 1.0, 2.0
    ts.transform.rotation.z, ts.transform.rotation.w = np.sin(0.25), np.cos(0.25)  # 0.5 rad about z
    m = an.transform_matrix(ts)
    np.testing.assert_allclose(m[:3, 3], [1.0, 0.0, 2.0])
    np.testing.assert_allclose(m[:2, :2], [[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]], atol=1e-12)


def test_launch_file_parses(tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_PACKAGE_PATH", f"{REPO}:{os.environ.get('ROS_PACKAGE_PATH', '')}".rstrip(":"))
    monkeypatch.setenv("ROS_HOME", str(tmp_path))
    cases = {(): {"/tilt_scan_assembler", "/stair_detector"},
             ("sim:=true",): {"/sim_tilt_laser", "/tilt_scan_assembler", "/stair_detector"},
             ("sim:=true", "detector:=false", "rviz:=true"): {"/sim_tilt_laser", "/tilt_scan_assembler",
                                                             "/tilt_laser_rviz"}}
    for args, nodes in cases.items():
        out = subprocess.run(["roslaunch", "--nodes", str(LAUNCH), *args, *config_args(tmp_path)],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        assert set(out.stdout.split()) == nodes, (args, out.stdout)


# ------------------------------------------------------------------------------------ live

def test_recording_in_sweeps_out_and_staircase_found(ros, tmp_path):
    start, probe = ros
    bag = tmp_path / "tilt.bag"
    truth = write_tilt_bag(bag, seed=0, sweeps=2)
    direct = load_truth_points(bag)
    launch = start(["roslaunch", str(LAUNCH), "fixed_frame:=base_link", "cloud:=/input", *config_args(tmp_path)],
                   "roslaunch")
    p = probe("--cloud", "/input", "--detector", "/stair_detector")
    connect(p, launch)
    played = p("play", bag=str(bag), rate=5.0, timeout=60.0)
    assert played["ok"] and played["counts"]["/scan"] == 300, played

    # sweep 1 is complete when sweep 2 turns: one cloud on `input`, in base_link, stamped with
    # its last scan, the simulator's direct cloud point for point
    got = p("clouds", count=1, timeout=20.0, save=str(tmp_path))
    assert got["ok"], f"{got}\n--- roslaunch:\n{launch.output()[-3000:]}"
    cloud = got["clouds"][0]
    assert cloud["frame_id"] == "base_link" and cloud["fields"] == ["x", "y", "z"]
    assert abs(cloud["stamp"][0] + cloud["stamp"][1] * 1e-9 - truth["sweeps"][0]["end_s"]) < 1e-6
    xyz = np.load(cloud["path"])
    assert xyz.shape == direct["sweep_0"].shape
    assert np.abs(xyz - direct["sweep_0"]).max() < POINT_TOL_M

    # sweep 2 never turns: ask the rolling buffer for its time window, as laser_assembler clients do.
    # The play command returns once the bag is published; on a loaded machine the node may still be
    # taking in its last scans (one fresh-clone run got 94,190 of 94,873 points), so the window is
    # asked again until it holds the whole sweep or 10 s pass
    s2 = truth["sweeps"][1]
    deadline = time.monotonic() + 10.0
    while True:
        window = p("assemble", begin=s2["start_s"], end=s2["end_s"], save=str(tmp_path / "window.npy"))
        assert window["ok"] and window["md5"] == an.ASSEMBLE_SCANS2_MD5, window
        xyz2 = np.load(window["path"])
        if xyz2.shape == direct["sweep_1"].shape or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert window["frame_id"] == "base_link"
    assert xyz2.shape == direct["sweep_1"].shape
    assert np.abs(xyz2 - direct["sweep_1"]).max() < POINT_TOL_M

    # the detector (same launch file) measured the staircase in that sweep
    res = p("staircases", count=1, timeout=DETECT_TIMEOUT_S)
    assert res["ok"], f"no result on /stair_detector/staircases\n--- roslaunch:\n{launch.output()[-4000:]}"
    result = res["results"][0]
    assert result["frame_id"] == "base_link"
    assert abs(result["stamp"] - truth["sweeps"][0]["end_s"]) < 1e-5
    t = truth["truth"]
    assert result["staircases"], f"no staircase found in the assembled sweep: {result}"
    stair = result["staircases"][0]
    assert stair["direction"] == t["direction"]
    assert abs(stair["rise_m"] - t["rise_m"]) <= RISE_TOL_M, (stair["rise_m"], t["rise_m"])
    assert abs(stair["run_m"] - t["run_m"]) <= RUN_TOL_M, (stair["run_m"], t["run_m"])
    assert abs(stair["width_m"] - t["width_m"]) <= WIDTH_TOL_M, (stair["width_m"], t["width_m"])
    assert abs(stair["steps"] - t["steps_visible"]) <= STEPS_TOL, (stair["steps"], t["steps_visible"])


def test_bad_input_is_held_rejected_or_reset(ros, tmp_path):
    start, probe = ros
    node = start([PY, str(SCRIPT), "_fixed_frame:=base_link", "_tf_cache_time_secs:=1.5", "__name:=asm"], "asm")
    p = probe("--cloud", "/input")
    connect(p, node)
    t0 = 500.0
    # a scan whose transform comes 0.5 s late is held, then assembled (not dropped)
    assert p("scan", stamp=t0, value=2.0)["ok"]
    time.sleep(0.5)
    p("tf", stamp=t0 - 0.05, tilt_deg=0.0)
    p("tf", stamp=t0 + 0.05, tilt_deg=1.0)
    # no return at all and a wrong ranges length: no point, and rejected with the reason
    p("scan", stamp=t0 + 0.01, value="inf")
    p("scan", stamp=t0 + 0.02, value="nan")
    p("scan", stamp=t0 + 0.03, beams=600)
    time.sleep(1.0)
    w = p("assemble", begin=t0 - 1.0, end=t0 + 1.0, save=str(tmp_path / "w0.npy"))
    assert w["ok"] and w["points"] == 683, w  # the held scan's 683 points; nothing from the others
    xyz = np.load(w["path"])
    np.testing.assert_allclose(np.linalg.norm(xyz - [0.0, 0.0, 0.1], axis=1), 2.0, atol=1e-5)
    # a scan whose transform never comes is dropped after the cache time, with a warning
    p("scan", stamp=t0 + 0.5, value=2.0)
    time.sleep(2.5)
    w = p("assemble", begin=t0 - 1.0, end=t0 + 1.0, save=str(tmp_path / "w1.npy"))
    assert w["points"] == 683, w
    # time jumping backwards (a bag loop): reset, with a warning; the loop's tf is used
    p("scan", stamp=t0 - 100.0, value=3.0)
    time.sleep(0.3)
    p("tf", stamp=t0 - 100.05, tilt_deg=0.0)
    p("tf", stamp=t0 - 99.95, tilt_deg=1.0)
    time.sleep(1.0)
    w = p("assemble", begin=0.0, end=t0 + 1.0, save=str(tmp_path / "w2.npy"))
    assert w["points"] == 683, w  # only the scan after the jump is left in the buffer
    np.testing.assert_allclose(np.linalg.norm(np.load(w["path"]) - [0.0, 0.0, 0.1], axis=1), 3.0, atol=1e-5)
    assert node.proc.poll() is None, node.output()
    warned = "\n".join(warnings_of(p, "/asm"))
    assert "600 ranges" in warned and "683 beams" in warned, warned
    assert "no transform 'laser' -> 'base_link'" in warned, warned
    assert "time jumped backwards" in warned, warned


def test_missing_fixed_frame_is_fatal(ros_master, tmp_path):
    log = tmp_path / "asm.log"
    with open(log, "w") as fh:
        proc = subprocess.run([PY, str(SCRIPT), "__name:=asm"], stdout=fh, stderr=subprocess.STDOUT, timeout=60,
                              env=dict(os.environ))
    assert proc.returncode != 0
    assert "fixed_frame" in log.read_text() and "required" in log.read_text()


def test_simulated_tilting_laser_under_the_launch_file(ros, tmp_path):
    start, probe = ros
    launch = start(["roslaunch", str(LAUNCH), "sim:=true", "detector:=false", "scans_per_sweep:=15", "seed:=2",
                    "cloud:=/tilt_cloud"], "roslaunch")
    p = probe("--cloud", "/tilt_cloud")
    got = p("clouds", count=2, timeout=40.0, save=str(tmp_path))
    assert got["ok"], f"{got}\n--- roslaunch:\n{launch.output()[-3000:]}"
    for cloud in got["clouds"][:2]:
        assert cloud["frame_id"] == "base_link"
        xyz = np.load(cloud["path"])
        # a sweep of 14-15 scans of up to 683 returns, inside the URG's 5.6 m around the laser
        assert 3000 < len(xyz) <= 15 * 683
        assert np.linalg.norm(xyz - [0.0, 0.0, 0.1], axis=1).max() < 5.7
    (a, b) = got["clouds"][:2]
    assert (b["stamp"][0] + b["stamp"][1] * 1e-9) - (a["stamp"][0] + a["stamp"][1] * 1e-9) == \
        pytest.approx(1.5, abs=0.35)  # 15 scans at 10 Hz per sweep
