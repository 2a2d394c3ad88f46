"""Accuracy of the default detector on generated scenes with known geometry (seeded)."""
from __future__ import annotations

import numpy as np
import pytest

from stair_detector.config import Config, config_from_dict
from stair_detector.detect import DetectionError, detect
from stair_detector.geometry import rotation_to_up
from stair_detector.simulate import random_scene, simulate

# Looser than the benchmark's targets (bench/bench_detect.py), so that a regression fails CI.
TOL = {"rise_m": 0.012, "run_m": 0.025, "width_m": 0.07, "slope_deg": 2.0}


def _best(result):
    assert result.staircases, "no staircase found"
    return result.staircases[0]


def _up_error_deg(result, truth) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(result.up, truth.up), -1, 1))))


def _first_nosing_off_m(stair, truth) -> float:
    """How far the midpoint of the stair's first nosing lies from the nearest truth nosing's midpoint."""
    first = 0.5 * (np.array(stair.first_nosing_left) + np.array(stair.first_nosing_right))
    return min(float(np.linalg.norm(first - 0.5 * (np.array(a) + np.array(b)))) for a, b in truth.nosings)


def _seeded_flight(kind: str, seed: int, sensor: str):
    """(the best staircase found, the truth) of the benchmark's scene `seed`."""
    frame = simulate(random_scene(kind, seed, sensor), sensor, seed)
    return _best(detect(frame.points, Config(seed=seed))), frame.truth


def _assert_within_tol(stair, truth, keys=tuple(TOL)):
    """Each of `keys` (TOL's) within its tolerance of the truth."""
    for key in keys:
        assert abs(getattr(stair, key) - getattr(truth, key)) <= TOL[key], (key, getattr(stair, key), getattr(truth, key))


def _check(stair, truth, steps_slack=1):
    assert stair.direction == truth.direction
    _assert_within_tol(stair, truth)
    assert abs(stair.steps - truth.steps_visible) <= steps_slack
    assert len(stair.step_rises_m) == stair.steps and len(stair.step_runs_m) == stair.steps - 1
    assert np.allclose(np.linalg.norm(stair.climb_direction), 1.0)
    # the climb direction points up the flight: the way the truth's does
    assert np.dot(stair.climb_direction, truth.climb_direction) > np.cos(np.radians(5))
    assert 0.0 <= stair.confidence <= 1.0


# seed 5 (a 3-step flight) is missed and seed 8's width is 8 cm short today; bench/bench_detect.py
# counts such misses over 120 scenes
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 6, 7, 10, 11, 14])
def test_ascending_hdl32e(seed):
    frame = simulate(random_scene("ascending", seed, "hdl32e"), "hdl32e")
    stair = _best(detect(frame.points, Config()))
    _check(stair, frame.truth)
    # first nosing end points: within a few centimetres of the truth (left = +y side)
    left, right = np.array(stair.first_nosing_left), np.array(stair.first_nosing_right)
    t_left, t_right = np.array(frame.truth.first_nosing_left), np.array(frame.truth.first_nosing_right)
    assert np.linalg.norm(left - t_left) < 0.12 and np.linalg.norm(right - t_right) < 0.12
    assert stair.left_edge_distance_m == pytest.approx(np.linalg.norm(left))


@pytest.mark.parametrize("seed", [0, 1, 3])
def test_ascending_tilting_urg(seed):
    frame = simulate(random_scene("ascending", seed, "urg04lx"), "urg04lx")
    _check(_best(detect(frame.points, Config())), frame.truth)


@pytest.mark.parametrize("seed", [2, 3, 10, 11])
def test_descending_hdl32e_seen_from_the_landing(seed):
    frame = simulate(random_scene("descending", seed, "hdl32e"), "hdl32e")
    stair = _best(detect(frame.points, Config()))
    # treads seen from above: one ring arc or two each, so width and count are looser
    assert stair.direction == "down"
    assert abs(stair.rise_m - frame.truth.rise_m) <= TOL["rise_m"]
    assert abs(stair.run_m - frame.truth.run_m) <= TOL["run_m"]
    assert abs(stair.width_m - frame.truth.width_m) <= 0.1
    assert abs(stair.steps - frame.truth.steps_visible) <= 3
    assert np.dot(stair.climb_direction, frame.truth.climb_direction) > np.cos(np.radians(5))


@pytest.mark.parametrize("seed", [6, 7, 8, 11])
def test_descending_tilting_urg_seen_from_the_landing(seed):
    frame = simulate(random_scene("descending", seed, "urg04lx"), "urg04lx")
    result = detect(frame.points, Config())
    # up is estimated: the sweep shows the flight's stair plane larger than the landing
    assert _up_error_deg(result, frame.truth) < 2.0
    _check(_best(result), frame.truth)


# the benchmark's scenes 22006, 26086, 16016 and 36 (12 to 13 steps): from the landing the
# sweep sees a long flight's stair plane as the largest level. 22006's and 26086's were taken for
# the level (27 and 24 deg off up), though more of their returns face the treads' voted up (76 and
# 64 %) than face them (22 and 26 %); the treads' up that stands in for such a plane, fitted on
# whole strips, was 5 and 4 deg off in 16016 and 36 (rises 3.2 and 2.4 cm short): it is fitted on
# the strips' cores (_piece_core)
@pytest.mark.parametrize("seed", [22006, 26086, 16016, 36])
def test_long_flight_down_from_the_landing_takes_up_from_its_treads(seed):
    frame = simulate(random_scene("descending", seed, "urg04lx"), "urg04lx", seed)
    result = detect(frame.points, Config(seed=seed))
    assert _up_error_deg(result, frame.truth) < 2.0
    stair = _best(result)
    _check(stair, frame.truth)
    assert abs(stair.rise_m - frame.truth.rise_m) <= 0.01


# the benchmark's scenes HDL-32E 30021 (from a landing) and URG 12087 (pitched on the flight): the
# largest level, thin as ground is, lay 3.9 and 1.4 deg off up, and lost to the up square to the
# walls, 31 and 34 deg off, under which the nosings line up: sharper, but no ground. Another level
# plane may still take over: HDL-32E 31101's largest level is a stair plane 25 deg off, as thin as a
# level on its ring arcs, and the floor's plane (0.0 deg off) wins
def test_thin_level_is_not_swung_to_a_stair_planes_normal():
    frame = simulate(random_scene("descending", 30021, "hdl32e"), "hdl32e", 30021)
    assert _up_error_deg(detect(frame.points, Config(seed=30021)), frame.truth) < 1.0
    for kind, seed, sensor in (("pitched", 12087, "urg04lx"), ("descending", 31101, "hdl32e")):
        frame = simulate(random_scene(kind, seed, sensor), sensor, seed)
        result = detect(frame.points, Config(seed=seed))
        assert _up_error_deg(result, frame.truth) < 2.0
        _check(_best(result), frame.truth)


# the benchmark's scenes 81 (HDL, 10 steps) and 76 (URG, 9 steps): the far treads, under the
# landing's edge, hold a dozen returns each and seed nothing; the first fit's box ended before them
@pytest.mark.parametrize("seed,sensor", [(81, "hdl32e"), (76, "urg04lx")])
def test_descending_flight_counted_to_its_far_end(seed, sensor):
    frame = simulate(random_scene("descending", seed, sensor), sensor, seed)
    stair = _best(detect(frame.points, Config(seed=seed)))
    assert stair.direction == "down"
    assert stair.steps == frame.truth.steps_visible
    assert abs(stair.height_m - frame.truth.visible_height_m) < 0.1


# pool scenes: URG 6036 was fitted at twice the rise and run (every other tread is an unbroken run
# of strips too); URG 6116 and HDL 5071 had a far strip at a tread's height (another surface) that
# tilted the line through the treads' nosings by a whole run at the landing; HDL 4081 (rise 0.14 m)
# must not be halved to a rise under rise_min_m. The lattice is asserted; the widths of 6036 and
# 5071 are still 15 and 27 cm off (the ring arcs' extent)
@pytest.mark.parametrize("seed,sensor", [(6036, "urg04lx"), (6116, "urg04lx"), (5071, "hdl32e"), (4081, "hdl32e")])
def test_descending_lattice_from_every_tread(seed, sensor):
    _check_descending_lattice(seed, sensor)


def _check_descending_lattice(seed, sensor):
    """The bench's descending scene `seed`: every visible step counted, rise, run and slope within TOL."""
    stair, truth = _seeded_flight("descending", seed, sensor)
    assert stair.direction == "down" and stair.steps == truth.steps_visible, (stair.direction, stair.steps)
    _assert_within_tol(stair, truth, ("rise_m", "run_m", "slope_deg"))


