"""`stair-detector analyze` and `stair-detector demo`: outputs, exit codes, one-line errors, Ctrl-C."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "io"))
from bag_helpers import (staircase_cloud, truncate, write_cloud_bag, write_string_bag)  # noqa: E402
from stair_detector.cli import main  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    return write_cloud_bag(tmp / "stairs.bag", [staircase_cloud(shift_x=0.05 * i, seed=i) for i in range(3)])


def _one_line_error(err: str, *needles: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("stair-detector: error: ")
    for needle in needles:
        assert needle in lines[0]


def _lines(path: Path) -> list:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_analyze_writes_the_outputs(small_bag, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["analyze", str(small_bag), "--out", str(out), "--quiet"]) == 0
    stdout = capsys.readouterr().out
    assert "stairs.bag: 3 frames of /velodyne_points (0 with errors)" in stdout
    assert "staircase up seen in 3 frames" in stdout and str(out) in stdout
    for name in ("frames.jsonl", "frames.csv", "summary.json", "report.png"):
        assert (out / name).is_file(), name
    assert len(_lines(out / "frames.jsonl")) == 3
    st = json.loads((out / "summary.json").read_text())["staircase"]
    assert st["parameters"]["rise_m"]["median"] == pytest.approx(0.17, abs=0.015)


def test_analyze_options_reach_the_analysis(small_bag, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["analyze", str(small_bag), "--out", str(out), "--quiet", "--every", "2", "--up", "0,0,2",
                 "--method", "default", "--start", "0", "--end", "10"]) == 0
    records = _lines(out / "frames.jsonl")
    assert [r["frame_index"] for r in records] == [0, 2]
    assert all(r["up"] == pytest.approx([0, 0, 1], abs=1e-3) for r in records)
    assert json.loads((out / "summary.json").read_text())["up"] == [0.0, 0.0, 1.0]


def test_default_out_dir_is_out_bag_name(small_bag, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["analyze", str(small_bag), "--quiet", "--end", "0.05"]) == 0
    assert len(_lines(tmp_path / "out" / "stairs" / "frames.jsonl")) == 1


def test_several_bags_one_directory_each_and_a_bad_one_does_not_stop_the_others(small_bag, tmp_path, capsys):
    (tmp_path / "junk.bag").write_text("not a bag\n")
    code = main(["analyze", str(tmp_path / "junk.bag"), str(small_bag), "--out", str(tmp_path / "all"), "--quiet",
                 "--end", "0.05"])
    assert code == 2
    captured = capsys.readouterr()
    _one_line_error(captured.err, "junk.bag", "not a ROS 1 bag")
    assert (tmp_path / "all" / "stairs" / "frames.jsonl").is_file()


def test_bag_without_cloud_topic_lists_its_topics(tmp_path, capsys):
    bag = write_string_bag(tmp_path / "talk.bag")
    assert main(["analyze", str(bag), "--quiet", "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys.readouterr().err, "talk.bag", "no sensor_msgs/PointCloud2", "/chatter (std_msgs/String")


def test_several_cloud_topics_need_topic(tmp_path, capsys):
    bag = write_cloud_bag(tmp_path / "two.bag", [staircase_cloud()], extra_cloud_topics=["/front/points"])
    assert main(["analyze", str(bag), "--quiet", "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys.readouterr().err, "--topic", "/front/points", "/velodyne_points")
    assert main(["analyze", str(bag), "--quiet", "--out", str(tmp_path / "o"), "--topic", "/front/points"]) == 0
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["topic"] == "/front/points"


@pytest.mark.parametrize("name, content, needle", [
    ("missing.bag", None, "no such file"),
    ("notes.bag", b"just some text\n", "not a ROS 1 bag"),
    ("empty.bag", b"", "empty file"),
])
def test_missing_or_not_a_bag_is_one_line_exit_2(tmp_path, capsys, name, content, needle):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    assert main(["analyze", str(path), "--quiet", "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys.readouterr().err, name, needle)


def test_truncated_bag_exit_2_keeps_the_frames_read(tmp_path, capsys):
    full = write_cloud_bag(tmp_path / "full.bag", [staircase_cloud(seed=i) for i in range(5)], chunk_bytes=200_000)
    cut = truncate(full, tmp_path / "cut.bag", 0.6)
    out = tmp_path / "o"
    assert main(["analyze", str(cut), "--quiet", "--out", str(out)]) == 2
    _one_line_error(capsys.readouterr().err, "cut.bag", "cut short", str(out))
    records = _lines(out / "frames.jsonl")
    assert 1 <= len(records) < 5
    assert json.loads((out / "summary.json").read_text())["frames"]["processed"] == len(records)


def test_bad_arguments_are_usage_errors(small_bag, capsys):
    for argv in (["--every", "0"], ["--jobs", "-1"], ["--up", "0,0,0"], ["--start", "-1"]):
        with pytest.raises(SystemExit) as exc:
            main(["analyze", str(small_bag), *argv])
        assert exc.value.code == 2
    assert main(["analyze", str(small_bag), "--start", "2", "--end", "1"]) == 2
    assert "--end 1.0 is before --start 2.0" in capsys.readouterr().err


def test_write_bag_is_read_by_debian_rosbag(small_bag, tmp_path, capsys):
    result = tmp_path / "result.bag"
    assert main(["analyze", str(small_bag), "--quiet", "--out", str(tmp_path / "o"), "--write-bag",
                 str(result)]) == 0
    assert f"result bag: {result}" in capsys.readouterr().out
    info = subprocess.run(["rosbag", "info", str(result)], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    for topic in ("/pod", "/stube", "/stair_detector/staircases"):
        assert topic in info.stdout
    rosbag = pytest.importorskip("rosbag")
    with rosbag.Bag(str(result)) as bag:
        texts = [json.loads(m.data) for _, m, _ in bag.read_messages(topics=["/stair_detector/staircases"])]
    assert texts == _lines(tmp_path / "o" / "frames.jsonl")


_SLOW_MAIN = """
import signal, sys, time
# Ctrl-C raises KeyboardInterrupt even when the test runs under a shell that started it in the
# background: such a shell ignores SIGINT, and Python keeps an inherited SIG_IGN
signal.signal(signal.SIGINT, signal.default_int_handler)
import stair_detector.detect as d
_detect = d.detect
def slow(*args, **kwargs):  # long enough frames to interrupt in the middle of the bag
    time.sleep(0.4)
    return _detect(*args, **kwargs)
