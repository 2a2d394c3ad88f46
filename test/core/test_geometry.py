"""geometry building blocks against the open3d routines they stand in for."""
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
