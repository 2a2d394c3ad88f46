"""The tilting-laser assembler core: scan projection, pose interpolation, sweep cutting, bad input."""
from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from stair_detector.assembler import (AssemblerError, PoseInterpolator, SweepAssembler, invert_transform,
                                      make_transform, matrix_to_quat, project_scan, project_scans, quat_to_matrix,
                                      slerp)

# URG-04LX geometry
BEAMS = 683
ANGLE_MIN = -math.radians(120.0)
ANGLE_INC = math.radians(240.0 / (BEAMS - 1))
ANGLE_MAX = ANGLE_MIN + (BEAMS - 1) * ANGLE_INC
RANGE_MIN, RANGE_MAX = 0.02, 5.6


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_axis(axis, angle: float) -> np.ndarray:
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def tilt_pose(tilt_rad: float, height_m: float = 0.1) -> np.ndarray:
    """base <- laser of a laser nodding about the base's y axis, height_m above the axis."""
    t = np.eye(4)
    t[:3, :3] = rot_y(tilt_rad)
    t[:3, 3] = rot_y(tilt_rad) @ [0.0, 0.0, height_m]
    return t


def ranges_of(n: int, seed: int = 0, no_return: float = 0.1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.3, 5.0, (n, BEAMS)).astype(np.float32)
    r[rng.random((n, BEAMS)) < no_return] = np.inf
    return r


def add(asm: SweepAssembler, stamp: float, ranges, pose) -> object:
    return asm.add_scan(stamp, ranges, ANGLE_MIN, ANGLE_INC, RANGE_MIN, RANGE_MAX, pose, angle_max=ANGLE_MAX)


# ------------------------------------------------------------------------------ projection

def test_project_scan_geometry_and_order():
    ranges = np.array([1.0, 2.0, 3.0, 4.0])
    pts = project_scan(ranges, -math.pi / 2, math.pi / 2, 0.1, 10.0, angle_max=math.pi)
    expected = np.array([[0.0, -1.0, 0.0], [2.0, 0.0, 0.0], [0.0, 3.0, 0.0], [-4.0, 0.0, 0.0]])
    np.testing.assert_allclose(pts, expected, atol=1e-12)


def test_project_scan_drops_nan_inf_and_out_of_range():
    ranges = np.array([1.0, np.nan, np.inf, -np.inf, 0.01, 5.6, 5.7, 2.0, 0.02], dtype=np.float32)
    pts = project_scan(ranges, 0.0, 0.1, 0.02, 5.6)
    kept = np.array([0, 7, 8])  # range_min <= r < range_max, as laser_geometry
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), ranges[kept].astype(float), rtol=1e-6)
    np.testing.assert_allclose(np.arctan2(pts[:, 1], pts[:, 0]), 0.1 * kept, atol=1e-6)


def test_project_scan_all_no_return_is_empty():
    for value in (np.inf, np.nan):
        pts = project_scan(np.full(BEAMS, value), ANGLE_MIN, ANGLE_INC, RANGE_MIN, RANGE_MAX, angle_max=ANGLE_MAX)
        assert pts.shape == (0, 3)


def test_project_scan_wrong_length_rejected_with_reason():
    with pytest.raises(AssemblerError) as err:
        project_scan(np.ones(BEAMS - 1), ANGLE_MIN, ANGLE_INC, RANGE_MIN, RANGE_MAX, angle_max=ANGLE_MAX)
    message = str(err.value)
    assert "682 ranges" in message and "683 beams" in message and "angle_max" in message
    with pytest.raises(AssemblerError, match="increment"):
        project_scan(np.ones(5), 0.0, 0.0, 0.0, 1.0)
    with pytest.raises(AssemblerError, match="one-dimensional"):
        project_scan(np.ones((2, 5)), 0.0, 0.1, 0.0, 1.0)


def test_project_scans_matches_project_scan():
    r = ranges_of(5)
    pts, valid = project_scans(r, ANGLE_MIN, ANGLE_INC, RANGE_MIN, RANGE_MAX, angle_max=ANGLE_MAX)
    for i in range(5):
        np.testing.assert_allclose(pts[i][valid[i]], project_scan(r[i], ANGLE_MIN, ANGLE_INC, RANGE_MIN, RANGE_MAX))


# ------------------------------------------------------------------------------ rotations

