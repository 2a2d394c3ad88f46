"""The thesis pipeline (`method: thesis`): Zavrsni.cpp + Ograda.cpp ported to open3d.

The hand-made cloud: a floor at z = -1 (3 cm grid), a dense 1 cm plane patch rising at 30 degrees
(1.0 m wide, 1.19 m up the slope: 0.595 m high) starting at x = 1.5, and a rail (four 5 mm
point lines) 0.9-0.91 m above the patch at y = -0.6, inside Ograda.cpp's box y in [-1, -0.25].
The floor is sparse on purpose: Zavrsni.cpp's plane loop stops once less than 30 % of the cloud
remains, so after the floor the patch must still be more than 30 % of it.
"""
from __future__ import annotations

import json
import math

import numpy as np
import open3d as o3d
import pytest

from stair_detector.config import Config, config_from_dict
from stair_detector.detect import detect
from stair_detector.thesis import Z_AXIS, detect_thesis, euclidean_clusters, ransac_line

SLOPE_DEG = 30.0
WIDTH_M = 1.0
LENGTH_M = 1.19  # up the slope
HEIGHT_M = LENGTH_M * math.sin(math.radians(SLOPE_DEG))
RAIL_TOP_M = 0.91  # vertically above the patch


def synthetic_cloud(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x0, s = 1.5, math.radians(SLOPE_DEG)
    gx, gy = np.meshgrid(np.arange(0.0, 4.0, 0.03), np.arange(-2.0, 2.0, 0.03))
    floor = np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, -1.0)]
    floor = floor[~((floor[:, 0] > x0 - 0.05) & (np.abs(floor[:, 1]) < WIDTH_M / 2 + 0.05))]
    u, v = np.meshgrid(np.arange(0.0, LENGTH_M + 1e-9, 0.01), np.arange(-WIDTH_M / 2, WIDTH_M / 2 + 1e-9, 0.01))
    u, v = u.ravel(), v.ravel()
    patch = np.c_[x0 + u * math.cos(s), v, -1.0 + u * math.sin(s)]
    ru = np.arange(0.0, LENGTH_M, 0.005)
    rail = np.vstack([np.c_[x0 + ru * math.cos(s), np.full(ru.size, -0.6 + dy), -1.0 + ru * math.sin(s) + 0.9 + dz]
                      for dy, dz in ((0, 0), (0.01, 0), (0, 0.01), (0.01, 0.01))])
    pts = np.vstack([floor, patch, rail])
    return pts + rng.normal(0.0, 0.001, pts.shape)


def thesis_config(seed: int = 0) -> Config:
    return config_from_dict({"method": "thesis", "seed": seed})


@pytest.fixture(scope="module")
def as_written():
    return detect(synthetic_cloud(0), thesis_config(0))


def test_thesis_as_written_measures_floor_slope_and_railing(as_written):
    r = as_written
    assert r.method == "thesis"
    a, b, c, d = r.floor.plane
    assert c > 0.999 and d == pytest.approx(1.0, abs=0.01)  # z = -1, normal up
    assert len(r.staircases) == 1
    s = r.staircases[0]
    assert s.slope_deg == pytest.approx(SLOPE_DEG, abs=1.0)
    n = np.asarray(s.plane[:3])
    assert math.degrees(math.acos(abs(n[2]))) == pytest.approx(SLOPE_DEG, abs=1.0)
    assert s.climb_direction == pytest.approx((1.0, 0.0, 0.0), abs=0.02)
    assert s.direction == "up" and s.steps == 0 and s.rise_m is None and s.run_m is None
    assert len(s.points) > 5000 and s.step_index.shape == (len(s.points),)
    # Ograda.cpp's box is on -y: a railing on the right, its top 0.91 m above the stair plane
    assert s.railing_right and not s.railing_left
    assert s.railing_height_m == pytest.approx(RAIL_TOP_M, abs=0.05)
    assert len(s.railings) == 1 and s.railings[0].side == "right" and len(s.railings[0].points) >= 100


def test_thesis_as_written_gets_no_width_or_height_from_vertical_lines(as_written):
    # PCL's SACMODEL_PARALLEL_LINE with axis (0, 0, 1) wants lines within 10 deg of vertical; a
    # 30 deg plane holds none, so Zavrsni.cpp's line loop ends at once: no width, no height, no
    # edge points - reported as None (and JSON null), not as the C++'s 0 and -100.
    s = as_written.staircases[0]
    assert s.width_m is None and s.height_m is None
    assert s.first_nosing_left is None and s.left_edge_distance_m is None
    d = as_written.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["staircases"][0]["width_m"] is None and d["staircases"][0]["confidence"] is None


