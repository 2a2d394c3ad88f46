"""`stair-detector detect` and `config`: JSON per cloud on stdout, one readable line per bad input."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from stair_detector.config import Config, config_from_dict
from stair_detector.io.files import read_cloud, write_pcd
from stair_detector.simulate import random_scene, simulate


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "stair_detector", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


@pytest.fixture(scope="module")
def scene_pcd(tmp_path_factory):
    frame = simulate(random_scene("ascending", 4, "hdl32e"), "hdl32e")
    path = tmp_path_factory.mktemp("scene") / "scene.pcd"
    write_pcd(str(path), frame.points, frame.fields)
    return path, frame.truth


def test_detect_prints_the_contract_and_writes_clouds(scene_pcd, tmp_path):
    path, truth = scene_pcd
    out = run_cli("detect", str(path), "--write-clouds", str(tmp_path / "clouds"))
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1
    data = json.loads(lines[0])
    assert data["source"] == str(path) and data["points_in"] > 10000
    stair = data["staircases"][0]
    assert stair["direction"] == "up" and abs(stair["rise_m"] - truth.rise_m) < 0.012
    pod = read_cloud(str(tmp_path / "clouds" / "scene_pod.pcd"))
    stube = read_cloud(str(tmp_path / "clouds" / "scene_stube.pcd"))
    assert len(pod.xyz) == data["floor"]["points"] and len(stube.xyz) > 0
    assert set(np.unique(stube.extra["step"])) <= set(range(1, stair["steps"] + 1))


def test_bad_files_give_one_line_each_and_the_rest_is_processed(scene_pcd, tmp_path):
    path, _ = scene_pcd
    empty = tmp_path / "empty.npy"
    np.save(empty, np.empty((0, 3)))
    nan = tmp_path / "nan.npy"
    np.save(nan, np.full((500, 3), np.nan))
    garbage = tmp_path / "garbage.pcd"
    garbage.write_text("not a pcd at all\n")
    wrong = tmp_path / "cloud.docx"
    wrong.write_text("x")
    out = run_cli("detect", str(tmp_path / "missing.pcd"), str(empty), str(path), str(nan), str(garbage), str(wrong))
    assert out.returncode == 2
    assert len(out.stdout.strip().splitlines()) == 1  # the good cloud still gave its result
    errors = [line for line in out.stderr.splitlines() if line.startswith("stair-detector: error:")]
    assert len(errors) == 5, out.stderr
    for name in ("missing.pcd", "empty.npy", "nan.npy", "garbage.pcd", "cloud.docx"):
        assert any(name in line for line in errors), (name, errors)
    assert "Traceback" not in out.stderr


def test_no_staircase_is_exit_0(tmp_path):
    frame = simulate(random_scene("room", 1, "hdl32e"), "hdl32e")
    path = tmp_path / "room.npy"
    np.save(path, frame.points)
    out = run_cli("detect", str(path))
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["staircases"] == []


def test_up_argument_and_its_errors(scene_pcd):
    path, _ = scene_pcd
    good = run_cli("detect", str(path), "--up", "0,0,1")
    assert good.returncode == 0 and json.loads(good.stdout)["up"] == [0.0, 0.0, 1.0]
    bad = run_cli("detect", str(path), "--up", "0,0")
    assert bad.returncode == 2 and "X,Y,Z" in bad.stderr and "Traceback" not in bad.stderr


def test_sensor_height_argument_and_its_errors(tmp_path):
    # an HDL-32E on a landing it does not see (core: test_known_sensor_height_*)
    frame = simulate(random_scene("descending", 22031, "hdl32e"), "hdl32e", 22031)
    path = tmp_path / "landing.pcd"
    write_pcd(str(path), frame.points, frame.fields)
    height = float(frame.truth.floor_plane[3])
    good = run_cli("detect", str(path), "--sensor-height", f"{height:.3f}")
    assert good.returncode == 0, good.stderr
    data = json.loads(good.stdout)
    assert data["floor"]["plane"][3] == pytest.approx(height, abs=0.03)
    assert [s["direction"] for s in data["staircases"]] == ["down"]
    assert data["staircases"][0]["steps"] == frame.truth.steps_visible
    dumped = yaml.safe_load(run_cli("config", "--sensor-height", "0.84").stdout)
    assert dumped["floor"]["sensor_height_m"] == 0.84
    out_of_range = run_cli("detect", str(path), "--sensor-height", "-1")
    assert out_of_range.returncode == 2 and out_of_range.stderr.strip().count("\n") == 0, out_of_range.stderr
    assert "floor.sensor_height_m" in out_of_range.stderr
    not_a_number = run_cli("detect", str(path), "--sensor-height", "abc")  # argparse's usage error
    assert not_a_number.returncode == 2 and "Traceback" not in not_a_number.stderr
    assert "--sensor-height" in not_a_number.stderr.strip().splitlines()[-1]


def test_bad_config_file_names_the_key(scene_pcd, tmp_path):
    path, _ = scene_pcd
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("stairs:\n  rise_min_m: 7\n")
    out = run_cli("detect", str(path), "--config", str(cfg))
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "stairs.rise_min_m" in out.stderr and "bad.yaml" in out.stderr


def test_config_dump_round_trips_and_matches_cfg_file():
    out = run_cli("config", "--dump")
    assert out.returncode == 0
    dumped = yaml.safe_load(out.stdout)
    assert config_from_dict(dumped) == Config()
    from pathlib import Path
    shipped = yaml.safe_load((Path(__file__).resolve().parents[2] / "cfg" / "stair_detector.yaml").read_text())
    assert shipped == dumped, "cfg/stair_detector.yaml is stale: regenerate it with `stair-detector config --dump`"


def test_thesis_method_runs_from_the_cli(scene_pcd):
    path, _ = scene_pcd
    out = run_cli("detect", str(path), "--method", "thesis")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["method"] == "thesis"