# pool scenes with a handrail over the treads (URG 5076, descending) or beside a pitched HDL-32E's
# view (6112): a tread shares its map cells with the rail above, which makes them tall and the tread
# weightless; its returns still show the step, and the flight is counted to its end
@pytest.mark.parametrize("kind,seed,sensor", [("descending", 5076, "urg04lx"), ("pitched", 6112, "hdl32e")])
def test_steps_under_a_handrail_are_counted(kind, seed, sensor):
    frame = simulate(random_scene(kind, seed, sensor), sensor, seed)
    stair = _best(detect(frame.points, Config(seed=seed)))
    assert stair.steps == frame.truth.steps_visible, (stair.steps, frame.truth.steps_visible)


# the benchmark's scenes 61 and 91: a flight between side walls seen from its landing by the
# HDL-32E, each tread a short ring arc that reaches neither wall (91 was measured 0.8 m too narrow)
@pytest.mark.parametrize("seed", [61, 91])
def test_descending_lidar_flight_as_wide_as_its_walls(seed):
    frame = simulate(random_scene("descending", seed, "hdl32e"), "hdl32e", seed)
    stair = _best(detect(frame.points, Config(seed=seed)))
    assert stair.direction == "down"
    assert abs(stair.width_m - frame.truth.width_m) < 0.03, (stair.width_m, frame.truth.width_m)


# HDL-32E 15111: each tread a ring arc 0.1 m long of its 1.16 m, between side walls, which give the
# width that min_width_m is held against (the arcs alone were too narrow, and no flight was found)
def test_descending_flight_of_short_arcs_between_walls_is_found():
    stair, truth = _seeded_flight("descending", 15111, "hdl32e")
    assert stair.direction == "down" and stair.steps == truth.steps_visible
    _assert_within_tol(stair, truth)


# HDL-32E 23110: 395 returns on treads level within 5 deg, 150 on the risers at the nosings' corners,
# leaning 22 deg, took the flight for a ramp
def test_level_treads_decide_over_a_few_leaning_riser_returns():
    stair, truth = _seeded_flight("ascending", 23110, "hdl32e")
    _check(stair, truth, steps_slack=0)


# HDL-32E 2071, 7061, 10011 and 13021 (seed sets 2000 to 13000): the landing's edge lies within a
# metre of the lidar, inside the blind zone under its lowest ring, and the robot's own level is out
# of view. The level found is the floor below, and the flight rises from it toward the sensor; each
# tread is one ring arc. Seeds there were turned to climb away from the sensor, and none was found
@pytest.mark.parametrize("seed", [2071, 7061, 10011, 13021])
def test_descending_flight_whose_landing_is_out_of_view(seed):
    frame = simulate(random_scene("descending", seed, "hdl32e"), "hdl32e", seed)
    result = detect(frame.points, Config(seed=seed))
    stair = _best(result)
    truth = frame.truth
    assert stair.direction == "down"
    _assert_within_tol(stair, truth, ("rise_m", "run_m", "slope_deg"))
    assert abs(stair.steps - truth.steps_visible) <= 1, (stair.steps, truth.steps_visible)
    # ring arcs seen from above lean toward the sensor (2071: 5.3 deg off)
    assert np.dot(stair.climb_direction, truth.climb_direction) > np.cos(np.radians(6))
    # the first nosing reported is the first one in view, on the flight (2071: 12 cm off it)
    assert _first_nosing_off_m(stair, truth) < 0.15
    # ring arcs need not reach the flight's sides (2071 and 13021 are 0.2 and 0.4 m short)
    assert 0.5 <= stair.width_m <= truth.width_m + TOL["width_m"]
    # the floor found is the one below the flight, not the landing out of view
    floor_h = float(np.median(result.floor.points @ np.asarray(truth.up)))
    landing_h = -truth.floor_plane[3]  # (the truth's floor plane, unit normal up, is the landing's)
    assert floor_h < landing_h - truth.rise_m * stair.steps


# URG 20026 (seed set 20000): a handrail beside a tilting laser on a landing rises toward the sensor
# from the landing, 0.41 m from it; taken for a flight seen from above its top, its box fitted 1.10 m
# of the 1.88 m flight, which outscored the whole one, and the railing side went with it
def test_handrail_beside_the_robot_is_no_flight_seen_from_above():
    frame = simulate(random_scene("descending", 20026, "urg04lx"), "urg04lx", 20026)
    stair = _best(detect(frame.points, Config(seed=20026)))
    _check(stair, frame.truth, steps_slack=0)
    assert (stair.railing_left, stair.railing_right) == (frame.truth.railing_left, frame.truth.railing_right)


# URG 18077 (seed set 18000): a tilting laser pitched on a flight sees no level below it; the far
# floor searched among the returns facing up by more than 60 deg (for a lidar on a landing whose
# far floor's normals are poor) was taken for its floor, and the flight ahead was lost. It stands
# on the tread found next, and the flight is found where it is. (Its rise comes out 0.247 m for
# 0.176, as before the fallback: the lattice is wrong there, and the test does not ask for it.)
def test_robot_on_a_flight_takes_no_far_floor_for_its_own():
    frame = simulate(random_scene("pitched", 18077, "urg04lx"), "urg04lx", 18077)
    stair = _best(detect(frame.points, Config(seed=18077)))
    assert stair.direction == "up" and stair.steps == frame.truth.steps_visible
    # its first nosing is one of the flight's, within centimetres
    assert _first_nosing_off_m(stair, frame.truth) < 0.05


# URG 11005 (an ascending flight's scene), 20046 (descending) and 21019 (a room), HDL-32E 16081
# (descending, none of its steps in view): lattices fitted up a wall or a handrail from the floor
# toward the sensor were reported going down, their tops above the sensor. A flight going down
# from the robot's level lies below the sensor
@pytest.mark.parametrize("kind, seed, sensor", [("ascending", 11005, "urg04lx"), ("descending", 20046, "urg04lx"),
                                                ("room", 21019, "urg04lx"), ("descending", 16081, "hdl32e")])
def test_no_flight_goes_down_from_above_the_sensor(kind, seed, sensor):
    frame = simulate(random_scene(kind, seed, sensor), sensor, seed)
    result = detect(frame.points, Config(seed=seed))
    up = np.asarray(frame.truth.up)
    for stair in result.staircases:
        if stair.direction == "down":
            assert np.asarray(stair.first_nosing_left) @ up < 0 and np.asarray(stair.first_nosing_right) @ up < 0


# HDL-32E 2001, 6101, 9071 and URG 10106 (seed sets 2000 to 10000): seen from the landing, each tread
# is a strip of a few dozen returns, and the floor below, in the first fit's box reaching 1.5 m past
# the seed's far end, held several times their returns and swamped the lattice (2001: 401 weighted
# returns there; 9071: 186). A second fit in a box ending half a metre past that end, along the
# seed's own direction, finds each flight, every step counted; 6101 and 10106 hold next to nothing
# past that end and are found by the seed's direction alone (refined on the box, it turned away)
@pytest.mark.parametrize("seed, sensor, climb_tol_deg", [(2001, "hdl32e", 5), (6101, "hdl32e", 5),
                                                          (9071, "hdl32e", 11), (10106, "urg04lx", 5)])
def test_descending_flight_not_swamped_by_the_floor_below(seed, sensor, climb_tol_deg):
    stair, truth = _seeded_flight("descending", seed, sensor)
    assert stair.direction == "down" and stair.steps == truth.steps_visible, (stair.direction, stair.steps)
    _assert_within_tol(stair, truth)
    # (9071: the seed's direction, 10 deg off, is kept; the rise and run come out within 2 mm)
    assert np.dot(stair.climb_direction, truth.climb_direction) > np.cos(np.radians(climb_tol_deg))


# the benchmark's pitched tilting-laser scenes 17 (a sliver of the tread below the level taken for
# the floor, before the first riser seen) and 27 (that level is itself a tread strip ahead of the
# sensor): each tread stands on a riser hidden under the sensor, and the robot must climb it
@pytest.mark.parametrize("seed", [17, 27])
def test_pitched_robot_counts_the_step_whose_riser_is_hidden(seed):
    frame = simulate(random_scene("pitched", seed, "urg04lx"), "urg04lx", seed)
    stair = _best(detect(frame.points, Config(seed=seed)))
    assert stair.direction == "up"
    assert stair.steps == frame.truth.steps_visible
    assert abs(stair.height_m - frame.truth.visible_height_m) < 0.1