def test_quaternion_round_trip():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1
    m = quat_to_matrix(q)
    np.testing.assert_allclose(m @ np.swapaxes(m, 1, 2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(matrix_to_quat(m), q, atol=1e-12)


def test_slerp_is_constant_speed_about_the_axis():
    axis = [1.0, -2.0, 0.5]
    q0 = matrix_to_quat(np.eye(3))
    q1 = matrix_to_quat(rot_axis(axis, 2.0))
    for u in (0.0, 0.25, 0.5, 0.9, 1.0):
        np.testing.assert_allclose(quat_to_matrix(slerp(q0, q1, u)), rot_axis(axis, 2.0 * u), atol=1e-12)
    # q and -q are one rotation: slerp takes the short way either way
    np.testing.assert_allclose(quat_to_matrix(slerp(q0, -q1, 0.5)), rot_axis(axis, 1.0), atol=1e-12)


def test_invert_transform():
    t = make_transform([1.0, 2.0, 3.0], matrix_to_quat(rot_axis([0, 1, 1], 0.7)))
    np.testing.assert_allclose(invert_transform(t) @ t, np.eye(4), atol=1e-12)


# ------------------------------------------------------------------------------ PoseInterpolator

def test_pose_interpolator_linear_translation_and_slerp():
    axis = [0.3, 1.0, -0.2]
    t0 = make_transform([0.0, 0.0, 0.0], matrix_to_quat(np.eye(3)))
    t1 = make_transform([1.0, -2.0, 4.0], matrix_to_quat(rot_axis(axis, 1.2)))
    interp = PoseInterpolator([10.0, 12.0], [t0, t1])
    mid = interp.at(10.5)
    np.testing.assert_allclose(mid[:3, 3], [0.25, -0.5, 1.0], atol=1e-12)
    np.testing.assert_allclose(mid[:3, :3], rot_axis(axis, 0.3), atol=1e-12)
    np.testing.assert_allclose(interp.at(10.0), t0, atol=1e-12)
    np.testing.assert_allclose(interp(12.0), t1, atol=1e-12)
    assert interp.at(9.999) is None and interp.at(12.001) is None and interp.at(math.nan) is None
    tfs, valid = interp.at_many([9.0, 11.0, 13.0])
    assert valid.tolist() == [False, True, False]
    np.testing.assert_allclose(tfs[0], np.eye(4))


def test_pose_interpolator_unsorted_duplicates_static():
    a, b, c = (make_transform([x, 0.0, 0.0], [0, 0, 0, 1]) for x in (0.0, 1.0, 2.0))
    interp = PoseInterpolator([2.0, 0.0, 1.0, 1.0], [c, a, a, b])  # the repeated stamp keeps the last sample
    assert len(interp) == 3
    assert interp.at(1.0)[0, 3] == pytest.approx(1.0)
    assert interp.at(1.5)[0, 3] == pytest.approx(1.5)
    static = PoseInterpolator([5.0], [b], static=True)
    assert static.at(-1e6)[0, 3] == 1.0 and static.at(1e6)[0, 3] == 1.0
    single = PoseInterpolator([5.0], [b])
    assert single.at(5.0)[0, 3] == 1.0 and single.at(5.1) is None
    with pytest.raises(AssemblerError):
        PoseInterpolator([], np.empty((0, 4, 4)))
    with pytest.raises(AssemblerError):
        PoseInterpolator([0.0, 1.0], [a])


def test_pose_interpolator_tilting_laser_exact_between_samples():
    stamps = np.arange(0.0, 2.01, 0.2)
    poses = np.stack([tilt_pose(math.radians(-30 + 20 * t)) for t in stamps])
    interp = PoseInterpolator(stamps, poses)
    for t in (0.05, 0.73, 1.99):
        got = interp.at(t)
        want = tilt_pose(math.radians(-30 + 20 * t))
        np.testing.assert_allclose(got[:3, :3], want[:3, :3], atol=1e-12)
        # translation is linear between samples: a chord of the 0.1 m arc (4 deg between samples),
        # off by at most 0.1 * (1 - cos(2 deg)) = 6e-5 m
        np.testing.assert_allclose(got[:3, 3], want[:3, 3], atol=7e-5)


# ------------------------------------------------------------------------------ SweepAssembler

def nod(n_up: int, n_down: int, dwell: int = 0, lo_deg: float = -45.0, hi_deg: float = 15.0) -> np.ndarray:
    """Tilt angles (rad) of an up sweep of n_up scans, `dwell` scans at the top, a down sweep."""
    up = np.linspace(lo_deg, hi_deg, n_up)
    down = np.linspace(hi_deg, lo_deg, n_down + 1)[1:]
    return np.radians(np.concatenate([up, np.full(dwell, hi_deg), down]))


def test_sweep_points_are_in_the_fixed_frame_in_scan_order():
    tilts = np.radians([-10.0, 0.0, 10.0])
    r = ranges_of(3)
    asm = SweepAssembler()
    for i, a in enumerate(tilts):
        assert add(asm, i * 0.1, r[i], tilt_pose(a)).sweeps == []
    sweep = asm.flush()
    assert sweep.scans == 3 and sweep.reason == "flush"
    assert sweep.start_s == 0.0 and sweep.stamp_s == pytest.approx(0.2)
    expected = []
    for i, a in enumerate(tilts):
        local = project_scan(r[i], ANGLE_MIN, ANGLE_INC, RANGE_MIN, RANGE_MAX)
        t = tilt_pose(a)
        expected.append(local @ t[:3, :3].T + t[:3, 3])
    np.testing.assert_allclose(sweep.points, np.concatenate(expected), atol=1e-12)
    assert np.bincount(sweep.scan_index).tolist() == [len(e) for e in expected]
    assert asm.flush() is None


def test_sweep_cut_where_the_tilt_reverses():
    tilts = nod(20, 20)  # 20 up, then 20 down; then up again
    tilts = np.concatenate([tilts, np.radians(np.linspace(-45, 15, 11)[1:])])
    asm = SweepAssembler()
    r = ranges_of(len(tilts))
    sweeps = []
    for i, a in enumerate(tilts):
        sweeps += add(asm, i * 0.1, r[i], tilt_pose(a)).sweeps
    assert [s.scans for s in sweeps] == [20, 20]
    assert all(s.reason == "reversal" for s in sweeps)
    assert sweeps[0].start_s == 0.0 and sweeps[0].stamp_s == pytest.approx(1.9)
    assert sweeps[1].start_s == pytest.approx(2.0) and sweeps[1].stamp_s == pytest.approx(3.9)
    assert asm.scans_in_sweep == 10


def test_dwell_at_the_turning_point_begins_the_next_sweep():
    tilts = nod(15, 15, dwell=3)
    tilts = np.concatenate([tilts, np.radians([-44.0])])  # turns up again: the down sweep ends
    asm = SweepAssembler()
    r = ranges_of(len(tilts))
    sweeps = []
    for i, a in enumerate(tilts):
        sweeps += add(asm, i * 0.1, r[i], tilt_pose(a)).sweeps
    assert [s.scans for s in sweeps] == [15, 18]  # the 3 dwell scans open the down sweep


def test_tilt_axis_need_not_be_configured():
    # a laser rolling about its x axis, on a base that is itself rotated: still cut at the reversal
    base = make_transform([0.5, -0.2, 0.3], matrix_to_quat(rot_axis([0.2, 0.1, 1.0], 0.8)))
    asm = SweepAssembler()
    sweeps = []
    for i, a in enumerate(nod(10, 10)):
        t = np.eye(4)
        t[:3, :3] = rot_axis([1, 0, 0], a)
        sweeps += add(asm, i * 0.1, ranges_of(1, i)[0], base @ t).sweeps
    sweeps.append(asm.flush())
    assert [s.scans for s in sweeps] == [10, 10]


def test_no_reversal_cut_when_disabled_and_max_scans():
    asm = SweepAssembler(max_scans=12, cut_on_reversal=False)
    sweeps = []
    for i, a in enumerate(nod(20, 20)):
        sweeps += add(asm, i * 0.1, ranges_of(1, i)[0], tilt_pose(a)).sweeps
    assert [s.scans for s in sweeps] == [12, 12, 12]
    assert all(s.reason == "max_scans" for s in sweeps)
    assert asm.scans_in_sweep == 4


def test_all_no_return_scan_contributes_nothing():
    asm = SweepAssembler()
    res = add(asm, 0.0, np.full(BEAMS, np.inf, np.float32), tilt_pose(0.0))
    assert res.points == 0 and res.sweeps == []
    res = add(asm, 0.1, np.full(BEAMS, np.nan, np.float32), tilt_pose(0.01))
    assert res.points == 0
    add(asm, 0.2, ranges_of(1)[0], tilt_pose(0.02))
    sweep = asm.flush()
    assert sweep.scans == 3
    assert np.all(sweep.scan_index == 2)
    only_empty = SweepAssembler()
    add(only_empty, 0.0, np.full(BEAMS, np.inf), tilt_pose(0.0))
    empty = only_empty.flush()
    assert empty.scans == 1 and empty.points.shape == (0, 3)


def test_wrong_length_scan_rejected_and_state_unchanged():
    asm = SweepAssembler()
    add(asm, 0.0, ranges_of(1)[0], tilt_pose(0.0))
    with pytest.raises(AssemblerError, match="684 ranges"):
        add(asm, 0.1, np.ones(BEAMS + 1), tilt_pose(0.01))
    assert asm.scans_in_sweep == 1 and asm.last_stamp_s == 0.0
    with pytest.raises(AssemblerError, match="4x4"):
        asm.add_scan(0.1, np.ones(BEAMS), ANGLE_MIN, ANGLE_INC, RANGE_MIN, RANGE_MAX, np.full((4, 4), np.nan))
    assert asm.scans_in_sweep == 1


def test_time_jumping_backwards_resets_with_a_warning(caplog):
    asm = SweepAssembler()
    r = ranges_of(10)
    for i in range(5):
        add(asm, 100.0 + i * 0.1, r[i], tilt_pose(i * 0.01))
    with caplog.at_level(logging.WARNING, logger="stair_detector.assembler"):
        res = add(asm, 100.0, r[5], tilt_pose(0.0))  # the bag started again
    assert res.reset and "backwards" in res.warning and res.sweeps == []
    assert any("backwards" in rec.getMessage() for rec in caplog.records)
    assert asm.scans_in_sweep == 1 and asm.buffered_scans == 1
    for i in range(1, 4):
        assert not add(asm, 100.0 + i * 0.1, r[5 + i], tilt_pose(i * 0.01)).reset
    assert asm.flush().scans == 4


def test_rolling_buffer_answers_time_windows():
    asm = SweepAssembler(max_scans=400, buffer_s=1.05)
    r = ranges_of(30)
    counts = []
    for i in range(30):
        res = add(asm, i * 0.1, r[i], tilt_pose(i * 0.01))
        counts.append(res.points)
    # buffer holds the scans of the last 1.05 s: stamps 1.9 .. 2.9
    assert asm.buffered_scans == 11
    window = asm.assemble(2.0, 2.5)  # inclusive at both ends, as laser_assembler
    assert window.scans == 6 and window.reason == "window"
    assert len(window.points) == sum(counts[20:26])
    assert window.start_s == pytest.approx(2.0) and window.stamp_s == pytest.approx(2.5)
    assert asm.assemble(0.0, 1.0).scans == 0  # evicted
    assert asm.assemble(5.0, 6.0).points.shape == (0, 3)
    capped = SweepAssembler(max_scans=5, buffer_s=100.0)
    for i in range(9):
        add(capped, i * 0.1, r[i], tilt_pose(0.0))
    assert capped.buffered_scans == 5


def test_add_scans_batch_equals_scan_by_scan():
    tilts = nod(12, 12)
    r = ranges_of(len(tilts), seed=3)
    poses = np.stack([tilt_pose(a) for a in tilts])
    stamps = np.arange(len(tilts)) * 0.1
    one = SweepAssembler()
    single = []
    for i in range(len(tilts)):
        single += add(one, stamps[i], r[i], poses[i]).sweeps
    single.append(one.flush())
    batch = SweepAssembler()
    res = batch.add_scans(stamps, r, ANGLE_MIN, ANGLE_INC, RANGE_MIN, RANGE_MAX, poses, angle_max=ANGLE_MAX)
    batched = res.sweeps + [batch.flush()]
    assert [s.scans for s in batched] == [s.scans for s in single] == [12, 12]
    for a, b in zip(single, batched):
        np.testing.assert_allclose(a.points, b.points, atol=1e-12)
        np.testing.assert_array_equal(a.scan_index, b.scan_index)
    with pytest.raises(AssemblerError, match="do not match"):
        batch.add_scans(stamps[:3], r[:2], ANGLE_MIN, ANGLE_INC, RANGE_MIN, RANGE_MAX, poses[:3])


def test_bad_settings_refused():
    with pytest.raises(AssemblerError, match="max_scans"):
        SweepAssembler(max_scans=0)
    with pytest.raises(AssemblerError, match="buffer_s"):
        SweepAssembler(buffer_s=-1.0)
