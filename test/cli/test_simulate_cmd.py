"""`stair-detector simulate`: PCD + truth JSON, and the --bag hand-over."""
from __future__ import annotations

import argparse
import json
import sys
import types

import numpy as np
import pytest

from stair_detector.cli import simulate_cmd
from stair_detector.errors import StairDetectorError


def run_cli(argv) -> int:
    """The sub-command as `stair-detector` runs it: its own parser entry, errors -> exit 2."""
    parser = argparse.ArgumentParser(prog="stair-detector")
    sub = parser.add_subparsers(dest="command", required=True)
    simulate_cmd.add_parser(sub)
    args = parser.parse_args(["simulate", *argv])
    try:
        return int(args.run(args) or 0)
    except StairDetectorError as exc:
        print(f"stair-detector: error: {exc}", file=sys.stderr)
        return 2


def test_writes_pcd_and_truth(tmp_path, capsys):
    out = tmp_path / "scene.pcd"
    assert run_cli(["--kind", "ascending", "--seed", "4", "--out", str(out)]) == 0
    truth = json.loads((tmp_path / "scene.json").read_text())
    assert truth["kind"] == "ascending" and truth["sensor"] == "hdl32e" and truth["seed"] == 4
    assert truth["is_staircase"] is True and truth["direction"] == "up"
    assert truth["spec"]["stairs"]["rise_m"] == truth["rise_m"]
    header = out.read_bytes()[:400].decode("ascii", "replace")
    assert "FIELDS x y z ring intensity" in header and "DATA binary" in header
    from stair_detector.io.files import read_cloud
    cloud = read_cloud(out)
    assert len(cloud.xyz) == truth["points_total"] > 10000
    assert set(np.unique(cloud.extra["ring"])) == set(range(32))
    assert str(out) in capsys.readouterr().out


def test_urg_and_explicit_truth_path(tmp_path):
    out, tj = tmp_path / "u.pcd", tmp_path / "t" / "truth.json"
    tj.parent.mkdir()
    assert run_cli(["--kind", "descending", "--sensor", "urg04lx", "--seed", "1", "--out", str(out),
                    "--truth", str(tj)]) == 0
    truth = json.loads(tj.read_text())
    assert truth["direction"] == "down" and truth["frame"] == "base" and truth["sensor"] == "urg04lx"
    assert out.stat().st_size > 1000 and not (tmp_path / "u.json").exists()


def test_same_seed_same_files(tmp_path):
    a, b = tmp_path / "a.pcd", tmp_path / "b.pcd"
    assert run_cli(["--kind", "room", "--seed", "2", "--out", str(a)]) == 0
    assert run_cli(["--kind", "room", "--seed", "2", "--out", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()
    ta, tb = json.loads((tmp_path / "a.json").read_text()), json.loads((tmp_path / "b.json").read_text())
    assert ta == tb and ta["is_staircase"] is False


def test_bag_is_handed_to_the_recording_module(tmp_path, monkeypatch, capsys):
    calls = []

    def write_simulated_bag(path, sensor, seed, tf):
        calls.append((path, sensor, seed, tf))
        return {"frames": 3}

    monkeypatch.setitem(sys.modules, "stair_detector.io.recording",
                        types.SimpleNamespace(write_simulated_bag=write_simulated_bag))
    bag = str(tmp_path / "x.bag")
    assert run_cli(["--bag", bag, "--sensor", "urg04lx", "--seed", "9"]) == 0
    assert run_cli(["--bag", bag, "--tf"]) == 0
    assert calls == [(bag, "urg04lx", 9, False), (bag, "hdl32e", 0, True)]
    assert not (tmp_path / "scene.pcd").exists()
    assert "frames=3" in capsys.readouterr().out


def test_bag_without_recording_module_exits_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "stair_detector.io.recording", None)  # import fails
    assert run_cli(["--bag", str(tmp_path / "x.bag")]) == 2
    assert "--bag" in capsys.readouterr().err


def test_bad_arguments(tmp_path, capsys):
    assert run_cli(["--seed", "-1", "--out", str(tmp_path / "x.pcd")]) == 2
    assert "--seed" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run_cli(["--kind", "spiral"])