d.detect = slow
from stair_detector.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_ctrl_c_leaves_a_valid_frames_jsonl(tmp_path):
    frames = 30
    bag = write_cloud_bag(tmp_path / "long.bag", [staircase_cloud(spacing=0.08, seed=i) for i in range(frames)])
    out = tmp_path / "o"
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    proc = subprocess.Popen([sys.executable, "-c", _SLOW_MAIN, "analyze", str(bag), "--out", str(out), "--quiet",
                             "--write-bag", str(tmp_path / "r.bag")],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            jsonl = out / "frames.jsonl"
            if jsonl.is_file() and len(jsonl.read_text().splitlines()) >= 2:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted" in err
    records = _lines(out / "frames.jsonl")  # every line is whole JSON
    assert 2 <= len(records) < frames
    assert [r["frame_index"] for r in records] == list(range(len(records)))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["frames"]["processed"] == len(records)
    info = subprocess.run(["rosbag", "info", str(tmp_path / "r.bag")], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr  # the result bag was closed properly


def test_demo_simulates_analyses_and_compares(tmp_path, capsys):
    work = tmp_path / "demo"
    assert main(["demo", "--dir", str(work), "--frames", "2", "--jobs", "1", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert (work / "sample.bag").is_file() and (work / "sample.bag.truth.json").is_file()
    assert "writing the sample recording" in out
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.strip()}
    assert rows["rise"][2] != "-" and float(rows["rise"][4]) == pytest.approx(0.17)
    assert float(rows["rise"][2]) == pytest.approx(0.17, abs=0.02)
    assert float(rows["width"][4]) == pytest.approx(1.2)
    assert f"report:  {work / 'sample' / 'report.png'}" in out
    assert (work / "sample" / "report.png").read_bytes()[:4] == b"\x89PNG"


def test_tf_frame_options_reach_the_analysis_and_a_missing_frame_is_one_line(tmp_path, capsys):
    from stair_detector.io.recording import write_simulated_bag
    bag = tmp_path / "tf.bag"
    write_simulated_bag(bag, seed=0, n_frames=1, tf=True)
    out = tmp_path / "out"
    assert main(["analyze", str(bag), "--out", str(out), "--quiet", "--gravity-frame", "base_footprint",
                 "--floor-frame", "base_footprint"]) == 0
    (record,) = _lines(out / "frames.jsonl")
    assert record["priors"] == {"gravity_from": "tf", "sensor_height_m": 0.8}
    capsys.readouterr()
    assert main(["analyze", str(bag), "--out", str(out), "--quiet", "--floor-frame", "base_link"]) == 2
    _one_line_error(capsys.readouterr().err, "tf.bag", "floor_frame 'base_link'", "base_footprint, odom, velodyne")
    assert main(["analyze", str(bag), "--out", str(out), "--quiet", "--up", "0,0,1", "--gravity-frame", "odom"]) == 2
    _one_line_error(capsys.readouterr().err, "--up or --gravity-frame, not both")
