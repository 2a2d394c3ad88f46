"""What the detector makes of real recorded clouds (../shared/realdata, see its README).

The negatives must yield no staircase. The Kinect mock-up is measured with its up given, and with
it estimated in any orientation (a cone of 180 deg, for camera frames); the other positives are real
stairs the detector does not yet measure: they are strict xfails, so the day it finds them this
file says so and must be updated.
"""
from __future__ import annotations

import numpy as np
import pytest

from stair_detector.config import Config, config_from_dict
from stair_detector.detect import detect
from stair_detector.io.files import read_cloud


def _detect(realdata, name, up=None, config=None):
    cloud = read_cloud(str(realdata / name))
    gravity = None if up is None else -np.asarray(up, float) / np.linalg.norm(up)
    return detect(cloud.xyz, config or Config(), gravity=gravity)


# camera frames have up anywhere: a cone of 180 deg about +z lets it be estimated in any direction
ANY_ORIENTATION = config_from_dict({"floor": {"max_sensor_tilt_deg": 180.0}})


@pytest.mark.parametrize("config", [None, ANY_ORIENTATION], ids=["default", "any-orientation"])
@pytest.mark.parametrize("name", ["terrain-understanding/curb_w_grass.npy", "plane_seg/tilted-steps.pcd"])
def test_negatives_yield_no_staircase(realdata, name, config):
    assert _detect(realdata, name, config=config).staircases == []


@pytest.mark.xfail(strict=True, reason="by design: the default cone (45 deg about +z) is a robot frame's; "
                                       "a plane near +z passes for the floor. Pass --up or a cone of 180 deg")
def test_kinect_frame_up_is_estimated_in_the_default_cone(realdata):
    # up is about -x in this camera frame (README); the estimate must find that axis
    result = _detect(realdata, "stair-perception/0000_cloud.pcd")
    assert np.dot(result.up, [-1.0, 0.0, 0.0]) > np.cos(np.radians(10))


@pytest.mark.parametrize("name, readme_up", [("stair-perception/0000_cloud.pcd", (-1.0, 0.0, 0.0)),
                                             ("stair_perception/1347691665.301914845.pcd", (0.03, -0.6, -0.8))])
def test_camera_frames_up_is_estimated_in_any_orientation(realdata, name, readme_up):
    # measured: (-1.000, 0.010, -0.006) and (0.053, -0.605, -0.794); the README gives the second to a
    # hundredth or two, the first as "about -x"
    result = _detect(realdata, name, config=ANY_ORIENTATION)
    readme_up = np.asarray(readme_up) / np.linalg.norm(readme_up)
    assert np.dot(result.up, readme_up) > np.cos(np.radians(3))


def test_kinect_stairs_with_up_estimated_in_any_orientation(realdata):
    # measured: 3 steps, rise 0.096 m, run 0.306 m, width 1.08 m (with up given: 0.092, 0.285, 1.01)
    stair, = _detect(realdata, "stair-perception/0000_cloud.pcd", config=ANY_ORIENTATION).staircases
    assert stair.direction == "up" and stair.steps == 3
    assert stair.rise_m == pytest.approx(0.10, abs=0.02) and stair.run_m == pytest.approx(0.285, abs=0.03)
    assert 0.75 <= stair.width_m <= 1.1


def test_kinect_stairs(realdata):
    # the camera is held over the first tread, which it sees nearest: the floor is the level one
    # rise below with far more returns. Measured: 3 steps, rise 0.092 m, run 0.285 m, width 1.01 m
    # (README: about 0.83; the leg on the first tread and the floor beside it widen it)
    result = _detect(realdata, "stair-perception/0000_cloud.pcd", up=(-1, 0, 0))
    assert len(result.staircases) == 1
    stair = result.staircases[0]
    assert stair.direction == "up" and stair.steps == 3
    assert stair.rise_m == pytest.approx(0.10, abs=0.02) and stair.run_m == pytest.approx(0.285, abs=0.03)
    assert 0.75 <= stair.width_m <= 1.1
    assert not stair.railing_left and not stair.railing_right
    floor_height = -result.floor.plane[3] / np.dot(result.floor.plane[:3], [-1.0, 0.0, 0.0])
    assert floor_height == pytest.approx(-0.98, abs=0.03)  # the floor, not the first tread at -0.89


@pytest.mark.xfail(strict=True, reason="open: the view holds one step (two treads) and the foot of the next "
                                       "riser, fewer than min_steps (2)")
def test_xtion_stairs(realdata):  # with --up it was found once (rise 0.161 m); not reliably
    stair = _detect(realdata, "stair_perception/1347691665.301914845.pcd", up=(0.03, -0.6, -0.8)).staircases[0]
    assert stair.rise_m == pytest.approx(0.163, abs=0.02) and stair.run_m == pytest.approx(0.30, abs=0.03)


@pytest.mark.xfail(strict=True, reason="open: the 0.2 m strip of open-riser grate stairs is not found yet")
def test_grate_stairs(realdata):
    stair = _detect(realdata, "terrain-understanding/grid_stairs.npy").staircases[0]
    assert 0.16 <= stair.rise_m <= 0.20 and stair.run_m == pytest.approx(0.27, abs=0.03)