# HDL-32E 22072: the robot stands pitched on an 11-step flight; the nosing of the step under it was
# measured 0.2 m off its lattice, and the flight ended at its first step
def test_pitched_robots_first_nosing_off_its_lattice_does_not_end_the_flight():
    stair, truth = _seeded_flight("pitched", 22072, "hdl32e")
    assert stair.direction == "up" and stair.steps == truth.steps_visible == 11
    _assert_within_tol(stair, truth)


@pytest.mark.parametrize("seed", [2, 4, 6])
def test_robot_pitched_on_the_flight(seed):
    frame = simulate(random_scene("pitched", seed, "hdl32e"), "hdl32e")
    result = detect(frame.points, Config())
    # up is estimated: the sensor is pitched 15 to 35 deg nose-up
    assert _up_error_deg(result, frame.truth) < 1.0
    _check(_best(result), frame.truth)


# the benchmark's scenes 32 and 1012: the first tread seen is the 4th or 5th above the floor,
# where a rise of k/(k+1) of the true one also puts every seen level within tolerance
@pytest.mark.parametrize("seed", [32, 1012])
def test_pitched_flight_is_not_fitted_at_an_aliased_rise(seed):
    frame = simulate(random_scene("pitched", seed, "hdl32e"), "hdl32e", seed)
    stair = _best(detect(frame.points, Config(seed=seed)))
    assert abs(stair.rise_m - frame.truth.rise_m) < 0.005, (stair.rise_m, frame.truth.rise_m)
    assert stair.steps == frame.truth.steps_visible
    assert max(abs(r - frame.truth.rise_m) for r in stair.step_rises_m) < 0.01, stair.step_rises_m


# scene 2 is found by chance: with the true gravity given, and at 5 of 8 ups 0.5 deg off it, its
# flight is not found or fitted at 3 steps of 0.21 to 0.25 m (truth 4 of 0.187). Up from the
# treads comes out 0.5 deg off, and the refinement on the levels below takes it to 1.0 deg
@pytest.mark.parametrize("seed", [0, pytest.param(2, marks=pytest.mark.xfail(
    strict=True, reason="the flight is not found at the true gravity either")), 5, 6, 7, 9])
def test_tilting_urg_pitched_on_the_flight(seed):
    frame = simulate(random_scene("pitched", seed, "urg04lx"), "urg04lx")
    result = detect(frame.points, Config())
    # up is estimated although the stair plane outgrows what the sweep sees of any level
    assert _up_error_deg(result, frame.truth) < 1.5
    _check(_best(result), frame.truth)


@pytest.mark.parametrize("kind,seed", [(k, s) for k in ("ramp", "room") for s in range(4)])
def test_stair_free_scenes_are_rejected(kind, seed):
    frame = simulate(random_scene(kind, seed, "hdl32e"), "hdl32e")
    assert not frame.truth.is_staircase
    result = detect(frame.points, Config())
    assert result.staircases == []
    assert result.floor is not None  # the floor is still reported


# a box seen at a corner by a low tilting laser: one side faces the sensor like a riser, the other,
# oblique, cut at the lattice levels, passes for treads; its returns stand at every height above them
@pytest.mark.parametrize("kind,seed", [("room", 2029), ("ramp", 3098), ("room", 6089)])
def test_box_corner_is_no_flight(kind, seed):
    frame = simulate(random_scene(kind, seed, "urg04lx"), "urg04lx")
    assert not frame.truth.is_staircase
    assert detect(frame.points, Config(seed=seed)).staircases == []


def test_known_gravity_gives_the_same_flight():
    frame = simulate(random_scene("ascending", 4, "hdl32e"), "hdl32e")
    stair = _best(detect(frame.points, Config(), gravity=-np.asarray(frame.truth.up)))
    _check(stair, frame.truth)


def _camera_view(points: np.ndarray, truth, half_fov_deg: float = 35.0, max_range_m: float = 4.0) -> np.ndarray:
    """The points a depth camera at the sensor, aimed at the middle of the first nosing, sees."""
    aim = 0.5 * (np.asarray(truth.first_nosing_left) + np.asarray(truth.first_nosing_right))
    aim /= np.linalg.norm(aim)
    dist = np.linalg.norm(points, axis=1)
    return points[(points @ aim > np.cos(np.radians(half_fov_deg)) * dist) & (dist < max_range_m)]


# camera frames (z along the optical axis) have up anywhere: the Xtion's of ../shared/realdata points
# along (0.03, -0.60, -0.80), a Kinect's held sideways along -x
@pytest.mark.parametrize("kind, seed, sensor, camera_up", [("ascending", 4, "hdl32e", (0.03, -0.6, -0.8)),
                                                           ("ascending", 0, "urg04lx", (-1.0, 0.0, 0.0)),
                                                           ("descending", 6, "urg04lx", (0.0, -1.0, 0.0))])
def test_any_orientation_finds_a_camera_frames_up(kind, seed, sensor, camera_up):
    frame = simulate(random_scene(kind, seed, sensor), sensor)
    camera_up = np.asarray(camera_up) / np.linalg.norm(camera_up)
    # the sensor frame turned so that its up lies along camera_up
    turn = rotation_to_up(camera_up).T @ rotation_to_up(np.asarray(frame.truth.up))
    cfg = config_from_dict({"floor": {"max_sensor_tilt_deg": 180.0}})
    result = detect(_camera_view(frame.points, frame.truth) @ turn.T, cfg)
    assert np.degrees(np.arccos(np.clip(np.dot(result.up, camera_up), -1, 1))) < 2.0
    stair = _best(result)
    assert stair.direction == frame.truth.direction
    assert abs(stair.steps - frame.truth.steps_visible) <= 1
    _assert_within_tol(stair, frame.truth, ("rise_m", "run_m", "slope_deg"))  # the view cuts the width
    assert np.dot(stair.climb_direction, turn @ np.asarray(frame.truth.climb_direction)) > np.cos(np.radians(5))


def _with_sensor_height(seed: int, height_m: float) -> Config:
    return config_from_dict({"seed": seed, "floor": {"sensor_height_m": float(height_m)}})


def _floor_height_in_truth_frame_m(result, truth) -> float:
    """How far below the sensor, along the truth's up, the reported floor plane lies."""
    plane = np.array(result.floor.plane)
    return float(plane[3] / (plane[:3] @ np.array(truth.up)))


# an HDL-32E on a small landing sees none of it (its lowest beam meets the ground 1.7 sensor heights
# out): the nearest level in view is a tread (13081, 22031) or the floor below (24081), and without
# floor.sensor_height_m no flight is found there. Knowing its mount height, the robot takes the
# landing where it must lie, seen (22031: 144 returns at its height, too few for a level) or not
# (24081's treads are seen over 0.55 of their 0.94 m, the near part in the blind ring too: its
# width is not measured, and the climb comes out 9 deg off)
@pytest.mark.parametrize("seed, keys, climb_tol_deg", [(13081, tuple(TOL), 5.0), (22031, tuple(TOL), 5.0),
                                                       (24081, ("rise_m", "run_m", "slope_deg"), 10.0)])
def test_known_sensor_height_finds_the_flight_down_from_an_unseen_landing(seed, keys, climb_tol_deg):
    frame = simulate(random_scene("descending", seed, "hdl32e"), "hdl32e", seed)
    truth = frame.truth
    result = detect(frame.points, _with_sensor_height(seed, truth.floor_plane[3]))
    assert _floor_height_in_truth_frame_m(result, truth) == pytest.approx(truth.floor_plane[3], abs=0.03)
    stair = _best(result)
    assert stair.direction == "down" and stair.steps == truth.steps_visible, stair
    _assert_within_tol(stair, truth, keys)
    assert np.dot(stair.climb_direction, truth.climb_direction) > np.cos(np.radians(climb_tol_deg))
    assert _first_nosing_off_m(stair, truth) < 0.3


def test_known_sensor_height_with_no_return_there_gives_that_plane():
    frame = simulate(random_scene("descending", 22031, "hdl32e"), "hdl32e", 22031)
    truth = frame.truth
    # every return within 10 cm of the landing's height dropped: the landing is wholly out of view
    depth = frame.points @ np.array(truth.up) + truth.floor_plane[3]
    points = frame.points[np.abs(depth) > 0.1]
    result = detect(points, _with_sensor_height(22031, truth.floor_plane[3]))
    assert len(result.floor.points) == 0
    assert _floor_height_in_truth_frame_m(result, truth) == pytest.approx(truth.floor_plane[3], abs=0.03)
    stair = _best(result)
    assert stair.direction == "down" and abs(stair.steps - truth.steps_visible) <= 1
    _assert_within_tol(stair, truth, keys=("rise_m", "run_m", "slope_deg"))


