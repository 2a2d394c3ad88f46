"""stair_detector.io.report: the PNG is drawn from a known result, with and without staircases."""
from __future__ import annotations

import numpy as np
import pytest

from stair_detector.io.analyze import track_staircases
from stair_detector.io.report import _horizontal_basis, write_report
from stair_detector.result import DetectionResult, Floor, Railing, Staircase

RISE, RUN, WIDTH, STEPS = 0.17, 0.29, 1.2, 4


def _result() -> DetectionResult:
    """A 4-step flight 2 m ahead, floor 0.8 m below the sensor, a railing on the right."""
    rng = np.random.default_rng(0)
    pts, idx, nosings = [], [], []
    for k in range(STEPS):
        x0, z = 2.0 + k * RUN, -0.8 + (k + 1) * RISE
        tread = np.c_[rng.uniform(x0, x0 + RUN, 200), rng.uniform(-WIDTH / 2, WIDTH / 2, 200), np.full(200, z)]
        riser = np.c_[np.full(100, x0), rng.uniform(-WIDTH / 2, WIDTH / 2, 100), rng.uniform(z - RISE, z, 100)]
        pts += [tread, riser]
        idx += [np.full(300, k + 1)]
        nosings.append(((x0, WIDTH / 2, z), (x0, -WIDTH / 2, z)))
    floor_pts = np.c_[rng.uniform(0.5, 4, 1500), rng.uniform(-2, 2, 1500), np.full(1500, -0.8)]
    rail_pts = np.c_[np.linspace(2.0, 3.2, 80), np.full(80, -0.65), np.linspace(0.27, 0.95, 80)]
    rail = Railing("right", 0.9, (2.0, -0.65, 0.27), (3.2, -0.65, 0.95), rail_pts)
    stair = Staircase(direction="up", steps=STEPS, rise_m=RISE, run_m=RUN, width_m=WIDTH, slope_deg=30.4,
                      height_m=STEPS * RISE, step_rises_m=[RISE] * STEPS, step_runs_m=[RUN] * (STEPS - 1),
                      first_nosing_left=nosings[0][0], first_nosing_right=nosings[0][1],
                      left_edge_distance_m=2.1, right_edge_distance_m=2.1, railing_left=False, railing_right=True,
                      railing_height_m=0.9, plane=(0.5, 0.0, -0.86, 0.1), climb_direction=(1.0, 0.0, 0.0),
                      confidence=0.9, nosings=nosings, railings=[rail], points=np.concatenate(pts),
                      step_index=np.concatenate(idx))
    return DetectionResult(points_in=5000, runtime_ms=12.0, floor=Floor((0.0, 0.0, 1.0, 0.8), floor_pts),
                           staircases=[stair], up=(0.0, 0.0, 1.0))


def _check_png(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 20_000  # three panels of plots, not an empty canvas
    import matplotlib.image
    img = matplotlib.image.imread(str(path))
    assert img.shape[0] > 500 and img.shape[1] > 800 and img.shape[2] in (3, 4)
    return img


def test_report_with_a_staircase(tmp_path):
    result = _result()
    records = []
    for i in range(5):
        rec = result.to_dict(source="x.bag", frame_id="velodyne", stamp=100.0 + 0.1 * i)
        rec["frame_index"] = i
        records.append(rec)
    records.append({"frame_index": 5, "stamp": 100.5, "error": "bad cloud"})
    tracks, _ = track_staircases(records)
    truth = {"rise_m": 0.17, "run_m": 0.29, "width_m": 1.2, "height_m": 0.68}
    path = write_report(tmp_path / "report.png", records, tracks, best_result=result, best_record=records[2],
                        truth=truth, title="x.bag")
    assert path == tmp_path / "report.png" and not (tmp_path / "report.png.tmp").exists()
    img = _check_png(path)
    assert img[..., :3].std() > 0.05  # drawn, not blank


def test_report_without_any_staircase(tmp_path):
    records = [{"frame_index": 0, "stamp": 1.0, "staircases": [], "floor": None},
               {"frame_index": 1, "stamp": 1.1, "error": "cloud has 3 finite points"}]
    _check_png(write_report(tmp_path / "empty.png", records, [], best_result=None, title="empty.bag"))


def test_report_of_a_result_without_floor_and_camera_frame(tmp_path):
    # a camera-like frame: up is -y; no floor plane found
    result = _result()
    R = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # x fwd,y left,z up -> z fwd,x right,y down
    st = result.staircases[0]
    st.points = st.points @ R.T
    st.nosings = [(tuple(R @ np.array(a)), tuple(R @ np.array(b))) for a, b in st.nosings]
    st.climb_direction = tuple(R @ np.array(st.climb_direction))
    st.railings = []
    result.floor = None
    result.up = tuple(R @ np.array([0.0, 0.0, 1.0]))
    rec = result.to_dict(source="cam", frame_id="camera", stamp=5.0)
    rec["frame_index"] = 0
    tracks, _ = track_staircases([rec])
    _check_png(write_report(tmp_path / "cam.png", [rec], tracks, best_result=result, best_record=rec))


@pytest.mark.parametrize("up, forward", [((0, 0, 1), (1, 0, 0)), ((0.0002, -0.0002, 1.0), (1, 0, 0)),
                                          ((1, 0, 0), (0, 1, 0))])
def test_top_view_basis_keeps_x_forward_when_it_can(up, forward):
    up = np.asarray(up, float) / np.linalg.norm(up)
    fwd, left = _horizontal_basis(up)
    np.testing.assert_allclose(fwd, forward, atol=1e-3)
    np.testing.assert_allclose(left, np.cross(up, fwd), atol=1e-9)
