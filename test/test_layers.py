"""The three layers: core modules never import ROS, bag, YAML or plotting libraries."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "stair_detector"
CORE = sorted([p for p in SRC.glob("*.py") if p.name not in ("__main__.py", "_bootstrap.py")]
              + list((SRC / "simulate").glob("*.py")))
FORBIDDEN = ("rospy", "rosbag", "rosbags", "yaml", "matplotlib", "sensor_msgs", "tf2_ros", "tqdm",
             "stair_detector.io", "stair_detector.ros", "stair_detector.cli")


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                yield from ((f"stair_detector.{node.module}" if node.module else "stair_detector.") + "",)
            elif node.module:
                yield node.module


@pytest.mark.parametrize("path", CORE, ids=lambda p: str(p.relative_to(SRC)))
def test_core_imports_point_down(path):
    bad = [m for m in _imports(path) if any(m == f or m.startswith(f + ".") for f in FORBIDDEN)]
    assert not bad, f"{path.name} imports {bad}"


def test_there_is_a_core():
    assert len(CORE) >= 8