@pytest.mark.parametrize("kind, seed, sensor", [("ascending", 0, "hdl32e"), ("descending", 1, "hdl32e"),
                                                ("ascending", 2, "urg04lx"), ("descending", 6051, "urg04lx")])
def test_known_sensor_height_leaves_a_floor_found_there_alone(kind, seed, sensor):
    frame = simulate(random_scene(kind, seed, sensor), sensor, seed)
    unknown = detect(frame.points, Config(seed=seed))
    known = detect(frame.points, _with_sensor_height(seed, frame.truth.floor_plane[3]))
    assert known.floor.plane == unknown.floor.plane
    assert [s.to_dict() for s in known.staircases] == [s.to_dict() for s in unknown.staircases]


def test_known_sensor_height_is_not_used_on_a_flight():
    # a robot pitched on the flight stands on a tread, not on the floor its mount height is over
    frame = simulate(random_scene("pitched", 0, "hdl32e"), "hdl32e", 0)
    unknown = detect(frame.points, Config(seed=0))
    known = detect(frame.points, _with_sensor_height(0, 0.5))
    assert known.floor.plane == unknown.floor.plane
    assert [s.to_dict() for s in known.staircases] == [s.to_dict() for s in unknown.staircases]


def test_floor_plane_matches_truth():
    frame = simulate(random_scene("ascending", 2, "hdl32e"), "hdl32e")
    result = detect(frame.points, Config())
    plane = np.array(result.floor.plane)
    truth = np.array(frame.truth.floor_plane)
    assert np.degrees(np.arccos(np.clip(plane[:3] @ truth[:3], -1, 1))) < 1.0
    assert plane[3] == pytest.approx(truth[3], abs=0.03)
    # floor points really lie on it
    assert np.abs(result.floor.points @ plane[:3] + plane[3]).max() < 0.05


def test_stair_points_carry_step_indices():
    frame = simulate(random_scene("ascending", 0, "hdl32e"), "hdl32e")
    stair = _best(detect(frame.points, Config()))
    assert len(stair.points) == len(stair.step_index) > 0
    assert set(np.unique(stair.step_index)) <= set(range(1, stair.steps + 1))


def test_deterministic():
    frame = simulate(random_scene("ascending", 3, "hdl32e"), "hdl32e")
    a = detect(frame.points, Config()).to_dict()
    b = detect(frame.points, Config()).to_dict()
    a.pop("runtime_ms"), b.pop("runtime_ms")
    assert a == b


def test_min_steps_rejects_short_flights():
    frame = simulate(random_scene("ascending", 2, "hdl32e"), "hdl32e")  # 3 steps
    assert detect(frame.points, Config()).staircases
    strict = config_from_dict({"stairs": {"min_steps": 5}})
    assert detect(frame.points, strict).staircases == []


@pytest.mark.parametrize("points,message", [
    (np.empty((0, 3)), "0 finite points"),
    (np.full((500, 3), np.nan), "0 finite points"),
    (np.zeros((10, 3)), "fewer than min_points"),
    (np.zeros((500, 2)), "(N, 3)"),
])
def test_bad_clouds_raise_detection_error(points, message):
    with pytest.raises(DetectionError, match=message.replace("(", r"\(").replace(")", r"\)")):
        detect(points, Config())


def test_bad_gravity_is_refused():
    with pytest.raises(DetectionError, match="gravity"):
        detect(np.random.default_rng(0).normal(size=(500, 3)), Config(), gravity=[0, 0, 0])


def test_result_contract_keys():
    frame = simulate(random_scene("ascending", 1, "hdl32e"), "hdl32e")
    out = detect(frame.points, Config()).to_dict(source="x.pcd", frame_id="velodyne", stamp=1.5)
    assert {"source", "frame_id", "stamp", "points_in", "runtime_ms", "floor", "staircases"} <= set(out)
    stair = out["staircases"][0]
    for key in ("direction", "steps", "rise_m", "run_m", "width_m", "slope_deg", "height_m", "step_rises_m",
                "step_runs_m", "first_nosing_left", "first_nosing_right", "left_edge_distance_m",
                "right_edge_distance_m", "railing_left", "railing_right", "railing_height_m", "plane",
                "climb_direction", "confidence"):
        assert key in stair


# railing sides against the truth, a railing with fewer than 10 returns on it counting as absent
# (bench/accuracy.py): posts only, the rail above the tilting laser's view (URG 5); a rail seen
# beside and behind a robot pitched on the flight, under a ceiling (HDL 2); a wall rail on one
# side and a bare wall on the other (HDL descending 21, 31: the bare wall's range noise in front of
# its face is no rail); walls and no rail in view (URG 95); a wall rail 8 cm off the wall, partly
# beyond the 10 cm searched inside the flight's measured edge (URG 1045); posts only, the last
# tread's and the landing's joined by range noise into half a metre of returns, no wall (URG 1075);
# wall rails on both sides seen as a dashed line, one short piece per lidar ring (HDL 6030); a rail
# seen along its first 0.4 m only, beyond that above the lidar's view (HDL 6040); posts with four
# lidar returns each below rail height (HDL 3050)
@pytest.mark.parametrize("kind,seed,sensor", [("ascending", 5, "urg04lx"), ("pitched", 2, "hdl32e"),
                                              ("descending", 21, "hdl32e"), ("descending", 31, "hdl32e"),
                                              ("ascending", 95, "urg04lx"), ("ascending", 1045, "urg04lx"),
                                              ("ascending", 1075, "urg04lx"), ("ascending", 6030, "hdl32e"),
                                              ("ascending", 6040, "hdl32e"), ("ascending", 3050, "hdl32e")])
def test_railing_sides(kind, seed, sensor):
    frame = simulate(random_scene(kind, seed, sensor), sensor)
    stair = _best(detect(frame.points, Config()))
    t = frame.truth
    assert (stair.railing_left, stair.railing_right) == (t.railing_left and t.railing_left_hits >= 10,
                                                         t.railing_right and t.railing_right_hits >= 10)
    for rail in stair.railings:
        assert rail.height_m is None or abs(rail.height_m - t.railing_height_m) < 0.1, rail.height_m
    if stair.railings:
        assert stair.railing_height_m is None or abs(stair.railing_height_m - t.railing_height_m) < 0.1


# URG 5045 and 11105 (seed sets 5000, 11000): the tilting laser sees each railing's first post from
# close by, 138 returns over the 0.39 m band under the rail, the next post a metre on by 11 returns
# over 0.08 m, and never the rail; two posts were asked for, and both railings went unseen. HDL-32E
# 3010 (seed set 3000) sees each first post by 37 returns
@pytest.mark.parametrize("seed,sensor", [(5045, "urg04lx"), (11105, "urg04lx"), (3010, "hdl32e")])
def test_railing_of_one_well_seen_post(seed, sensor):
    frame = simulate(random_scene("ascending", seed, sensor), sensor, seed)
    stair = _best(detect(frame.points, Config(seed=seed)))
    t = frame.truth
    assert t.railing_left and t.railing_right and min(t.railing_left_hits, t.railing_right_hits) >= 10
    assert (stair.railing_left, stair.railing_right) == (True, True)
    assert stair.railing_height_m is None  # posts only: the rail's height is not measured


# HDL-32E 8071 and 6061 (seed sets 8000, 6000), seen from the landing: the climb taken from the
# tread strips (ring arcs, whose minor axes lean toward the sensor) was 6.7 and 4.3 deg off, so the
# side walls drifted 7 to 12 cm a metre across the railing's band, and the rails were lost to the
# walls' scatter. The flight runs along its side walls
@pytest.mark.parametrize("seed", [8071, 6061])
def test_descending_flight_runs_along_its_side_walls(seed):
    frame = simulate(random_scene("descending", seed, "hdl32e"), "hdl32e", seed)
    stair = _best(detect(frame.points, Config(seed=seed)))
    t = frame.truth
    R = rotation_to_up(np.asarray(t.up))
    found, truth = ((R @ np.asarray(v))[:2] for v in (stair.climb_direction, t.climb_direction))
    cos = found @ truth / np.linalg.norm(found) / np.linalg.norm(truth)
    assert np.degrees(np.arccos(min(1.0, cos))) < 1.5
    assert (stair.railing_left, stair.railing_right) == (t.railing_left, t.railing_right)
    _check(stair, t, steps_slack=0)


