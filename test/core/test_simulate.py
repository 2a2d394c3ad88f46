"""The scene simulator: sensor models against their data sheets, ground truth against the specs."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from stair_detector.config import Config
from stair_detector.errors import StairDetectorError
from stair_detector.simulate import (KINDS, SENSORS, URG_BEAMS, VISIBLE_MIN_HITS, SceneSpec, SimulationError,
                                     StairSpec, build_mesh, random_scene, scan_hdl32e, scan_tilting_urg, simulate,
                                     simulate_drive, validate_spec)
from stair_detector.simulate.scenes import (BOX, FLOOR, LANDING, RAILING, RISER, TREAD, flight_pose_W, pose,
                                            transform)
from stair_detector.simulate.truth import step_seen

# HDL-32E user's manual, vertical angle of each laser, lowest first.
MANUAL_DEG = [-30.67, -29.33, -28.00, -26.67, -25.33, -24.00, -22.67, -21.33, -20.00, -18.67, -17.33, -16.00,
              -14.67, -13.33, -12.00, -10.67, -9.33, -8.00, -6.67, -5.33, -4.00, -2.67, -1.33, 0.00,
              1.33, 2.67, 4.00, 5.33, 6.67, 8.00, 9.33, 10.67]


def room_spec(**stairs) -> SceneSpec:
    s = dict(rise_m=0.17, run_m=0.29, width_m=1.2, steps=6, landing_depth_m=1.5, start_distance_m=2.5)
    s.update(stairs)
    return SceneSpec(kind="ascending", stairs=StairSpec(**s), room=True, clutter_boxes=0, sensor_height_m=0.8, seed=5)


@pytest.fixture(scope="module")
def room_frame():
    return simulate(room_spec(), "hdl32e")


def test_hdl32e_rings_and_vertical_angles(room_frame):
    f = room_frame
    ring = f.fields["ring"]
    assert ring.dtype == np.uint16 and f.fields["intensity"].dtype == np.float32
    assert f.points.dtype == np.float64 and f.points.shape[1] == 3
    assert sorted(np.unique(ring)) == list(range(32))
    elev = np.degrees(np.arctan2(f.points[:, 2], np.hypot(f.points[:, 0], f.points[:, 1])))
    for k in range(32):
        assert np.max(np.abs(elev[ring == k] - MANUAL_DEG[k])) < 0.05, k
    # a closed room returns nearly every one of the 32 x 2170 beams
    assert 60000 <= len(f.points) <= 32 * 2170
    r = np.linalg.norm(f.points, axis=1)
    assert r.min() >= 0.5 and r.max() <= 70.0
    assert np.all(np.isfinite(f.fields["intensity"])) and f.fields["intensity"].min() >= 0


def test_hdl32e_azimuth_resolution(room_frame):
    f = room_frame
    floor = (f.fields["ring"] == 0)
    az = np.sort(np.degrees(np.arctan2(f.points[floor, 1], f.points[floor, 0])))
    steps = np.diff(az)
    assert np.median(steps) == pytest.approx(360.0 / 2170, abs=1e-3)


def test_hdl32e_range_noise_is_2cm(room_frame):
    f = room_frame
    d = f.points / np.linalg.norm(f.points, axis=1, keepdims=True)
    mesh = build_mesh(f.spec)
    T = f.sensor_pose_W
    import open3d as o3d
    rays = np.c_[np.broadcast_to(T[:3, 3], d.shape), d @ T[:3, :3].T].astype(np.float32)
    t = mesh.scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    err = np.linalg.norm(f.points, axis=1) - t
    ok = np.isfinite(err) & (np.abs(err) < 0.2)  # a few beams graze an edge and hit something else
    assert ok.mean() > 0.99
    assert abs(np.mean(err[ok])) < 0.002
    assert np.std(err[ok]) == pytest.approx(0.02, rel=0.05)


def test_truth_equals_spec_and_geometry(room_frame):
    t = room_frame.truth
    s = room_frame.spec.stairs
    assert t.is_staircase and t.direction == "up"
    assert (t.rise_m, t.run_m, t.width_m, t.steps_total) == (s.rise_m, s.run_m, s.width_m, s.steps)
    assert t.slope_deg == pytest.approx(math.degrees(math.atan(s.rise_m / s.run_m)))
    assert t.height_m == pytest.approx(s.steps * s.rise_m)
    assert t.visible_height_m == pytest.approx(t.steps_visible * s.rise_m)
    # level sensor 0.8 m above the floor, flight straight ahead: everything is known in closed form
    pitch_free = np.array(t.up)
    assert np.allclose(pitch_free, [0, 0, 1], atol=1e-9)
    assert np.allclose(t.floor_plane, [0, 0, 1, 0.8], atol=1e-9)
    assert np.allclose(t.climb_direction, [1, 0, 0], atol=1e-9)
    assert np.allclose(t.first_nosing_left, [2.5, 0.6, 0.17 - 0.8], atol=1e-9)
    assert np.allclose(t.first_nosing_right, [2.5, -0.6, 0.17 - 0.8], atol=1e-9)
    assert len(t.nosings) == s.steps and np.allclose(t.nosings[-1][0], [2.5 + 5 * 0.29, 0.6, 6 * 0.17 - 0.8])
    assert t.steps_visible == s.steps and t.first_visible_step == 1
    assert len(t.step_riser_hits) == s.steps and min(t.step_riser_hits) >= VISIBLE_MIN_HITS
    d = json.loads(json.dumps(t.to_dict()))
    assert d["rise_m"] == 0.17 and d["direction"] == "up" and d["railing_left"] is False


def test_labelled_points_lie_on_their_surfaces(room_frame):
    f = room_frame
    s = f.spec.stairs
    pts_F = transform(np.linalg.inv(flight_pose_W(f.spec)), transform(f.sensor_pose_W, f.points))
    tread = f.labels == TREAD
    assert tread.sum() > 50
    # noise is along the beam; a tread point's height error is at most a few sigma times sin(elevation)
    assert np.allclose(pts_F[tread, 2], f.steps[tread] * s.rise_m, atol=0.05)
    riser = f.labels == RISER
    assert np.allclose(pts_F[riser, 0], (f.steps[riser] - 1) * s.run_m, atol=0.08)
    floor = f.labels == FLOOR
    assert np.abs(transform(f.sensor_pose_W, f.points[floor])[:, 2]).max() < 0.05


def test_yawed_offset_flight_truth():
    spec = room_spec(yaw_deg=20.0, lateral_offset_m=0.4)
    t = simulate(spec).truth
    yaw = math.radians(20.0)
    assert np.allclose(t.climb_direction, [math.cos(yaw), math.sin(yaw), 0], atol=1e-9)
    left = np.array([2.5, 0.4, 0.17 - 0.8]) + 0.6 * np.array([-math.sin(yaw), math.cos(yaw), 0])
    assert np.allclose(t.first_nosing_left, left, atol=1e-9)
    assert t.first_nosing_left[1] > t.first_nosing_right[1]


def test_steps_above_the_top_beam_are_not_visible():
    spec = room_spec(rise_m=0.2, run_m=0.25, steps=14, start_distance_m=3.0, landing_depth_m=1.0)
    spec.ceiling_height_m = 5.5
    t = simulate(spec).truth
    assert t.steps_total == 14
    assert 2 <= t.steps_visible < t.steps_total
    assert t.step_riser_hits[-1] + t.step_tread_hits[-1] < VISIBLE_MIN_HITS
    assert t.visible_height_m < t.height_m


def test_descending_truth():
    stairs = StairSpec(rise_m=0.16, run_m=0.32, width_m=1.4, steps=7, landing_depth_m=3.0, start_distance_m=1.0,
                       railing="left")
    spec = SceneSpec(kind="descending", stairs=stairs, room=True, sensor_height_m=0.8, sensor_pitch_deg=-6.0, seed=2)
    f = simulate(spec)
    t = f.truth
    assert t.is_staircase and t.direction == "down"
    assert t.steps_total == 7 and t.steps_visible >= 3
    # the sensor stands on the landing: its floor is 0.8 m below; the climb direction points back at it
    up = np.array(t.up)
    assert np.dot(t.floor_plane[:3], up) == pytest.approx(1.0)
    assert t.floor_plane[3] == pytest.approx(0.8)
    assert np.dot(t.climb_direction, [1, 0, 0]) < -0.9
    n1 = np.array(t.first_nosing_left)
    assert np.dot(n1, up) == pytest.approx(-0.8, abs=1e-9)  # the drop edge is on the robot's floor
    assert t.first_nosing_left[1] > t.first_nosing_right[1]
    # the StairSpec's "left" is the climbing left: seen from the top it is on the right
    assert t.railing_right is True and t.railing_left is False
    # nosing k is k-1 rises below the first, one run farther away
    n2 = np.array(t.nosings[1][0])
    assert np.dot(n2 - n1, up) == pytest.approx(-0.16)
    assert np.linalg.norm((n2 - n1) - np.dot(n2 - n1, up) * up) == pytest.approx(0.32)
    # from above, the treads are seen and the risers face away
    assert sum(t.step_tread_hits) > 100 and sum(t.step_riser_hits) == 0


def test_step_seen_is_the_detectors_rule():
    assert step_seen(VISIBLE_MIN_HITS, 0, 0)  # a riser alone
    assert not step_seen(VISIBLE_MIN_HITS - 1, 0, 0)
    # two levels of a few returns each: a far tread seen from the landing above
    assert step_seen(0, 4, 4) and not step_seen(0, 3, 40) and not step_seen(0, 40, 3)
    # the landing the robot stands on is the detector's floor: the tread below must be seen alone
    assert step_seen(0, 900, 8, standing_level="upper") and not step_seen(0, 900, 7, standing_level="upper")
    assert step_seen(0, 8, 900, standing_level="lower") and not step_seen(0, 7, 900, standing_level="lower")


def test_visibility_uses_the_detectors_default_step_points():
    assert VISIBLE_MIN_HITS == Config().stairs.min_step_points


def test_pitched_step_whose_riser_is_hidden_under_the_sensor_is_visible():
    # tilting laser pitched on a flight: the first step ahead shows its tread (2103 returns) but
    # neither its riser nor the level before it, which lie under the sensor; the detector counts it
    t = simulate(random_scene("pitched", 2037, "urg04lx"), "urg04lx", 2037).truth
    first = t.first_visible_step - 1
    assert t.step_riser_hits[first] == 0 and t.step_tread_hits[first] >= VISIBLE_MIN_HITS
    assert t.step_riser_hits[first + 1] >= VISIBLE_MIN_HITS and t.steps_visible == 7


def test_far_descending_steps_count_with_their_levels_together():
    # HDL-32E from a landing: the flight's 13 steps carry on down, the last treads hit 6 to 8 times
    t = simulate(random_scene("descending", 6071, "hdl32e"), "hdl32e", 6071).truth
    assert t.steps_total == 13 and t.steps_visible == 13
    assert min(t.step_tread_hits) < VISIBLE_MIN_HITS and sum(t.step_riser_hits) == 0


def test_pitched_up_vector_tilts_with_the_pitch():
    spec = random_scene("pitched", 4)
    assert 15 <= spec.sensor_pitch_deg <= 35
    t = simulate(spec).truth
    up = np.array(t.up)
    tilt = math.degrees(math.acos(up[2]))
    # roll stays zero for pitched scenes up to the small random roll; the pitch dominates
    expected = math.degrees(math.acos(math.cos(math.radians(spec.sensor_pitch_deg))
                                      * math.cos(math.radians(spec.sensor_roll_deg))))
    assert tilt == pytest.approx(expected, abs=1e-6)
    assert up[0] > 0  # nose up: gravity up leans towards the sensor's +x
    assert t.is_staircase and t.direction == "up"
    assert t.first_step_index >= 2  # the robot stands on the flight
    assert t.steps_ahead == t.steps_total - t.first_step_index + 1


def test_pitched_exact():
    spec = SceneSpec(kind="pitched", stairs=StairSpec(steps=10), sensor_pitch_deg=25.0, sensor_height_m=0.6, seed=1)
    t = simulate(spec).truth
    assert np.allclose(t.up, [math.sin(math.radians(25)), 0, math.cos(math.radians(25))], atol=1e-9)
    assert t.first_step_index == 2 and t.steps_visible >= 2


def test_urg_sweep_raw_data_and_reprojection():
    spec = random_scene("ascending", 3, "urg04lx")
    f = simulate(spec, "urg04lx")
    sw = f.sweep
    S = len(sw.stamps_s)
    assert sw.ranges.shape == (S, URG_BEAMS) == (S, 683) and sw.ranges.dtype == np.float32
    assert 100 <= S <= 200
    finite = np.isfinite(sw.ranges)
    assert finite.any() and np.all(np.isinf(sw.ranges[~finite]))
    assert sw.ranges[finite].min() >= 0.02 and sw.ranges[finite].max() <= 5.6
    assert sw.range_min == 0.02 and sw.range_max == 5.6
    assert sw.angle_min == pytest.approx(-math.radians(120))
    assert sw.angle_min + 682 * sw.angle_increment == pytest.approx(math.radians(120))
    assert np.allclose(np.diff(sw.stamps_s), 0.1)
    assert sw.laser_poses_base.shape == (S, 4, 4)
    # the tilt nods one way through the sweep, the laser 0.1 m above the base on the tilt axis
    pitch = np.degrees(np.arcsin(sw.laser_poses_base[:, 2, 0]))
    assert pitch[0] == pytest.approx(-45) and pitch[-1] == pytest.approx(15) and np.all(np.diff(pitch) > 0)
    assert np.allclose(np.linalg.norm(sw.laser_poses_base[:, :3, 3], axis=1), 0.1)
    # rebuild the cloud scan by scan from the raw data alone
    rebuilt = []
    angles = sw.angle_min + sw.angle_increment * np.arange(683)
    for i in range(S):
        ok = np.isfinite(sw.ranges[i])
        r = sw.ranges[i, ok].astype(np.float64)
        local = np.c_[r * np.cos(angles[ok]), r * np.sin(angles[ok]), np.zeros(ok.sum()), np.ones(ok.sum())]
        rebuilt.append((sw.laser_poses_base[i] @ local.T).T[:, :3])
    rebuilt = np.concatenate(rebuilt)
    assert rebuilt.shape == f.points.shape
    assert np.allclose(rebuilt, f.points, atol=1e-9)
    assert np.allclose(sw.to_points(), f.points, atol=1e-9)
    assert f.truth.frame == "base" and f.truth.is_staircase
    dense = simulate(spec, "urg04lx", urg_options={"scans_per_sweep": 120, "tilt_min_deg": -30.0})
    assert dense.sweep.ranges.shape == (120, 683) and dense.sweep.tilt_deg[0] == -30.0
    assert len(f.labels) == len(f.points)


def test_urg_noise_model():
    # a wall 0.8 m and a wall 4 m ahead: sigma 1 cm below 1 m, 1 % of the range beyond
    spec = SceneSpec(kind="room", stairs=None, room=False, sensor_height_m=0.5, seed=0)
    mesh = build_mesh(spec)
    for dist, sigma in ((0.8, 0.01), (4.0, 0.04)):
        import open3d as o3d
        from stair_detector.simulate.scenes import _Builder
        b = _Builder()
        b.poly([[dist, -20, -1], [dist, 20, -1], [dist, 20, 5], [dist, -20, 5]], 5)
        scene = o3d.t.geometry.RaycastingScene()
        v = np.concatenate(b.verts)
        scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(np.asarray(b.tris, np.uint32)))
        mesh.scene = scene
        mesh.labels = np.full(2, 5, np.uint8)
        mesh.steps = np.zeros(2, np.int16)
        sw = scan_tilting_urg(mesh, pose((0, 0, 0.5)), np.random.default_rng(1), tilt_min_deg=-0.5, tilt_max_deg=0.5,
                              scans_per_sweep=40)
        mid = sw.ranges[:, 341]  # the beam straight ahead hits the wall at dist
        assert np.std(mid - dist) == pytest.approx(sigma, rel=0.3)
        assert abs(np.mean(mid - dist)) < sigma / 2


def test_room_and_ramp_are_not_staircases():
    for kind in ("room", "ramp"):
        f = simulate(random_scene(kind, 1))
        d = f.truth.to_dict()
        assert d["is_staircase"] is False
        for key in ("direction", "rise_m", "run_m", "width_m", "steps_total", "steps_visible", "slope_deg",
                    "first_nosing_left", "climb_direction", "step_tread_hits"):
            assert d[key] is None, (kind, key)
        assert np.allclose(d["up"], f.truth.up, atol=1e-4)
    ramp = random_scene("ramp", 2)
    assert 5 <= ramp.ramp_angle_deg <= 35 and simulate(ramp).truth.ramp_angle_deg == ramp.ramp_angle_deg


def test_determinism():
    spec = random_scene("ascending", 7)
    a, b = simulate(spec), simulate(spec)
    assert np.array_equal(a.points, b.points)
    assert np.array_equal(a.fields["ring"], b.fields["ring"])
    assert np.array_equal(a.fields["intensity"], b.fields["intensity"])
    assert a.truth.to_dict() == b.truth.to_dict()
    assert not np.array_equal(simulate(spec, seed=8).points, a.points)
    assert random_scene("pitched", 3, "urg04lx") == random_scene("pitched", 3, "urg04lx")
    assert random_scene("pitched", 3) != random_scene("pitched", 4)
    u1, u2 = simulate(random_scene("descending", 1, "urg04lx"), "urg04lx"), \
        simulate(random_scene("descending", 1, "urg04lx"), "urg04lx")
    assert np.array_equal(u1.sweep.ranges, u2.sweep.ranges, equal_nan=True)


def test_random_scene_ranges():
    for seed in range(25):
        for kind in ("ascending", "descending", "pitched"):
            for sensor in SENSORS:
                s = random_scene(kind, seed, sensor)
                validate_spec(s)
                st = s.stairs
                assert 0.13 <= st.rise_m <= 0.20 and 0.25 <= st.run_m <= 0.35 and 0.8 <= st.width_m <= 2.0
                assert 3 <= st.steps <= 14 and abs(st.yaw_deg) <= 25
                assert st.railing in ("none", "left", "right", "both") and 0.85 <= st.railing_height_m <= 1.0
                if kind == "ascending":
                    assert (1.0 <= st.start_distance_m <= 2.5) if sensor == "urg04lx" else \
                        (1.5 <= st.start_distance_m <= 4.0)
                assert 0 <= s.clutter_boxes <= 4
    kinds = {random_scene(k, 0).kind for k in KINDS}
    assert kinds == set(KINDS)


def test_mesh_labels_and_sizes():
    spec = room_spec(railing="both", railing_posts=True)
    spec.clutter_boxes = 3
    m = build_mesh(spec)
    assert len(m.labels) == len(m.triangles) == len(m.steps)
    assert set(m.steps[m.labels == TREAD]) == set(range(1, 6))
    assert set(m.steps[m.labels == RISER]) == set(range(1, 7))
    n_box = np.count_nonzero(m.labels == BOX)  # three boxes (12 triangles) or tables (5 boxes)
    assert n_box % 12 == 0 and 36 <= n_box <= 3 * 60
    assert np.count_nonzero(m.labels == LANDING) == 2
    assert len(m.triangles) < 1000
    assert len(m.mesh.triangles) == len(m.triangles)


def test_railing_height_above_the_nosing_line():
    spec = room_spec(railing="right", railing_height_m=0.9, steps=8)
    spec.sensor_height_m = 1.0
    f = simulate(spec)
    s = spec.stairs
    t = f.truth
    assert t.railing_right is True and t.railing_left is False and t.railing_height_m == 0.9
    rail = f.labels == RAILING
    assert rail.sum() > 30
    p = transform(np.linalg.inv(flight_pose_W(spec)), transform(f.sensor_pose_W, f.points[rail]))
    assert np.all(p[:, 1] < 0)  # right = -y of the flight
    on_slope = (p[:, 0] > 0.1) & (p[:, 0] < (s.steps - 1) * s.run_m - 0.1)
    above = p[on_slope, 2] - (s.rise_m + p[on_slope, 0] * s.rise_m / s.run_m)
    assert above.max() == pytest.approx(0.9, abs=0.03) and above.min() > 0.9 - 0.04 - 0.06


def test_drive_frames_approach_the_flight():
    spec = room_spec(start_distance_m=2.0)
    frames = list(simulate_drive(spec, n_frames=5, speed_mps=3.0, rate_hz=10.0, seed=3))
    assert [f.stamp_s for f in frames] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    xs = [f.truth.first_nosing_left[0] for f in frames]
    assert xs[0] == pytest.approx(2.0) and xs[1] == pytest.approx(1.7) and xs[2] == pytest.approx(1.4)
    assert xs[-1] == pytest.approx(1.0)  # stops 1 m short
    assert all(f.truth.is_staircase for f in frames)
    assert not np.array_equal(frames[-1].points, frames[-2].points)  # fresh noise while standing


@pytest.mark.parametrize("change, words", [
    (dict(rise_m=-0.1), "stairs.rise_m"),
    (dict(steps=0), "stairs.steps"),
    (dict(railing="middle"), "stairs.railing"),
    (dict(width_m=float("nan")), "stairs.width_m"),
    (dict(run_m=0.0), "stairs.run_m"),
])
def test_bad_stair_specs_are_refused(change, words):
    with pytest.raises(SimulationError, match=words.replace(".", r"\.")):
        simulate(room_spec(**change))


def test_other_simulation_errors():
    assert issubclass(SimulationError, StairDetectorError)
    with pytest.raises(SimulationError, match="kind"):
        random_scene("spiral", 0)
    with pytest.raises(SimulationError, match="sensor"):
        simulate(room_spec(), sensor="kinect")
    with pytest.raises(SimulationError, match="stairs"):
        simulate(SceneSpec(kind="ascending", stairs=None))
    with pytest.raises(SimulationError, match="landing_depth_m"):
        simulate(SceneSpec(kind="descending", stairs=StairSpec(start_distance_m=2.0, landing_depth_m=1.0)))
    with pytest.raises(SimulationError, match="ramp_angle_deg"):
        build_mesh(SceneSpec(kind="ramp", stairs=None, ramp_angle_deg=75))
    mesh = build_mesh(room_spec())
    with pytest.raises(SimulationError, match="tilt"):
        scan_tilting_urg(mesh, np.eye(4), np.random.default_rng(0), tilt_min_deg=10, tilt_max_deg=-10)
    with pytest.raises(SimulationError, match="sensor_pose_W"):
        scan_hdl32e(mesh, np.eye(3), np.random.default_rng(0))
    with pytest.raises(SimulationError, match="urg_options"):
        simulate(room_spec(), "urg04lx", urg_options={"tilt_speed": 3})
    with pytest.raises(SimulationError, match="scans_per_sweep"):
        scan_tilting_urg(mesh, np.eye(4), np.random.default_rng(0), tilt_period_s=10.0, scans_per_sweep=100)
    with pytest.raises(SimulationError, match="n_frames"):
        simulate_drive(room_spec(), 0)


def test_railing_hits_tell_a_railing_in_sight_from_one_out_of_it():
    seen = simulate(random_scene("ascending", 0, "hdl32e"), "hdl32e").truth
    assert seen.railing_left and seen.railing_right
    assert seen.railing_left_hits > 10 and seen.railing_right_hits > 10
    hidden = simulate(random_scene("ascending", 4, "urg04lx"), "urg04lx").truth
    assert hidden.railing_left and hidden.railing_right  # both railings exist ...
    assert hidden.railing_left_hits == 0 and hidden.railing_right_hits == 0  # ... and no beam reaches them
