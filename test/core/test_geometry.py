"""geometry building blocks against the open3d and numpy routines they stand in for."""
from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from stair_detector import geometry as geo
from stair_detector.simulate import random_scene, simulate


def _open3d_plane(points: np.ndarray, distance_m: float, iterations: int, seed: int):
    o3d.utility.random.seed(seed)
    model, inliers = geo.to_o3d(points).segment_plane(distance_threshold=distance_m, ransac_n=3,
                                                      num_iterations=iterations, probability=1.0)
    model = np.asarray(model)
    return model[:3] / np.linalg.norm(model[:3]), np.asarray(inliers)


@pytest.mark.parametrize("sensor", ["hdl32e", "urg04lx"])
@pytest.mark.parametrize("size", [5, 200, 4000])
def test_ransac_plane_is_open3d_segment_plane(sensor, size):
    """The numpy RANSAC draws open3d's trials and makes its choice: the same plane, bit for bit."""
    cloud = geo.voxel_down(simulate(random_scene("room", 3, sensor), sensor).points, 0.02)
    rng = np.random.default_rng(size)
    for seed in rng.integers(0, 2**31 - 1, 5):
        points = cloud[np.sort(rng.choice(len(cloud), size, replace=False))]
        normal, _, inliers = geo.ransac_plane(points, 0.03, 150, int(seed))
        expected_normal, expected_inliers = _open3d_plane(points, 0.03, 150, int(seed))
        assert np.array_equal(inliers, expected_inliers)
        assert np.array_equal(normal, expected_normal)


def test_cell_ids_number_cells_in_sorted_order():
    points = np.random.default_rng(0).uniform(-3.0, 3.0, (5000, 3))
    ids, n = geo.cell_ids(points, 0.25)
    keys = np.floor(points / 0.25).astype(np.int64)
    _, expected = np.unique(keys, axis=0, return_inverse=True)
    assert n == len(np.unique(keys, axis=0))
    assert np.array_equal(ids, expected.reshape(-1))


@pytest.mark.parametrize("n", [2, 3, 40, 2000])
def test_fit_line_is_numpys_weighted_least_squares(n):
    """A line through noisy points, with and without weights, as np.polyfit fits it (whose weights
    multiply the residuals: the square roots of fit_line's)."""
    rng = np.random.default_rng(n)
    x = np.round(rng.uniform(-12.0, 12.0, n)) if n > 2 else np.array([-3.0, 5.0])
    y = 0.31 * x - 1.7 + rng.normal(0.0, 0.02, n)
    weight = rng.uniform(0.1, 2.0, n)
    for w in (None, weight):
        slope, intercept = geo.fit_line(x, y, w)
        expected = np.polyfit(x, y, 1, w=None if w is None else np.sqrt(w))
        assert slope == pytest.approx(expected[0], rel=1e-9, abs=1e-12)
        assert intercept == pytest.approx(expected[1], rel=1e-9, abs=1e-12)


def test_index_groups_are_unique_and_nonzero():
    values = np.random.default_rng(1).integers(-5, 40, 3000)
    distinct, groups = geo.index_groups(values)
    assert np.array_equal(distinct, np.unique(values))
    for value, rows in zip(distinct, groups):
        assert np.array_equal(rows, np.flatnonzero(values == value))
    empty_values, empty_groups = geo.index_groups(values[:0])
    assert len(empty_values) == 0 and empty_groups == []


def test_renumbered_cells_are_cell_ids_of_the_subset():
    """Cells numbered among all points, renumbered for some of them, are those points' own cell_ids."""
    rng = np.random.default_rng(2)
    points = rng.uniform(-3.0, 3.0, (5000, 2))
    ids, _ = geo.cell_ids(points, 0.1)
    subset = np.sort(rng.choice(len(points), 700, replace=False))
    assert np.array_equal(geo.renumbered(ids[subset]), geo.cell_ids(points[subset], 0.1)[0])


def _treads(rise_m: float, run_m: float, steps: int, rng) -> np.ndarray:
    """Points on the treads of a flight climbing along +x from x = 0, 0.8 m below the origin."""
    pts = []
    for k in range(steps):
        x = rng.uniform(k * run_m, (k + 1) * run_m, 200)
        y = rng.uniform(-0.5, 0.5, 200)
        pts.append(np.column_stack([x, y, np.full(200, (k + 1) * rise_m - 0.8)]))
    return np.concatenate(pts)


def test_share_under_a_floor_is_none_and_under_a_stair_plane_the_treads():
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(-2, 2, 3000), rng.uniform(-2, 2, 3000), np.full(3000, -0.8)])
    up = np.array([0.0, 0.0, 1.0])
    assert geo._share_under(floor, up, 0.8) == 0.0
    # the plane through the nosings: the treads' fronts lie on it, their backs under it
    rise, run = 0.17, 0.29
    treads = _treads(rise, run, 6, rng)
    normal = geo.unit(np.array([-rise, 0.0, run]))
    d = -float(normal @ np.array([0.0, 0.0, rise - 0.8]))  # through the first nosing
    assert geo._share_under(treads, normal, d) > geo.MAX_SHARE_UNDER_LEVEL