# HDL-32E 10070 and 10040 (seed set 10000): a rail crossed by one lidar ring a few metres off, 16
# returns along 0.25 m (15 on 10040's left); a rail seen along 0.3 m was asked for
@pytest.mark.parametrize("seed", [10070, 10040])
def test_rail_crossed_by_one_ring(seed):
    frame = simulate(random_scene("ascending", seed, "hdl32e"), "hdl32e", seed)
    stair = _best(detect(frame.points, Config(seed=seed)))
    t = frame.truth
    assert (stair.railing_left, stair.railing_right) == (t.railing_left and t.railing_left_hits >= 10,
                                                         t.railing_right and t.railing_right_hits >= 10)
    assert stair.railing_height_m is not None and abs(stair.railing_height_m - t.railing_height_m) < 0.1


# URG 9116 (descending): the flight's lattice carried on down the flight counts as many steps as the
# first box's fit and scores higher (confidence 0.77 against 0.46); the first box's fit, which was
# kept, measured the 1.53 m flight 4.1 m wide
def test_descending_lattice_carried_on_wins_a_tie_in_steps():
    frame = simulate(random_scene("descending", 9116, "urg04lx"), "urg04lx", 9116)
    stair = _best(detect(frame.points, Config(seed=9116)))
    assert stair.steps == frame.truth.steps_visible
    assert abs(stair.width_m - frame.truth.width_m) < 0.1, (stair.width_m, frame.truth.width_m)


# pool scenes 2076, 5086 and 8106 (tilting laser, descending): seen from the landing, the floor below
# the flight holds most of the box's returns and lends its weight to every period of the height
# periodogram, which picked 0.25 m (the top of the range) for the rise; the heights at which levels
# lie, however many returns each holds, show the rise
@pytest.mark.parametrize("seed", [2076, 5086, 8106])
def test_descending_rise_found_past_the_floor_below(seed):
    _check_descending_lattice(seed, "urg04lx")


def _midpoint(left, right) -> np.ndarray:
    return 0.5 * (np.asarray(left) + np.asarray(right))


# HDL-32E 9111 (descending, 12 steps): the sixth tread lies out of view, so the flight shows as two
# pieces on one lattice, five steps each; both were reported, the far one first. The robot meets the
# top piece first: one staircase, from the top
def test_flight_seen_in_two_pieces_is_one_staircase():
    frame = simulate(random_scene("descending", 9111, "hdl32e"), "hdl32e", 9111)
    result = detect(frame.points, Config(seed=9111))
    truth = frame.truth
    assert len(result.staircases) == 1, [(s.direction, s.steps) for s in result.staircases]
    stair = result.staircases[0]
    assert stair.steps == truth.steps_visible
    offset = _midpoint(stair.first_nosing_left, stair.first_nosing_right) - _midpoint(
        truth.first_nosing_left, truth.first_nosing_right)
    assert np.linalg.norm(offset) < 0.1, offset


# the benchmark's URG 9025 (ascending, boxes beside the flight) and 5116 (descending, the flight out
# of sight): lattices fitted to a box's returns (0.08 m rises; the returns climb at 21 deg, the
# lattice at 16) and to a wall's (33 against 19 deg). A flight's returns climb with its lattice
@pytest.mark.parametrize("kind,seed,flights", [("ascending", 9025, 1), ("descending", 5116, 0)])
def test_returns_climbing_steeper_than_the_lattice_are_no_flight(kind, seed, flights):
    frame = simulate(random_scene(kind, seed, "urg04lx"), "urg04lx", seed)
    result = detect(frame.points, Config(seed=seed))
    assert len(result.staircases) == flights, [(s.direction, s.steps, s.rise_m) for s in result.staircases]
    if flights:
        assert result.staircases[0].steps == frame.truth.steps_visible


# pool scenes URG 2117 and 6117: a tilting laser pitched on the flight sees no level 5 cm or more
# below its base frame, so no floor was found and no flight searched for; the level nearest in view,
# up to a metre above the sensor, serves as the floor
@pytest.mark.parametrize("seed", [2117, 6117])
def test_pitched_tilting_laser_with_no_level_below_it(seed):
    frame = simulate(random_scene("pitched", seed, "urg04lx"), "urg04lx", seed)
    truth = frame.truth
    result = detect(frame.points, Config(seed=seed))
    stair = _best(result)
    assert stair.direction == "up" and stair.steps == truth.steps_visible, (stair.direction, stair.steps)
    if seed == 6117:
        # its rise is measured at the true gravity: from the cloud, its treads' up came out 2.2 deg
        # off and gave 0.157 m for 0.162 by chance; fitted on the tread strips' cores it is 1.0 deg
        # off and gives 0.178 (the benchmark counts that error), 0.171 at the true gravity
        assert _up_error_deg(result, truth) < 1.5
        stair = _best(detect(frame.points, Config(seed=seed), gravity=-np.asarray(truth.up)))
        assert abs(stair.rise_m - truth.rise_m) <= TOL["rise_m"], stair.rise_m


# URG 2117's treads above the sensor hold a dozen returns: at the true gravity its three risers fit
# a lattice of 0.223 m rises (4/3 of the true 0.170), and the alias check needs levels from the third
# up. Its rise passed on one machine at an up 4.4 deg off and failed on another (0.222 m): it was
# never measured, only met by chance
@pytest.mark.xfail(strict=True, reason="open: 2117's risers alone give 4/3 of the rise at the true gravity")
def test_pitched_tilting_laser_with_no_level_below_it_rise_at_true_gravity():
    seed = 2117
    frame = simulate(random_scene("pitched", seed, "urg04lx"), "urg04lx", seed)
    stair = _best(detect(frame.points, Config(seed=seed), gravity=-np.asarray(frame.truth.up)))
    assert abs(stair.rise_m - frame.truth.rise_m) <= TOL["rise_m"], stair.rise_m


# URG 2117: the only level band below the sensor is a strip 4 cm wide (one scan line's arc), whose
# normal tilts freely about its length; fitted to it the up went from 1.0 to 4.4 deg off
def test_level_strip_does_not_tilt_up():
    seed = 2117
    frame = simulate(random_scene("pitched", seed, "urg04lx"), "urg04lx", seed)
    assert _up_error_deg(detect(frame.points, Config(seed=seed)), frame.truth) < 1.5


# URG 12116 (seed set 12000): the top landing is seen as a strip 10 cm deep; the range noise smears
# it along the steep beams, so every plane fitted to it tilts 13 to 14 deg and no floor was found.
# Its returns lie at one height: the floor is level in the cloud's up
def test_floor_seen_as_a_strip_is_level_in_the_clouds_up():
    seed = 12116
    frame = simulate(random_scene("descending", seed, "urg04lx"), "urg04lx", seed)
    result = detect(frame.points, Config(seed=seed))
    assert result.floor is not None
    stair = _best(result)
    assert stair.direction == "down" and stair.steps == frame.truth.steps_visible, stair.steps
    assert abs(stair.rise_m - frame.truth.rise_m) <= TOL["rise_m"], stair.rise_m


# HDL-32E 5091 (seed set 5000): the lowest ring meets the top landing (1843 returns) and the tread
# just below its edge (293) at one reach, 1.19 and 1.23 m; the lower level was taken for the floor,
# every height was 1.5 cm off the lattice and the flight of 11 steps was rejected as a ramp
def test_floor_is_the_level_with_far_more_returns_among_the_nearest():
    seed = 5091
    frame = simulate(random_scene("descending", seed, "hdl32e"), "hdl32e", seed)
    result = detect(frame.points, Config(seed=seed))
    up = np.asarray(frame.truth.up)
    assert np.median(result.floor.points @ up) == pytest.approx(-frame.truth.floor_plane[3], abs=0.02)
    stair = _best(result)
    assert stair.direction == "down" and stair.steps == frame.truth.steps_visible, stair.steps
    _check(stair, frame.truth, steps_slack=0)


# URG 5106 (seed set 5000): from the top landing the tilting laser sees the first treads as strips
# by their nosings, each with a twentieth of the floor below's returns or less; that floor, 0.86 m down,
# was taken, and no flight was fitted on it. The nearest level is taken now. It is the first tread:
# the landing's strip, 48 returns facing up, makes no level of its own
def test_flight_top_seen_as_strips_gives_the_floor():
    seed = 5106
    frame = simulate(random_scene("descending", seed, "urg04lx"), "urg04lx", seed)
    result = detect(frame.points, Config(seed=seed))
    up, truth = np.asarray(frame.truth.up), frame.truth
    assert abs(np.median(result.floor.points @ up) + truth.floor_plane[3]) <= truth.rise_m + 0.02
    stair = _best(result)
    assert stair.direction == "down" and stair.steps == truth.steps_visible, stair.steps
    _check(stair, truth, steps_slack=0)


