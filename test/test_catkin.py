"""The package builds as a catkin package: `catkin_make install` in a throw-away workspace, then
`rospack find`, the devel-space Python relay and the installed files.

The workspace holds a copy of only what catkin needs (package.xml, CMakeLists.txt, setup.py, src/,
scripts/, launch/, cfg/). Scripts that CMakeLists.txt installs but that do not exist yet in the
repository get placeholders in the copy only, and the test says so in a warning.

Two settings are forced, both explained in the team report:
- PYTHON_EXECUTABLE is this interpreter (the venv): catkin would otherwise take the first
  `python3` on PATH (pyenv's, without catkin_pkg), and /usr/bin/python3 has no numpy/open3d for
  the relayed node scripts.
- CATKIN_ENABLE_TESTING=OFF: `find_package(rostest)` needs rostestConfig.cmake from Debian's
  librostest-dev, and test/ is not part of the copied package.
The whole test must finish within one minute (each command gets what is left of that budget).
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE_ITEMS = ("package.xml", "CMakeLists.txt", "setup.py", "src", "scripts", "launch", "cfg")
BUDGET_S = 60.0

pytestmark = pytest.mark.ros


def installed_programs(cmake_text: str) -> list:
    """The PROGRAMS of every catkin_install_python(...) call in CMakeLists.txt."""
    programs = []
    for body in re.findall(r"catkin_install_python\s*\((.*?)\)", cmake_text, flags=re.S):
        words = re.sub(r"#[^\n]*", "", body).split()
        if "PROGRAMS" in words:
            start = words.index("PROGRAMS") + 1
            end = words.index("DESTINATION") if "DESTINATION" in words else len(words)
            programs += words[start:end]
    return programs


def copy_package(dest: Path) -> list:
    """Copy the catkin-relevant parts of the repo to dest; returns the placeholder scripts made."""
    dest.mkdir(parents=True)
    for item in PACKAGE_ITEMS:
        src = REPO / item
        if src.is_dir():
            shutil.copytree(src, dest / item, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
        elif src.is_file():
            shutil.copy2(src, dest / item)
    placeholders = []
    for program in installed_programs((REPO / "CMakeLists.txt").read_text()):
        target = dest / program
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text("#!/usr/bin/env python3\n# placeholder made by test/test_catkin.py\n")
            target.chmod(0o755)
            placeholders.append(program)
    return placeholders


def run(cmd, env, cwd, deadline):
    left = deadline - time.monotonic()
    if left <= 0:
        pytest.fail(f"catkin test exceeded its {BUDGET_S:.0f} s budget before {cmd[0]}")
    try:
        proc = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=left)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{' '.join(map(str, cmd))} did not finish within the {BUDGET_S:.0f} s budget")
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-40:])
        pytest.fail(f"{' '.join(map(str, cmd))} exited with {proc.returncode}:\n{tail}")
    return proc.stdout


def test_catkin_make_builds_and_rospack_finds_the_package(tmp_path):
    for tool in ("catkin_make", "rospack", "cmake"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} not found: run `make setup` (installs Debian's catkin and rospack-tools)")
    deadline = time.monotonic() + BUDGET_S
    ws = tmp_path / "ws"
    pkg = ws / "src" / "stair_detector"
    placeholders = copy_package(pkg)
    if placeholders:
        warnings.warn(f"placeholder scripts in the test workspace (missing in the repo): {', '.join(placeholders)}")

    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "CMAKE_PREFIX_PATH", "PYTHONPATH"))}
    # PWD too: catkin_make takes its base path from it, not from the cwd of the process
    env.update(ROS_HOME=str(tmp_path / "ros_home"), ROS_LOG_DIR=str(tmp_path / "ros_log"), PWD=str(ws))
    run(["catkin_make", "-C", str(ws), "install", f"-DPYTHON_EXECUTABLE={sys.executable}",
         "-DCATKIN_ENABLE_TESTING=OFF", "-j2"], env, ws, deadline)

    found = run(["rospack", "find", "stair_detector"], dict(env, ROS_PACKAGE_PATH=str(ws / "src")), ws, deadline)
    assert Path(found.strip()) == pkg

    devel, install = ws / "devel", ws / "install"
    for program in installed_programs((pkg / "CMakeLists.txt").read_text()):
        name = Path(program).name
        assert (devel / "lib" / "stair_detector" / name).is_file(), f"no devel relay for {program}"
        assert os.access(install / "lib" / "stair_detector" / name, os.X_OK), f"{program} not installed"
    for item in ("launch", "cfg"):
        if (pkg / item).is_dir():
            assert (install / "share" / "stair_detector" / item).is_dir()
    assert (install / "share" / "stair_detector" / "package.xml").is_file()

    # catkin_python_setup(): the devel relay points at the workspace's source copy, and the
    # install space holds the io modules (a subpackage missing from setup.py would be absent).
    site = "lib/python3/dist-packages"
    probe = "import stair_detector.io.pointcloud2 as m, stair_detector.io.files as f; print(m.__file__)"
    out = run([sys.executable, "-c", probe], dict(env, PYTHONPATH=str(devel / site)), tmp_path, deadline)
    assert Path(out.strip()) == pkg / "src" / "stair_detector" / "io" / "pointcloud2.py"
    out = run([sys.executable, "-c", probe], dict(env, PYTHONPATH=str(install / site)), tmp_path, deadline)
    assert Path(out.strip()) == install / site / "stair_detector" / "io" / "pointcloud2.py"
