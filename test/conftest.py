"""Shared fixtures. ROS tests get a real rosmaster on a free port, private to the test."""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import xmlrpc.client
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src"


def _realdata_dir() -> Path:
    """The real recorded clouds: where STAIR_DETECTOR_REALDATA points; else beside the checkout, as
    on the project's machines; else beside the checkout this one was cloned from (a clone made
    into /tmp from the project's folder)."""
    if "STAIR_DETECTOR_REALDATA" in os.environ:
        return Path(os.environ["STAIR_DETECTOR_REALDATA"])
    beside = REPO.parent / "shared" / "realdata"
    if beside.is_dir():
        return beside
    origin = subprocess.run(["git", "-C", str(REPO), "remote", "get-url", "origin"], capture_output=True,
                            text=True).stdout.strip()
    if origin and Path(origin).is_dir():
        cloned_from = Path(origin).resolve().parent / "shared" / "realdata"
        if cloned_from.is_dir():
            return cloned_from
    return beside


REALDATA = _realdata_dir()
if str(SRC) not in sys.path:
    sys.path.insert(0, str(SRC))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_master(uri: str, proc: subprocess.Popen, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"rosmaster exited with {proc.returncode}")
        try:
            code, _, _ = xmlrpc.client.ServerProxy(uri).getSystemState("/pytest")
            if code == 1:
                return
        except OSError:
            pass
        time.sleep(0.1)
    raise RuntimeError(f"rosmaster at {uri} did not answer in {timeout_s} s")


@pytest.fixture
def ros_master(monkeypatch, tmp_path):
    """Start `rosmaster --core` on a free port; ROS_MASTER_URI points at it for this test only.

    Yields the URI. ROS_HOME and ROS_LOG_DIR go to the test's tmp_path so runs do not share logs.
    """
    if shutil.which("rosmaster") is None:
        pytest.fail("rosmaster not found: run `make setup` (installs Debian's ros-core)")
    port = _free_port()
    uri = f"http://127.0.0.1:{port}/"
    env = dict(os.environ, ROS_MASTER_URI=uri, ROS_HOME=str(tmp_path / "ros_home"),
               ROS_LOG_DIR=str(tmp_path / "ros_log"))
    proc = subprocess.Popen(["rosmaster", "--core", "-p", str(port)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        _wait_for_master(uri, proc)
        for key in ("ROS_MASTER_URI", "ROS_HOME", "ROS_LOG_DIR"):
            monkeypatch.setenv(key, env[key])
        monkeypatch.setenv("ROS_IP", "127.0.0.1")
        monkeypatch.setenv("ROS_PACKAGE_PATH", f"{REPO}:{os.environ.get('ROS_PACKAGE_PATH', '')}".rstrip(":"))
        yield uri
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture
def realdata() -> Path:
    if not REALDATA.is_dir():
        pytest.fail(f"{REALDATA} is missing: the real recorded clouds live in ../shared/realdata, beside "
                    "this checkout or the one it was cloned from (or where STAIR_DETECTOR_REALDATA points)")
    return REALDATA