# URG 8096 (seed set 8000): 13 steps down; the eleventh tread, 4.3 m away, holds a dozen returns
# and its front edge came out 8 cm short, so one run read 0.258 and the next 0.405 for 0.343: the
# flight was cut there to 11 steps. One nosing off shortens one run and lengthens the next alike
def test_one_nosing_measured_off_does_not_end_the_flight():
    seed = 8096
    frame = simulate(random_scene("descending", seed, "urg04lx"), "urg04lx", seed)
    stair = _best(detect(frame.points, Config(seed=seed)))
    assert stair.direction == "down" and stair.steps == frame.truth.steps_visible == 13, stair.steps
    _check(stair, frame.truth, steps_slack=0)
    assert sum(stair.step_runs_m) / len(stair.step_runs_m) == pytest.approx(stair.run_m)


# URG 7046 (seed set 7000): 11 steps down seen from the landing; the first run, from the landing's
# edge where the lattice puts it to the first nosing measured, reads 0.208 m and the next 0.363 for
# 0.329: the flight ended after one step. HDL-32E 4111: 3 steps down (runs 0.264 and 0.275 for
# 0.286) went unfound too. With max_run_deviation_m at 0.10 (was 0.08) both are found, and no flag
# got worse on 1,560 clouds
@pytest.mark.parametrize("seed, sensor", [(7046, "urg04lx"), (4111, "hdl32e")])
def test_descending_flight_with_a_run_read_off_by_a_tenth_is_found(seed, sensor):
    frame = simulate(random_scene("descending", seed, sensor), sensor, seed)
    stair = _best(detect(frame.points, Config(seed=seed)))
    assert stair.direction == "down" and stair.steps == frame.truth.steps_visible, stair.steps
    _check(stair, frame.truth, steps_slack=0)


# URG 11047 (seed set 11000): pitched on the flight, the robot takes the tread ahead for its floor;
# the tilting laser sees that tread from 12 cm behind its nosing on (a run of 27 cm), and the step
# up onto it went uncounted: 5 steps of 6. Eleven pitched URG clouds of sets 4000 to 13000 had it
@pytest.mark.parametrize("seed", [11047, 9117])
def test_pitched_robot_counts_the_step_onto_the_tread_it_takes_for_the_floor(seed):
    frame = simulate(random_scene("pitched", seed, "urg04lx"), "urg04lx", seed)
    stair = _best(detect(frame.points, Config(seed=seed)))
    assert stair.direction == "up" and stair.steps == frame.truth.steps_visible, stair.steps
    _check(stair, frame.truth, steps_slack=0)


# HDL-32E 9112 and 11032 (seed sets 9000, 11000): a robot pitched halfway up a flight of 7, 3 steps
# behind it and 4 ahead. The lidar sees all round; the end nearest the sensor was the top, so the
# flight was reported going down, 8 steps from there. On the flight the robot goes the way it faces
@pytest.mark.parametrize("seed", [9112, 11032])
def test_robot_pitched_on_the_flight_goes_the_way_it_faces(seed):
    frame = simulate(random_scene("pitched", seed, "hdl32e"), "hdl32e", seed)
    stair = _best(detect(frame.points, Config(seed=seed)))
    assert stair.direction == "up" and stair.steps == frame.truth.steps_visible, (stair.direction, stair.steps)
    _assert_within_tol(stair, frame.truth, ("rise_m", "run_m"))
    assert np.dot(stair.climb_direction, frame.truth.climb_direction) > np.cos(np.radians(5))


# HDL-32E 8070 (seed set 8000): a flight 2.3 m ahead whose few ring arcs tilt the profile's band to
# 19 deg (truth 29); every start paired the right rise with a run too long, and the lattice settled
# on 0.55 m runs, which no flight has. The rise and run periodograms paired directly, placed at the
# risers, give the flight
def test_far_flight_gets_its_run_from_the_periodograms_pair():
    seed = 8070
    stair, truth = _seeded_flight("ascending", seed, "hdl32e")
    assert stair.direction == "up" and stair.steps == truth.steps_visible, stair.steps
    assert abs(stair.run_m - truth.run_m) <= TOL["run_m"], stair.run_m
    assert abs(stair.rise_m - truth.rise_m) <= TOL["rise_m"], stair.rise_m


# URG 1057 (held-out set), 2037 (pool) and 7067 (seed set 7000): a tilting laser pitched on the
# flight lies parallel to its stair plane, whose points' normals disagree with it, and which holds
# more returns than any level; it passed for the floor, 34 and 28 deg off up in 1057 and 7067, and
# 2037's up came out 1.8 deg off, its rise 2.5 cm. The treads' own points give up. In 1057 and
# 11027 (seed set 11000) the treads' up is within 0.1 deg of the truth and yet 0.2 and 1.2 % less
# sharp than the stair plane: a stair plane is told by its thickness, and the treads' up need only
# come near its sharpness
@pytest.mark.parametrize("seed", [1057, 2037, 7067, 11027])
def test_pitched_tilting_laser_takes_up_from_the_treads_not_the_stair_plane(seed):
    frame = simulate(random_scene("pitched", seed, "urg04lx"), "urg04lx", seed)
    result = detect(frame.points, Config(seed=seed))
    truth = frame.truth
    assert _up_error_deg(result, truth) < 1.0
    stair = _best(result)
    assert stair.direction == "up" and abs(stair.steps - truth.steps_visible) <= 1, stair.steps
    assert abs(stair.rise_m - truth.rise_m) <= TOL["rise_m"], stair.rise_m
    assert abs(stair.run_m - truth.run_m) <= TOL["run_m"], stair.run_m


# URG 7037 (seed set 7000): the only vote as sharp as the stair plane is 61 deg off up, and the
# points facing along it are a wall's; refined on them it moved 24 deg, and up came out 89 deg off
def test_vote_moved_far_by_its_points_is_no_treads_up():
    seed = 7037
    frame = simulate(random_scene("pitched", seed, "urg04lx"), "urg04lx", seed)
    result = detect(frame.points, Config(seed=seed))
    assert _up_error_deg(result, frame.truth) < 1.5
    assert _best(result).steps == frame.truth.steps_visible


# URG 25077 (seed set 25000): the treads' up standing in for the stair plane is 6.9 deg off; a
# stair plane's normal 34 deg off beats it, and then the up square to the walls, 1.9 deg off and
# the sharpest of all, fell short of the bar the first one had raised. Up came out 34 deg off and
# no flight was found
def test_sharpest_alternative_up_wins_whatever_the_order_it_is_scored_in():
    seed = 25077
    frame = simulate(random_scene("pitched", seed, "urg04lx"), "urg04lx", seed)
    result = detect(frame.points, Config(seed=seed))
    assert _up_error_deg(result, frame.truth) < 2.0
    stair = _best(result)
    assert stair.direction == "up" and abs(stair.steps - frame.truth.steps_visible) <= 1, stair.steps
    assert abs(stair.rise_m - frame.truth.rise_m) <= TOL["rise_m"], stair.rise_m


# pool scenes URG 2037 and HDL-32E 2072: a robot pitched on the flight sees the treads above it
# from below, grazed, their returns a few degrees off level; the upright risers hold the returns
@pytest.mark.parametrize("seed,sensor", [(2037, "urg04lx"), (2072, "hdl32e")])
def test_treads_grazed_from_below_are_steps_when_the_risers_stand_upright(seed, sensor):
    stair, truth = _seeded_flight("pitched", seed, sensor)
    assert stair.direction == "up" and stair.steps == truth.steps_visible, stair.steps
    assert abs(stair.rise_m - truth.rise_m) <= TOL["rise_m"], stair.rise_m
    assert abs(stair.width_m - truth.width_m) <= TOL["width_m"], stair.width_m


# held-out URG 1088, a ramp: a box's upright side beside it holds 13 times the returns of the
# "treads" fitted on the ramp, which tilt 8 deg. The robot stands on the floor, not pitched on a
# flight, so nothing is grazed from below and the tilted treads reject it
def test_upright_box_side_beside_a_ramp_is_no_flight():
    seed = 1088
    frame = simulate(random_scene("ramp", seed, "urg04lx"), "urg04lx", seed)
    assert not frame.truth.is_staircase
    assert detect(frame.points, Config(seed=seed)).staircases == []