def test_step_edge_lines_measure_width_and_bound_height():
    # line_model="perpendicular": lines within 10 deg of horizontal, the step edges the thesis
    # meant. Its width is the longest line, a little long (the longest strips cross the patch at
    # up to ~20 deg in the plane). Its height (max z - min z of the line end points) falls short
    # whenever the line loop ends early: PCL refits each line without the angle constraint and
    # then rejects it if it leans out of the cone - likely, since the winning strips are the
    # diagonal ones at the cone's edge - and a rejected line ends the loop. Single runs over
    # seeds 0-4 give 0.37 to 0.56 m for 0.595 m: tested are that it never over-measures and that
    # the best run is within 5 cm; the width's median is within 5 cm.
    widths, heights = [], []
    for seed in range(5):
        r = detect_thesis(synthetic_cloud(seed), thesis_config(seed), line_model="perpendicular")
        s = r.staircases[0]
        assert s.slope_deg == pytest.approx(SLOPE_DEG, abs=1.0)
        if s.width_m is None:
            continue
        widths.append(s.width_m)
        heights.append(s.height_m)
        assert WIDTH_M - 0.05 <= s.width_m <= WIDTH_M + 0.06
        assert 0.0 < s.height_m <= HEIGHT_M + 0.02
        left, right = np.asarray(s.first_nosing_left), np.asarray(s.first_nosing_right)
        assert left[1] > right[1]  # left is +y
        assert s.left_edge_distance_m == pytest.approx(np.linalg.norm(left))
    assert len(widths) >= 4
    assert float(np.median(widths)) == pytest.approx(WIDTH_M, abs=0.05)
    assert max(heights) == pytest.approx(HEIGHT_M, abs=0.05)


def test_same_seed_same_result():
    # open3d's own early stop makes segment_plane depend on thread timing; thesis.segment_plane
    # must not (it failed about one run in three under load before it ran open3d's trials whole)
    pts = synthetic_cloud(3)
    runs = [detect_thesis(pts, thesis_config(7), line_model="perpendicular").to_dict() for _ in range(3)]
    for r in runs:
        r.pop("runtime_ms")
    assert runs[0] == runs[1] == runs[2]


def test_cloud_without_floor_gives_nothing():
    pts = np.random.default_rng(0).uniform([0, -1, 0], [3, 1, 1], (2000, 3))  # all above z = -0.5
    r = detect(pts, thesis_config())
    assert r.floor is None and r.staircases == []
    json.dumps(r.to_dict(), allow_nan=False)


def test_parallel_line_model_takes_only_lines_along_the_axis():
    rng = np.random.default_rng(1)
    clutter = rng.uniform(-1, 1, (300, 3))
    vertical = np.c_[np.full(100, 0.3), np.full(100, 0.2), np.linspace(-1, 1, 100)]
    horizontal = np.c_[np.linspace(-1, 1, 100), np.full(100, 0.2), np.full(100, 0.3)]
    eps = math.radians(10.0)
    found = ransac_line(np.vstack([vertical, clutter]), Z_AXIS, eps, 0.01, np.random.default_rng(0))
    assert len(found) >= 100 and set(range(100)) <= set(found.tolist())
    # a horizontal line is no model at all for PARALLEL_LINE around z, but is for the variant
    cloud = np.vstack([horizontal, clutter[:50]])
    # (two clutter points that happen to lie one above the other do make a valid vertical line)
    vertical_fit = ransac_line(cloud, Z_AXIS, eps, 0.01, np.random.default_rng(0))
    assert len(set(vertical_fit.tolist()) & set(range(100))) <= 1
    found = ransac_line(cloud, Z_AXIS, eps, 0.01, np.random.default_rng(0), model="perpendicular")
    assert set(range(100)) <= set(found.tolist())


def test_euclidean_clusters_equal_open3d_dbscan_with_one_point():
    rng = np.random.default_rng(2)
    pts = rng.uniform(0, 6, (2500, 3)) * [1.0, 1.0, 0.3]
    mine = euclidean_clusters(pts, 0.25, 1, 10**6)
    labels = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).cluster_dbscan(0.25, 1))
    theirs = sorted(tuple(np.flatnonzero(labels == k)) for k in range(labels.max() + 1))
    assert sorted(tuple(c) for c in mine) == theirs
    sized = euclidean_clusters(pts, 0.25, 20, 100)
    assert all(20 <= len(c) <= 100 for c in sized)
    assert [len(c) for c in sized] == sorted((len(c) for c in sized), reverse=True)


def test_simulated_hdl32e_scene_finds_floor_but_no_staircase():
    # The thesis's documented weakness on a full HDL-32E scan: the floor, walls and ceiling take
    # the plane loop and with 1 cm thresholds no 15-45 deg plane appears in the sparse rings.
    from stair_detector.simulate import random_scene, simulate
    frame = simulate(random_scene("ascending", 1, "hdl32e"), "hdl32e")
    assert frame.truth.is_staircase
    r = detect(frame.points, thesis_config())
    assert r.method == "thesis" and r.points_in == len(frame.points)
    assert {"voxel", "floor", "planes"} <= set(r.stage_ms)
    assert r.staircases == []
    truth = np.asarray(frame.truth.floor_plane)
    assert np.dot(r.floor.plane[:3], truth[:3]) > math.cos(math.radians(2.0))
    assert r.floor.plane[3] == pytest.approx(truth[3], abs=0.05)
    json.dumps(r.to_dict(), allow_nan=False)