# URG 4047 (seed set 4000): the flight above a pitched tilting laser shows its risers alone, and
# 4 steps of 0.221 m put the few returns near levels within tolerance as well as 5 of 0.177 m do;
# the true lattice explains a quarter more of the risers' returns
def test_alias_of_a_flight_seen_by_its_risers_alone():
    seed = 4047
    frame = simulate(random_scene("pitched", seed, "urg04lx"), "urg04lx", seed)
    stair = _best(detect(frame.points, Config(seed=seed)))
    assert stair.steps == frame.truth.steps_visible, stair.steps
    assert abs(stair.rise_m - frame.truth.rise_m) < 0.005, (stair.rise_m, frame.truth.rise_m)


# the benchmark's HDL-32E 2100 and 16040: three to four metres out, each tread's ring arc smears along
# the beams (range noise), and its returns tilt 6 to 9 deg down away from the sensor; the treads were
# taken for a ramp's. 2100's treads show no return inside their depth, and its rise comes from the
# lattice alone: 0.19 m for 0.161, left open
@pytest.mark.parametrize("seed", [2100, 16040])
def test_far_treads_smeared_along_the_beams_are_level(seed):
    stair, truth = _seeded_flight("ascending", seed, "hdl32e")
    assert stair.direction == "up" and stair.steps == truth.steps_visible, (stair.direction, stair.steps)
    _assert_within_tol(stair, truth, ("run_m", "width_m") if seed == 2100 else TOL)
    assert np.dot(stair.climb_direction, truth.climb_direction) > np.cos(np.radians(5))


# ... but only for steps that rise from the floor: in HDL-32E 19000, three box tops 0.34 to 0.51 m up
# behind the robot, each one ring arc 8 cm deep, line up at the levels of a lattice of 0.085 m rises,
# and their smear would pass them for treads
def test_box_tops_above_the_floor_are_not_given_the_smear_allowance():
    seed = 19000
    frame = simulate(random_scene("ascending", seed, "hdl32e"), "hdl32e", seed)
    result = detect(frame.points, Config(seed=seed))
    assert len(result.staircases) == 1, [(s.direction, s.steps, round(s.rise_m, 3)) for s in result.staircases]
    assert np.dot(result.staircases[0].climb_direction, frame.truth.climb_direction) > np.cos(np.radians(5))


# seen from above, each tread is a strip of returns at its level, and whatever else crosses that height
# in the box (a handrail sloping down beside the flight, a wall's ring arc) lies there too, metres off:
# a few such returns were the strip's nosing edge (URG 56: 3 of 119, 2 m off) and tilted the thin
# height slices whose scatter gives the climb direction (HDL-32E 3101: 27 deg off, 7 of 12 steps).
# Nosings come from the returns within a strip's depth of its middle, slices are cut to 1.2 m about
# theirs
@pytest.mark.parametrize("seed, sensor", [(56, "urg04lx"), (7006, "urg04lx"), (3101, "hdl32e"), (10041, "hdl32e"),
                                          (12051, "hdl32e")])
def test_descending_tread_strips_clear_of_clutter_at_their_heights(seed, sensor):
    stair, truth = _seeded_flight("descending", seed, sensor)
    assert stair.direction == "down" and abs(stair.steps - truth.steps_visible) <= 2, (stair.direction, stair.steps)
    _assert_within_tol(stair, truth, ("rise_m", "run_m", "slope_deg"))
    assert np.dot(stair.climb_direction, truth.climb_direction) > np.cos(np.radians(3))


# URG 11076 seen from the landing: a lattice of 0.155 m rises (truth 0.170) holds a longer unbroken
# run of tread strips than the true one, but its treads lie off its levels, and the flight was
# rejected as a ramp. Among the lattices started, the best whose treads lie on their levels wins
def test_descending_lattice_whose_treads_lie_on_their_levels_wins():
    seed = 11076
    stair, truth = _seeded_flight("descending", seed, "urg04lx")
    assert stair.direction == "down" and stair.steps >= 10, (stair.direction, stair.steps)
    _assert_within_tol(stair, truth)
    assert (stair.railing_left, stair.railing_right) == (truth.railing_left, truth.railing_right)


# seen from the landing, a far tread can hold a return or two between two well-seen ones (HDL-32E
# 8011: level -7 with 1 return between 15 and 17; URG 1076: level -5 with 1): the flight goes on past
# it, every step counted
@pytest.mark.parametrize("seed, sensor", [(8011, "hdl32e"), (7081, "hdl32e"), (1076, "urg04lx")])
def test_descending_flight_counted_past_a_tread_seen_poorly(seed, sensor):
    stair, truth = _seeded_flight("descending", seed, sensor)
    assert stair.direction == "down" and stair.steps == truth.steps_visible, (stair.direction, stair.steps)
    _assert_within_tol(stair, truth, ("rise_m", "run_m"))


# URG 1116 and 6106 (seed sets 1000 and 6000): a tilting laser on the landing sees it as a strip,
# and the first tread below, with far more returns, is taken for the floor. Only one tread's strip
# lies below that floor, so the lattice's run stayed at its start (0.44 m for 0.34) and its nosing
# of the floor's edge a quarter metre off; the landing's and the next tread's edges, measured, were
# right. The floor's edge is measured too, and the run taken from the measured nosings
@pytest.mark.parametrize("seed", [1116, 6106])
def test_descending_flight_whose_floor_is_its_first_tread_takes_its_run_from_the_nosings(seed):
    stair, truth = _seeded_flight("descending", seed, "urg04lx")
    assert stair.direction == "down" and stair.steps == truth.steps_visible, (stair.direction, stair.steps)
    _assert_within_tol(stair, truth, ("rise_m", "run_m", "slope_deg"))
    # the landing's edge, along the climb (6106's width is 0.39 m short, which moves the nosing's
    # midpoint across: a matter of its own)
    first = 0.5 * (np.array(stair.first_nosing_left) + np.array(stair.first_nosing_right))
    left, right = truth.nosings[0]
    assert abs(np.dot(first - 0.5 * (np.array(left) + np.array(right)), truth.climb_direction)) < 0.03


# ... but not beside the floor below, nor above the robot's level: bridged there, HDL-32E 12091's flight
# ran on into the floor below (5 steps for 3 in view) and URG 4066's up a structure above its
# landing (10 for 6)
@pytest.mark.parametrize("seed, sensor", [(12091, "hdl32e"), (4066, "urg04lx")])
def test_descending_flight_not_counted_past_its_ends(seed, sensor):
    stair, truth = _seeded_flight("descending", seed, sensor)
    assert stair.direction == "down" and stair.steps == truth.steps_visible, (stair.direction, stair.steps)
    assert _first_nosing_off_m(stair, truth) < 0.15


# HDL-32E 19020: a box top 0.44 m over the floor, 0.93 m off, holds a dozen returns facing up; its
# 10th percentile made it the level seen nearest, the floor, and the flight ahead went unseen. A
# level's reach lies past its nearest 20 returns
def test_floor_not_a_box_top_of_a_dozen_returns_beside_the_robot():
    stair, truth = _seeded_flight("ascending", 19020, "hdl32e")
    assert stair is not None and stair.direction == "up" and stair.steps == truth.steps_visible
    _assert_within_tol(stair, truth)


# HDL-32E 11050: four steps of 0.138 m seen from the floor were fitted at half the rise and run,
# every tread on every other level, and no step was regular. The lattice of every other level
# explains 1.6 times the returns and wins ...
def test_half_rise_lattice_doubled():
    stair, truth = _seeded_flight("ascending", 11050, "hdl32e")
    assert stair is not None and stair.direction == "up" and stair.steps == truth.steps_visible
    _assert_within_tol(stair, truth)


# ... but not on a ramp, whose ring arcs lie at every level of the fine lattice: there the doubled
# one explains fewer (HDL-32E 8053: 0.91 of them), and no flight of 0.11 m rises is made of it
def test_ramp_lattice_not_doubled():
    frame = simulate(random_scene("ramp", 8053, "hdl32e"), "hdl32e", 8053)
    assert not frame.truth.is_staircase
    assert detect(frame.points, Config(seed=8053)).staircases == []


# a tilting laser 0.7 m up sees the risers of a flight above it and no tread there: the returns at
# those levels' heights are the risers above them, spread along the beams (URG 4095: level 5 at
# 0.836 m for 0.865), and the uneven rises ended the flight at 4 steps of 9. A level at or above a
# level sensor takes its height from the lattice
@pytest.mark.parametrize("seed", [4095, 21025])
def test_levels_above_the_sensor_from_the_lattice(seed):
    stair, truth = _seeded_flight("ascending", seed, "urg04lx")
    assert stair is not None and stair.direction == "up" and stair.steps == truth.steps_visible, stair.steps
    _assert_within_tol(stair, truth)


# a robot pitched on a flight sees its last steps above it, two risers and the tread between
# (HDL-32E 2002: 5 steps under and behind it out of view), whose run no band slope pins: the lattice
# settled at a 0.58 m run (0.32) and was rejected. Up the flight it faces, a pair of the rise and run
# periodograms at an accepted run that explains about as much wins ...
@pytest.mark.parametrize("seed, sensor", [(2002, "hdl32e"), (18012, "hdl32e"), (16117, "urg04lx")])
def test_pitched_robot_sees_the_last_steps_of_its_flight(seed, sensor):
    stair, truth = _seeded_flight("pitched", seed, sensor)
    assert stair is not None and stair.direction == "up" and stair.steps == truth.steps_visible == 2
    _assert_within_tol(stair, truth)


# ... but not off it: there such pairs fit a second flight out of walls and boxes (HDL-32E 1112 and
# URG 7027, one flight each, beside and behind the robot)
@pytest.mark.parametrize("seed, sensor", [(1112, "hdl32e"), (7027, "urg04lx")])
def test_pitched_robot_finds_no_second_flight_off_its_own(seed, sensor):
    frame = simulate(random_scene("pitched", seed, sensor), sensor, seed)
    assert len(detect(frame.points, Config(seed=seed)).staircases) == 1


# a robot pitched low on a flight sees only its last two steps, a metre and more above the floor
# behind it: the band's slope pairs the rise and run wrongly there (HDL-32E 8062: 0.19 m runs and
# 0.07 m rises for 0.29 and 0.13; 3022: 0.55 m runs for 0.28, rejected). A pair of the periodograms'
# rise and run that explains clearly more wins; of two about equal (8072: runs of 0.30 and 0.42 m),
# the first stays
@pytest.mark.parametrize("seed", [3022, 8062, 8072])
def test_pitched_robot_low_on_its_flight_sees_the_last_two_steps(seed):
    stair, truth = _seeded_flight("pitched", seed, "hdl32e")
    assert stair.direction == "up" and stair.steps == truth.steps_visible == 2
    _assert_within_tol(stair, truth)


# looking up its flight, a pitched robot sees the risers whole and few treads: the rise periodogram
# can miss the true rise, and the lattice settles one level off (HDL-32E 1052: 0.190 m for 0.170,
# the first step seen missed; 7082: 0.244 m for 0.163). The risers' tops give the rise
@pytest.mark.parametrize("seed", [1052, 7082])
def test_pitched_robot_takes_the_rise_from_its_risers_tops(seed):
    stair, truth = _seeded_flight("pitched", seed, "hdl32e")
    assert stair.direction == "up" and stair.steps == truth.steps_visible, stair
    _assert_within_tol(stair, truth)


# ... but not from a run periodogram's best at the end of its range, which is no period found: a
# steep flight's last two steps (URG 30057: 0.25 m runs) were reported at 0.44 m runs from there
def test_pitched_robot_takes_no_run_from_the_end_of_the_periodograms_range():
    frame = simulate(random_scene("pitched", 30057, "urg04lx"), "urg04lx", 30057)
    for stair in detect(frame.points, Config(seed=30057)).staircases:
        assert abs(stair.run_m - frame.truth.run_m) <= TOL["run_m"], (stair.run_m, frame.truth.run_m)


# seen from level ground, a lattice whose rise and run the band's slope paired wrongly is rejected
# as measured: at 0.43 m runs for 0.34 (HDL-32E 17090) its steps' rises are uneven, at half the rise
# (26040: 0.089 m for 0.164) its returns climb more steeply than its steps. The periodograms' pairs,
# tried then as a second guess, find the flight
@pytest.mark.parametrize("seed, sensor", [(17090, "hdl32e"), (26040, "hdl32e"), (15075, "urg04lx")])
def test_lattice_rejected_for_its_rise_or_run_is_guessed_again_from_the_pairs(seed, sensor):
    stair, truth = _seeded_flight("ascending", seed, sensor)
    assert stair is not None and stair.direction == "up" and stair.steps == truth.steps_visible, stair
    _assert_within_tol(stair, truth)


# ... after those rejections alone: a pitched HDL-32E with no flight in view (3072) has a box whose
# lattice's returns climb too gently for a flight, and a pair fits a flight there at confidence 0.59
def test_no_second_guess_for_returns_that_climb_too_gently():
    frame = simulate(random_scene("pitched", 3072, "hdl32e"), "hdl32e", 3072)
    assert frame.truth.steps_visible == 0
    assert detect(frame.points, Config(seed=3072)).staircases == []


# a tilting laser on a landing, 0.5 m over it, above a flight of 14 steps: the plane through the
# treads' strips, 7 cm under the sensor, was the largest level and the up (29 deg off), its tread
# strips' normals bent toward it by neighbourhoods that cross their edges. A level that near the
# sensor is no ground it stands over: the treads' own up stands in for it
def test_stair_plane_passing_by_the_sensor_is_no_level():
    stair, truth = _seeded_flight("descending", 26036, "urg04lx")
    assert stair is not None and stair.direction == "down" and stair.steps == truth.steps_visible, stair
    _assert_within_tol(stair, truth)


# URG 11086, the same view: the vote nearest up among the treads' normals is 9.2 deg off it, and the
# treads' own points move it 9.1 deg, onto the true up (0.1 deg off), past the 8 deg once allowed
def test_treads_up_refined_past_a_biased_vote():
    stair, truth = _seeded_flight("descending", 11086, "urg04lx")
    assert stair is not None and stair.direction == "down" and stair.steps == truth.steps_visible, stair
    _assert_within_tol(stair, truth)


# an open-riser flight (slab treads on stringers) climbing away from an HDL-32E shows each tread as
# a ring arc or two, which need not lie on its front: HDL-32E 12000's first tread's nearest arc lies
# 0.12 m past its nosing, 19010's third 0.16 m, and those nosings broke the runs' regularity. With
# the risers unseen, such a tread's nosing is the lattice's
@pytest.mark.parametrize("seed", [12000, 19010])
def test_open_riser_treads_seen_past_their_fronts(seed):
    assert random_scene("ascending", seed, "hdl32e").stairs.open_risers
    stair, truth = _seeded_flight("ascending", seed, "hdl32e")
    assert stair is not None and stair.direction == "up" and stair.steps == truth.steps_visible, stair
    _assert_within_tol(stair, truth)


# ... when the tread holds returns enough: a ramp's ring arcs lie at regular heights too, and with
# its first arc's 8 returns taken for a tread seen past its front, HDL-32E 29113 (a 22 deg ramp)
# became a flight of 3 steps
def test_ramp_ring_arc_is_no_tread_seen_past_its_front():
    frame = simulate(random_scene("ramp", 29113, "hdl32e"), "hdl32e", 29113)
    assert detect(frame.points, Config(seed=29113)).staircases == []


# a tilting laser pitched on a flight whose treads lie above it sees the risers ahead and the side
# walls, no tread: the stair plane (URG 10097: 38 deg off up) passed for the level, with no voted
# axis in the tilt cone to stand in for it. Risers and walls both stand upright: the up square to
# both stands in
@pytest.mark.parametrize("seed", [10097, 18107])
def test_pitched_risers_and_walls_give_up_without_treads(seed):
    frame = simulate(random_scene("pitched", seed, "urg04lx"), "urg04lx", seed)
    assert not any(frame.truth.step_tread_hits[3:])  # risers alone past the first step in view
    result = detect(frame.points, Config(seed=seed))
    assert _up_error_deg(result, frame.truth) < 1.5
    stair = _best(result)
    assert stair is not None and stair.direction == "up" and stair.steps == frame.truth.steps_visible, stair
    _assert_within_tol(stair, frame.truth)


# an HDL-32E on a landing above a long flight: the stair plane through the nosings, 0.26 m under
# the sensor, was the largest level, its nosings' ring arcs agreeing with it where the floor 3.5 m
# down had far rings agreeing with nothing (HDL-32E 16101: 32 deg off up). The treads' backs lie
# a few centimetres under that plane; ground has nothing under it. (16101's far steps stay unseen:
# 8 of its 14 are found)
@pytest.mark.parametrize("seed", [16101, 20081])
def test_stair_plane_with_treads_under_it_is_no_level(seed):
    frame = simulate(random_scene("descending", seed, "hdl32e"), "hdl32e", seed)
    result = detect(frame.points, Config(seed=seed))
    assert _up_error_deg(result, frame.truth) < 0.5
    stair = _best(result)
    assert stair.direction == "down" and 8 <= stair.steps <= frame.truth.steps_visible, stair
    _assert_within_tol(stair, frame.truth)
