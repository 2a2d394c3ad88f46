"""Small geometric building blocks shared by the detectors: clean-up, normals, up, planes."""
from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass
from typing import Optional

import numpy as np
import open3d as o3d


def crop_range(points: np.ndarray, min_range_m: float, max_range_m: float) -> np.ndarray:
    r2 = np.einsum("ij,ij->i", points, points)
    keep = (r2 >= min_range_m ** 2) & (r2 <= max_range_m ** 2)
    return points if keep.all() else take_rows(points, keep)


# OpenBLAS spreads a product over every core from 9216 multiply-adds (gemv) or 262144 (gemm) on;
# on a loaded machine the wait for the other threads costs far more than the product. Blocks of
# rows under those sizes stay on the calling thread, and every row's value is the same either way.
_GEMV_ONE_THREAD = 8192
_GEMM_ONE_THREAD = 200_000


def rows_times(rows: np.ndarray, m: np.ndarray) -> np.ndarray:
    """rows @ m for (N, K) rows and a (K,) vector or (K, J) matrix m, a block of rows at a time."""
    per_row = rows.shape[1] * (1 if m.ndim == 1 else m.shape[1])
    block = max(1, (_GEMV_ONE_THREAD if m.ndim == 1 else _GEMM_ONE_THREAD) // per_row)
    if len(rows) <= block:
        return rows @ m
    out = np.empty((len(rows),) + m.shape[1:])
    for start in range(0, len(rows), block):
        np.matmul(rows[start:start + block], m, out=out[start:start + block])
    return out


def wide_rows(rows: np.ndarray) -> np.ndarray:
    """A copy of (N, 2) or (N, 3) rows laid out inside one column wider, for rows multiplied by
    many vectors: OpenBLAS multiplies contiguous rows of two or three values by a vector about
    three times slower than the same rows inside wider ones, to the same values."""
    wide = np.empty((len(rows), rows.shape[1] + 1))[:, :rows.shape[1]]
    wide[:] = rows
    return wide


def take_rows(rows: np.ndarray, which: np.ndarray) -> np.ndarray:
    """rows[which] for contiguous (N, K) rows and an index array or a mask, the same values: np.take
    copies each row as one block, where indexing copies value by value, five times slower for ten
    thousand rows of three (on a view of some columns take is no faster: gather the whole rows)."""
    return rows.take(np.flatnonzero(which) if which.dtype == bool else which, axis=0)


def run_percentiles(values: np.ndarray, starts: np.ndarray, counts: np.ndarray, q: float) -> np.ndarray:
    """np.percentile(values[start:start + count], q) of every run of `values` sorted within runs,
    to the last bit (numpy's linear method: the same index, weight and interpolation), without a
    call per run."""
    virtual = (counts - 1) * (q / 100)
    below = np.floor(virtual)
    gamma = virtual - below
    last = starts + counts - 1
    a = values[np.minimum(starts + below.astype(np.int64), last)]
    b = values[np.minimum(starts + below.astype(np.int64) + 1, last)]
    diff = b - a
    return np.where(gamma >= 0.5, b - diff * (1 - gamma), a + diff * gamma)


def sorted_percentiles(values: np.ndarray, q) -> np.ndarray:
    """np.percentile(values, q) of ascending values, to the last bit: for a few hundred values,
    np.percentile's partition and checks cost several times a sort."""
    return run_percentiles(values, np.zeros(1, np.int64), np.array([len(values)]), np.asarray(q, dtype=float))


def sorted_median(values: np.ndarray) -> float:
    """np.median(values) of ascending values, to the last bit: the middle value, or the mean of the
    middle two taken as np.mean takes it; without np.median's partition and checks."""
    mid = len(values) // 2
    return values[mid] if len(values) % 2 else (values[mid - 1] + values[mid]) / 2


def smooth3(hist: np.ndarray, side: float) -> np.ndarray:
    """Each bin plus `side` times its two neighbours; same length as hist, even for one or two bins
    (np.convolve's "same" mode returns the longer of its inputs)."""
    padded = np.zeros(len(hist) + 2)
    padded[1:-1] = hist
    return padded[1:-1] + side * (padded[:-2] + padded[2:])


def to_o3d(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))


_TABLE_CELLS_PER_POINT = 4  # up to this many cells per point, a table of them is faster than a sort


def cell_ids(points: np.ndarray, cell_m: float) -> tuple:
    """(cell index of every point, number of cells): cells of a regular grid, numbered densely.

    The integer coordinates are packed into one key so that a 1-D sort does the grouping, several
    times faster than np.unique over rows; the coordinates are worked on as contiguous rows
    (reductions down the columns of an (N, 3) array are slow), and the key is sorted with the
    point's index packed below it when it fits in 31 bits. A grid of few cells for its points (a
    map grid) is numbered by a table of the occupied keys instead, without a sort. The cells are
    counted off in int32 (a cloud's points fit), a running sum about twice as fast as in int64.
    """
    if len(points) == 0:
        return np.empty(0, np.int64), 0
    q = np.empty((points.shape[1], len(points)))
    np.divide(points.T, cell_m, out=q)
    q = np.floor(q, out=q).astype(np.int64)
    q -= q.min(axis=1, keepdims=True)
    span = q.max(axis=1) + 1
    key = q[0]
    for axis in range(1, len(q)):
        key *= span[axis]
        key += q[axis]
    n_keys = np.prod(span.astype(float))
    if n_keys <= _TABLE_CELLS_PER_POINT * len(key):
        occupied = np.zeros(int(n_keys), bool)
        occupied[key] = True
        number = np.cumsum(occupied, dtype=np.int32)
        return number[key].astype(np.int64) - 1, int(number[-1])
    if n_keys < 2**31:
        # the point's index in the low 32 bits: a value sort of those is faster than an argsort,
        # and any order of equal keys numbers the cells alike
        packed = np.sort((key << 32) | np.arange(len(key)))
        order, sorted_key = packed & 0xFFFFFFFF, packed >> 32
    else:
        order = np.argsort(key)
        sorted_key = key[order]
    starts = np.empty(len(key), bool)
    starts[0] = True
    np.not_equal(sorted_key[1:], sorted_key[:-1], out=starts[1:])
    inverse = np.empty(len(key), np.int64)
    inverse[order] = np.cumsum(starts, dtype=np.int32) - 1
    return inverse, int(inverse[order[-1]]) + 1


def index_groups(values: np.ndarray) -> tuple:
    """(the distinct values ascending, the indices holding each, ascending): np.unique and a
    np.nonzero(values == value) each, from one stable sort rather than a pass over all values each."""
    if len(values) == 0:
        return values[:0], []
    order = np.argsort(values, kind="stable")
    ordered = values[order]
    starts = np.flatnonzero(np.concatenate([[True], ordered[1:] != ordered[:-1]]))
    ends = np.append(starts[1:], len(values))
    return ordered[starts], [order[lo:hi] for lo, hi in zip(starts, ends)]


def renumbered(ids: np.ndarray) -> np.ndarray:
    """The cell_ids numbers `ids` of some of a cloud's points renumbered densely, as cell_ids
    numbers the cells of those points alone: it numbers cells in the order of their grid
    coordinates, whatever points hold them. A table of the cells, without a sort."""
    occupied = np.zeros(int(ids.max()) + 1 if len(ids) else 0, bool)
    occupied[ids] = True
    number = np.cumsum(occupied, dtype=np.int32)  # (a running sum in int32: twice as fast)
    return number[ids].astype(np.int64) - 1


def cell_centroids(points: np.ndarray, cell_m: float) -> tuple:
    """(cell index of every point, centroid of every cell), cells as in cell_ids."""
    ids, n = cell_ids(points, cell_m)
    counts = np.bincount(ids, minlength=n).astype(float)
    columns = np.ascontiguousarray(points.T)
    return ids, np.stack([np.bincount(ids, weights=c, minlength=n) / counts for c in columns], axis=1)


def voxel_down(points: np.ndarray, leaf_m: float) -> np.ndarray:
    """Centroid of the points in each voxel (PCL's VoxelGrid, without its index overflow)."""
    if leaf_m <= 0 or len(points) == 0:
        return points
    return cell_centroids(points, leaf_m)[1]


def normals_toward_sensor(points: np.ndarray, radius_m: float, max_nn: int) -> np.ndarray:
    """Unit normals oriented toward the sensor at the origin: every surface is seen from its front.

    Computed on a grid of half the radius and shared by the points of a cell: a normal is a
    property of the neighbourhood, so finer sampling only costs time.
    """
    ids, centres = cell_centroids(points, radius_m / 2.0)
    pcd = to_o3d(centres)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=max_nn))
    cell_normals = np.asarray(pcd.normals)
    flip = np.einsum("ij,ij->i", cell_normals, centres) > 0
    # turned by a factor a row: a masked product gathers and scatters the rows, three times slower
    cell_normals *= np.where(flip, -1.0, 1.0)[:, None]
    return take_rows(cell_normals, ids)


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def unit_or_none(v) -> Optional[np.ndarray]:
    """v as a unit 3-vector, or None when it is missing, not finite or of no length."""
    if v is None:
        return None
    v = np.asarray(v, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        return None
    n = np.linalg.norm(v)
    return None if n < 1e-9 else v / n


def gravity_from_rotation_matrix(r: np.ndarray) -> np.ndarray:
    """Gravity in the source frame, from the rotation r of tf's transform source -> gravity frame.

    tf maps p_gravity = r p_source + t; gravity is (0, 0, -1) in the gravity frame, so
    r^T (0, 0, -1) in the source frame.
    """
    return np.asarray(r, dtype=float)[:3, :3].T @ np.array([0.0, 0.0, -1.0])


def rotation_to_up(up: np.ndarray) -> np.ndarray:
    """Rotation R with R @ up = +z that keeps the sensor's x axis pointing forward (yaw kept)."""
    z = unit(up)
    x_ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = x_ref - z * (x_ref @ z)
    x = unit(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])  # rows: the gravity frame's axes in the cloud frame


def fibonacci_hemisphere(n: int) -> np.ndarray:
    """n roughly uniform unit vectors with z >= 0 (axes, sign folded)."""
    i = np.arange(n) + 0.5
    z = 1.0 - i / n
    phi = np.pi * (1 + 5 ** 0.5) * i
    rho = np.sqrt(1 - z * z)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


@dataclass
class AxisCandidate:
    axis: np.ndarray  # unit, sign as voted
    support: int  # normals within the cone


_HEMISPHERE = fibonacci_hemisphere(800)  # about 5 deg apart, finer than the 8 deg cone


def dominant_axes(normals: np.ndarray, rng: np.random.Generator, cone_deg: float = 8.0,
                  sample: int = 2000, count: int = 3) -> list:
    """The most populated normal directions (sign folded), strongest first, mutually >= 30 deg apart."""
    if len(normals) == 0:
        return []
    if len(normals) > sample:
        normals = take_rows(normals, rng.choice(len(normals), sample, replace=False))
    cos_cone = np.cos(np.radians(cone_deg))
    support = np.zeros(len(_HEMISPHERE), np.int64)
    for start in range(0, len(normals), 64):  # (64, D) blocks: in the cache, and on one BLAS thread
        dots = normals[start:start + 64] @ _HEMISPHERE.T
        np.abs(dots, out=dots)
        # a block's counts fit in a byte: summed as bytes, several times faster than as int64 (and
        # count_nonzero along an axis casts first: slower still)
        support += np.add.reduce((dots > cos_cone).view(np.uint8), axis=0, dtype=np.uint8)
    order = np.argsort(-support)
    chosen: list = []
    for idx in order:
        if len(chosen) == count or support[idx] < 10:
            break
        axis = _HEMISPHERE[idx]
        if any(abs(axis @ c.axis) > np.cos(np.radians(30)) for c in chosen):
            continue
        members = take_rows(normals, np.abs(rows_times(normals, axis)) > cos_cone)
        signed = members * np.sign(rows_times(members, axis))[:, None]
        chosen.append(AxisCandidate(unit(signed.mean(axis=0)), int(support[idx])))
    return chosen


def estimate_up(points: np.ndarray, normals: np.ndarray, rng: np.random.Generator,
                max_sensor_tilt_deg: float) -> np.ndarray:
    """Up in the cloud frame from the largest planes, else from the dominant surface orientations.

    Robot sensor frames (REP 103) have up near +z even when pitched on stairs: the largest level
    plane within `max_sensor_tilt_deg` of +z, checked against the walls, unless another candidate
    (another plane, a voted normal axis, the sharpest up square to the biggest wall) piles the
    points off the walls into clearly sharper height bands; without a plane or a wall, the best
    supported normal axis in that cone. Camera frames have up anywhere: then the strongest axis is taken
    (floors and treads dominate a view of stairs), with the sign that puts its surfaces below the
    sensor (a sensor looks down onto the floor it stands on). A cone of 90 deg or more (any
    orientation) has no hemisphere of +z to take the sign from: that rule gives it there too.
    """
    up = _up_in_cone(points, normals, rng, max_sensor_tilt_deg)
    if max_sensor_tilt_deg < 90.0:
        return up  # within the cone, whose axis is +z, up has a positive z: the sign is the cone's
    # (the candidates were turned toward +z, which says nothing here: a camera looking down at the
    # Xtion's stairs has up (0.03, -0.60, -0.80) and got it upside down)
    return _with_surfaces_below(up, points, normals)


def _with_surfaces_below(axis: np.ndarray, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """The axis or its opposite: the one that puts the surfaces facing along it below the sensor."""
    members = np.abs(rows_times(normals, axis)) > np.cos(np.radians(8.0))
    heights = rows_times(take_rows(points, members), axis)
    return axis if np.median(heights) < 0 else -axis


def _up_in_cone(points: np.ndarray, normals: np.ndarray, rng: np.random.Generator,
                max_sensor_tilt_deg: float) -> np.ndarray:
    """estimate_up's choice, each candidate turned toward +z."""
    cos_tilt = np.cos(np.radians(max_sensor_tilt_deg))
    plane_seed = int(rng.integers(0, 2**31 - 1))
    candidates = dominant_axes(normals, rng)
    plane_up, others, walls, stood_in_for, plane_is_thin = _largest_level_plane(
        points, normals, cos_tilt, plane_seed, [c.axis for c in candidates if abs(c.axis[2]) >= cos_tilt],
        [c.axis for c in candidates if abs(c.axis[2]) < cos_tilt])
    # among well supported axes in the cone, the one nearest +z: walls are as strong as floors
    in_cone = [c.axis * np.sign(c.axis[2]) for c in candidates
               if abs(c.axis[2]) >= cos_tilt and c.support >= 0.2 * candidates[0].support]
    sample = points if len(points) <= 10000 else take_rows(points, rng.choice(len(points), 10000, replace=False))
    # each wall is sharp along its own normal, whatever the up: judged without them
    off_walls = np.ones(len(sample), bool)
    for normal, offset in walls:
        off_walls &= np.abs(rows_times(sample, normal) + offset) > 0.05
    if off_walls.sum() >= 100:
        sample = take_rows(sample, off_walls)
    sample = wide_rows(sample)  # multiplied by every candidate up
    planes = others  # the ups of fitted planes (and the walls' cross product), before the sharpest one
    if walls:
        # up stands square to the walls: the sharpest up on that circle is a candidate, the one
        # that finds the floor when no level plane was big enough to be found
        others = others + [_sharpest_square_to(sample, walls[0][0])]
    if plane_up is not None or walls:
        # a clearly sharper alternative wins: under the true up the floor, the landing and every
        # tread collapse to thin height bands; under a stair plane's normal only its nosings do
        best = plane_up if plane_up is not None else others[-1]
        best_score = level_sharpness(sample, best)
        bar = SHARPER * best_score
        if stood_in_for is not None:
            # the treads' up standing in for a stair plane still loses to what clearly beats that
            # plane, when sharper than the stand-in too (URG 76: a stand-in 3.1 deg off up, sharper
            # by far than the plane, against an alternative 1.4 deg off, sharper still)
            bar = min(bar, max(SHARPER * level_sharpness(sample, stood_in_for), best_score))
        # the sharpest alternative, if it clears the bar: taken one at a time, an alternative that
        # cleared it first raised it past a sharper one after it (URG 25077: a stair plane's
        # normal 34 deg off, 0.30, then the up square to the walls 1.9 deg off, 0.41, short of 1.5
        # times 0.30)
        sharpest, sharpest_score = None, -np.inf
        for alt in others + in_cone:
            if alt is best:
                continue  # the plane's up (or the walls') is one of the others: scored already
            if (plane_is_thin and not any(alt is plane for plane in planes)
                    and abs(alt @ plane_up) < np.cos(np.radians(MAX_SWING_FROM_THIN_LEVEL_DEG))):
                # a level as thin as the noise is ground, and a sharper up far from it that no plane
                # of its own backs a stair plane's normal, under which the nosings line up (HDL-32E
                # 30021: a landing 3.9 deg off up lost to the up square to the walls 31 deg off;
                # URG 12087: 1.4 to 34 deg). Another level plane may still win (HDL-32E 31101: a
                # stair plane 25 deg off, thin, taken for the largest level, and the floor, 0.0)
                continue
            score = level_sharpness(sample, alt)
            if score > sharpest_score:
                sharpest, sharpest_score = alt, score
        return sharpest if sharpest_score > bar else best
    if not candidates:
        return np.array([0.0, 0.0, 1.0])
    if in_cone:
        return max(in_cone, key=lambda axis: axis[2])
    return _with_surfaces_below(candidates[0].axis, points, normals)


SHARPER = 1.5  # how much sharper than the largest level plane an alternative up must be
MAX_SWING_FROM_THIN_LEVEL_DEG = 10.0  # no alternative further than this from a thin largest level's up


_BAND_BIN_M, _BAND_WINDOW = 0.01, 7  # the height histogram's bins and its running mean's window


def level_sharpness(points: np.ndarray, up: np.ndarray, bin_m: float = _BAND_BIN_M,
                    window: int = _BAND_WINDOW) -> float:
    """Share of the points in height bands thinner than a few centimetres along `up`.

    The height histogram's departure from its own running mean: level surfaces make narrow peaks,
    walls and a stair plane's smeared band make plateaus. A count of points rather than of squared
    shares, so that thirteen thin treads weigh as much as one floor of as many points.
    """
    return _sharpness_of(rows_times(points, up), bin_m, window)


def _sharpness_of(z: np.ndarray, bin_m: float = _BAND_BIN_M, window: int = _BAND_WINDOW) -> float:
    counts = np.bincount(((z - z.min()) / bin_m).astype(np.int64))
    # "valid" over a histogram padded with zeros: "same" would return the window's length for
    # short ones (padded by hand: np.pad costs more than the rest)
    padded = np.zeros(len(counts) + 2 * (window // 2))
    hist = padded[window // 2:window // 2 + len(counts)]
    hist[:] = counts
    # np.convolve's own correlation with the reversed kernel, the same one: np.convolve's
    # checks and its kernel's making cost more than the running mean of a few hundred bins
    mean = np.correlate(padded, _running_mean_kernel(window), mode="valid")
    return float(np.abs(hist - mean).sum() / len(z))


@functools.lru_cache(maxsize=None)
def _running_mean_kernel(window: int) -> np.ndarray:
    kernel = np.ones(window) / window
    kernel.flags.writeable = False
    return kernel


def _sharpest_square_to(points: np.ndarray, wall_normal: np.ndarray) -> np.ndarray:
    """The up square to a wall under which the cloud is sharpest, from the pair it belongs to.

    On the circle of directions square to a side wall lie both the true up, which flattens the
    floor and the treads, and the climb direction, which flattens the risers: the right-angled
    pair sharpest in sum holds both. Of the two, up is the one nearer +z.
    """
    axis = unit(wall_normal)
    base = unit_or_none(np.array([0.0, 0.0, 1.0]) - axis[2] * axis)
    if base is None:
        return np.array([0.0, 0.0, 1.0])
    across = np.cross(axis, base)
    z_base, z_across = rows_times(points, base), rows_times(points, across)

    def pair_score(deg):
        # cos and sin of the angle as scalars: the values the search always took. The heights one
        # angle at a time: products broadcast over a table of several angles are slower
        ang = np.radians(deg)
        c, s = np.cos(ang), np.sin(ang)
        return _sharpness_of(c * z_base + s * z_across) + _sharpness_of(c * z_across - s * z_base)

    best_deg, best = 0.0, -np.inf
    for step_deg, centre, span in ((2.0, 45.0, 45.0), (0.2, None, 2.0)):
        centre = best_deg if centre is None else centre
        for deg in np.arange(centre - span, centre + span + 1e-9, step_deg):
            score = pair_score(deg)
            if score > best:
                best_deg, best = float(deg), score
    ang = np.radians(best_deg)
    first = np.cos(ang) * base + np.sin(ang) * across
    second = np.cos(ang) * across - np.sin(ang) * base
    return max((first, -first, second, -second), key=lambda v: v[2])


def _largest_level_plane(points: np.ndarray, normals: np.ndarray, cos_tilt: float, seed: int,
                         level_axes: list, upright_axes: list = (), tries: int = 8) -> tuple:
    """(up or None, every candidate up seen, the big walls' (normal, d), the level the up stands in
    for or None, whether the up is the largest level's own and that level as thin as a real one)
    from the largest planes: the floor, checked against the walls.

    Votes of local normals are biased on sparse lidar rings, whose neighbourhoods are lines;
    planes fitted to a whole floor or wall are not. A flight's treads and risers also lie within a
    few centimetres of one inclined plane (the thesis's stair plane), which can outgrow a small
    landing; walls stand square to the true up, and two of them give it as their cross product.
    `level_axes` are the voted normal axes within the tilt cone: the treads' up among them stands
    in for a level that is a stair plane (`_treads_up_for`); without treads in view, the up square
    to the risers among `upright_axes` (the others) and a wall does (`_upright_up_for`).
    """
    rest, rest_n = points, normals
    if len(rest) > 4000:  # floors and walls are big: a sample finds them as well
        pick = np.random.default_rng(seed).choice(len(rest), 4000, replace=False)
        rest, rest_n = take_rows(rest, pick), take_rows(rest_n, pick)
    total = len(rest)
    sample = rest
    scores, agreements, level_fits = [], [], []
    levels, walls = [], []
    for attempt in range(tries):
        if len(rest) < 100:
            break
        fit = ransac_plane(rest, 0.03, 150, seed + attempt)
        if fit is None:
            break
        normal, offset, inliers = fit
        if len(inliers) < 0.02 * total:
            break
        if abs(normal[2]) >= cos_tilt:
            on_plane = take_rows(rest, inliers)
            lsq, lsq_d = fit_plane_lsq(on_plane)
            level = lsq if lsq[2] > 0 else -lsq
            level_fits.append((on_plane, lsq, lsq_d))  # its thickness is read for the largest level alone
            # where normals are good (dense clouds) a real level's points face along it; the stair
            # plane's face up or forward. Sparse rings give poor normals everywhere: size decides
            inlier_n = take_rows(rest_n, inliers)
            agree = float(np.mean(np.abs(rows_times(inlier_n, normal)) > np.cos(np.radians(10))))
            # ... unless they face along a voted axis of their own more than along it: the treads
            # under a stair plane (URG 22006: 22 % of its inliers face it, 76 % the treads' voted up)
            facing_other = max((float(np.mean(np.abs(rows_times(inlier_n, axis)) > np.cos(np.radians(10))))
                                for axis in level_axes if abs(axis @ normal) < np.cos(np.radians(10))), default=0.0)
            if _share_under(sample, level, _depth_under_sensor(lsq, lsq_d)) >= MAX_SHARE_UNDER_LEVEL:
                # ground has nothing under it; the stair plane through a descending flight's
                # nosings has the treads' backs a few centimetres under it (HDL-32E 16101: 2.1
                # times its inliers). Its normals' agreement earns it nothing: there the nosings'
                # ring arcs agreed with it (0.63), and the far rings of the floor 3.5 m down
                # agreed with nothing
                agree = 0.0
            scores.append(len(inliers) * (0.2 + agree))
            agreements.append(agree if agree >= facing_other else 0.0)
            levels.append(level)
        elif abs(normal[2]) < np.sin(np.radians(30)) and len(inliers) >= 0.05 * total:
            walls.append((normal, offset))  # only big walls: posts and box sides point anywhere
        keep = np.ones(len(rest), bool)
        keep[inliers] = False
        rest, rest_n = take_rows(rest, keep), take_rows(rest_n, keep)
    order = sorted(range(len(levels)), key=lambda i: -scores[i])
    levels = [levels[i] for i in order]
    stood_in_for = None
    thin = False  # whether levels[0] is the largest level itself, as thin as a real level
    if levels:
        largest = order[0]
        # a stair plane is a slab as thick as the steps' profile allows; a level is as thin as the noise
        thick = agreements[largest] < STAIR_PLANE_AGREE and _rms_distance(*level_fits[largest]) >= STAIR_PLANE_RMS_M
        # a level passing within NEAR_SENSOR_LEVEL_M of the sensor is no ground it stands over: the
        # stair plane of a flight going down from the landing (URG 26036: 7 cm under the sensor,
        # its tread strips' normals bent toward it by neighbourhoods across their edges)
        near_sensor = _depth_under_sensor(*level_fits[largest][1:]) < NEAR_SENSOR_LEVEL_M
        thin = not thick
        if thick or near_sensor:
            level = levels[0]
            levels[0], stood_in_for = _stand_in_for(levels[0], thick, sample, points, normals, level_axes,
                                                    upright_axes, walls, cos_tilt)
            thin = thin and levels[0] is level
    wall_up = None
    for i in range(len(walls)):
        for j in range(i + 1, len(walls)):
            cross = np.cross(walls[i][0], walls[j][0])
            if np.linalg.norm(cross) > np.sin(np.radians(30)):
                wall_up = unit(cross) * np.sign(cross[2])
                break
        if wall_up is not None:
            break
    if wall_up is None or wall_up[2] < cos_tilt:
        return (levels[0] if levels else None), levels, walls, stood_in_for, thin
    for level in levels:  # largest first
        if level @ wall_up > np.cos(np.radians(4)):
            return level, levels, walls, (stood_in_for if level is levels[0] else None), thin and level is levels[0]
    # no level surface square to the walls: the walls are the better witness
    return wall_up, levels + [wall_up], walls, None, False


NEAR_SENSOR_LEVEL_M = 0.25  # no sensor is mounted this low over the level it stands on
STAIR_PLANE_AGREE = 0.2  # a level plane whose points' normals agree with it less may be a stair plane
# ... and one whose inliers lie further from it (RMS) too: stair planes 1.4 to 1.7 cm, levels 0.7 to 1.1
STAIR_PLANE_RMS_M = 0.0125
# a slab's sharpness is its own thickness: the treads' up comes out as sharp as it, a hair more or
# less (URG 1057: 0.998 of it; 11027: 0.988; 8097: 0.916, each within 0.1 deg of the true up)
STAND_IN_SHARPNESS = 0.9
MAX_VOTE_BIAS_DEG = 10.0  # how far the treads' own points may move a voted axis (seen: up to 9.1 deg, URG 11086)


def _share_under(points: np.ndarray, up: np.ndarray, d: float) -> float:
    """The returns 4 to 30 cm under the plane up . x + d = 0 within its footprint, per return on it.

    The footprint: the UNDER_CELL_M cells, in the plane's own frame, that hold its returns.
    """
    in_plane = rows_times(points, rotation_to_up(up).T)
    heights = in_plane[:, 2] + d
    on_plane = np.abs(heights) < 0.03
    n_on = np.count_nonzero(on_plane)
    if not n_on:
        return 0.0
    cells = np.floor(in_plane[:, :2] / UNDER_CELL_M).astype(np.int64)
    cells -= cells.min(axis=0)
    # cell numbers on a dense grid: a bincount marks the footprint in half the time of np.isin
    ids = cells[:, 0] * (int(cells[:, 1].max()) + 1) + cells[:, 1]
    footprint = np.bincount(ids[on_plane], minlength=int(ids.max()) + 1) > 0
    under = (heights < -0.04) & (heights > -0.3) & footprint[ids]
    return float(np.count_nonzero(under) / n_on)


# a level with as many returns under it as on it is no ground: the first true level in each of 56
# scenes of every kind had 0 (51 of them) to 0.19, the stair planes taken for levels 1.5 and 2.1
MAX_SHARE_UNDER_LEVEL = 1.0
UNDER_CELL_M = 0.25


def _depth_under_sensor(normal: np.ndarray, d: float) -> float:
    """How far below the sensor (the origin) the plane normal . x + d = 0 lies, along its upward normal."""
    return float(d * np.sign(normal[2]))


def _stand_in_for(level: np.ndarray, thick: bool, sample: np.ndarray, points: np.ndarray, normals: np.ndarray,
                  level_axes: list, upright_axes: list, walls: list, cos_tilt: float) -> tuple:
    """(the up that stands in for a largest level that may be a stair plane, or the level itself;
    the level when alternatives need only beat it, and the stand-in, clearly, else None).

    The treads' up stands in first (`_treads_up_for`). A thick level's keeps the full margin over
    itself (URG 10047's came out 2.3 deg worse with the reduced one). Without treads in view, a
    thick level with a wall beside it takes the up square to the risers and the wall
    (`_upright_up_for`) and the reduced margin: what clearly beats the plane and is sharper than
    it wins (URG 9087 and 20047 kept ups 0.7 and 0.2 deg off, where it was 2.7 and 1.2 deg off).
    """
    treads_up = _treads_up_for(level, sample, points, normals, level_axes)
    if treads_up is not level:
        return treads_up, (None if thick else level)
    if thick and walls:
        upright_up = _upright_up_for(level, sample, normals, walls[0][0], upright_axes, cos_tilt)
        if upright_up is not level:
            return upright_up, level
    return level, None


def _treads_up_for(level: np.ndarray, sample: np.ndarray, points: np.ndarray, normals: np.ndarray,
                   level_axes: list) -> np.ndarray:
    """The treads' up in place of a largest level that may be a stair plane, or the level itself.

    A robot pitched on a flight lies parallel to its stair plane, which then passes for a level: its
    points face their treads' up, a voted normal axis more than 10 deg from the plane. Refined on
    the treads' own points, it stands in for the level when the cloud is nearly as sharp under the
    vote or under the refined axis as under the plane (but not so much sharper that the vote wins
    anyway). Called only for a level as thick as a stair plane: a lidar's landing also has normals
    that disagree with it, but its inliers lie thin.
    """
    level_sharp = level_sharpness(sample, level)
    facing = [axis * np.sign(axis[2]) for axis in level_axes if abs(axis @ level) < np.cos(np.radians(10))]
    sharpness = [level_sharpness(sample, axis) for axis in facing]
    # a vote SHARPER than the level wins over it in estimate_up as it is
    if not facing or max(sharpness) >= SHARPER * level_sharp:
        return level
    # the vote itself is biased: a degree or more of it blurs the treads' levels. A refinement
    # that moves it further than a vote's bias found no treads along it (URG 7037: a vote 61 deg
    # off up, moved 24 deg onto a wall)
    on_treads = [_level_axis_on_treads(points, normals, axis) for axis in facing]
    stand_ins = [(axis, up) for axis, up, sharp in zip(facing, on_treads, sharpness)
                 if axis @ up >= np.cos(np.radians(MAX_VOTE_BIAS_DEG))
                 and max(sharp, level_sharpness(sample, up)) >= STAND_IN_SHARPNESS * level_sharp]
    if not stand_ins:
        return level
    return max(stand_ins, key=lambda pair: pair[0][2])[1]


def _upright_up_for(level: np.ndarray, sample: np.ndarray, normals: np.ndarray, wall_normal: np.ndarray,
                    upright_axes: list, cos_tilt: float) -> np.ndarray:
    """The up square to the risers and a wall, in place of a stair plane seen without treads, or the level.

    A tilting laser pitched on a flight, its treads above it, sees the risers ahead and the side
    walls and no tread (URG 10097: 11 risers; the stair plane, 38 deg off up, was taken for the
    level, and no voted axis lay in the tilt cone). Risers and walls both stand upright: up is
    square to both normals, refined on the normals of both families (all square to it). It stands
    in when the cloud is nearly as sharp under it as under the plane.
    """
    wall_normal = unit(wall_normal)
    risers = [axis for axis in upright_axes if abs(axis @ wall_normal) < np.cos(np.radians(RISER_WALL_APART_DEG))]
    if not risers:
        return level
    up = unit(np.cross(risers[0], wall_normal))
    up *= np.sign(up[2])
    cos_facing = np.cos(np.radians(UPRIGHT_FACING_DEG))
    upright = (np.abs(rows_times(normals, risers[0])) > cos_facing) | (np.abs(rows_times(normals, wall_normal)) > cos_facing)
    if upright.sum() >= MIN_UPRIGHT_NORMALS:
        family = take_rows(normals, upright)
        _, vectors = np.linalg.eigh(family.T @ family)
        refined = vectors[:, 0] * np.sign(vectors[2, 0])  # the direction the normals least point along
        if refined @ up > np.cos(np.radians(MAX_VOTE_BIAS_DEG)):
            up = refined
    if up[2] < cos_tilt or level_sharpness(sample, up) < STAND_IN_SHARPNESS * level_sharpness(sample, level):
        return level
    return up


RISER_WALL_APART_DEG = 60.0  # a voted upright axis this far from the wall's normal is the risers'
UPRIGHT_FACING_DEG = 15.0  # the normals of a riser or wall point along its axis within this
MIN_UPRIGHT_NORMALS = 30  # fewer riser and wall normals leave the crossed axes unrefined


def _level_axis_on_treads(points: np.ndarray, normals: np.ndarray, axis: np.ndarray,
                          passes: int = 2) -> np.ndarray:
    """The common normal of the surfaces facing along `axis`, each piece fitted about its own centre.

    A voted normal axis is the mean of normals in a cone, biased by a degree or more (by 4 deg on
    a pitched tilting laser's few treads); the treads' points themselves pin their common up,
    whatever each tread's extent.
    """
    for _ in range(passes):
        facing = np.abs(rows_times(normals, axis)) > np.cos(np.radians(TREAD_FACING_DEG))
        if facing.sum() < MIN_PIECE_POINTS:
            break
        pts = take_rows(points, facing)
        labels = np.asarray(to_o3d(pts).cluster_dbscan(eps=PIECE_GAP_M, min_points=5, print_progress=False))
        # each piece's points in their order in the cloud, grouped by one sort instead of a mask each
        order = np.argsort(labels, kind="stable")
        bounds = np.searchsorted(labels[order], np.arange(labels.max() + 2))
        pieces = [pts[order[lo:hi]] for lo, hi in zip(bounds[:-1], bounds[1:]) if hi - lo >= MIN_PIECE_POINTS]
        if not pieces:
            break
        _, _, vt = np.linalg.svd(np.concatenate([_piece_core(piece) for piece in pieces]), full_matrices=False)
        axis = vt[-1] * np.sign(vt[-1] @ axis)
    return axis


TREAD_FACING_DEG, PIECE_GAP_M, MIN_PIECE_POINTS = 15.0, 0.08, 30
PIECE_CORE_PERCENTILES = (20, 80)  # the part of a piece, across its narrow side, that its plane is fitted on


def _piece_core(piece: np.ndarray) -> np.ndarray:
    """A piece's points about their centre, its edges across its narrow side left out.

    A tread seen from above is a strip a few ring lines deep whose front edge holds the nosing's
    returns and whose back edge the shadow of the next: both bend its plane about its length, by
    5 to 23 deg on the strips of URG 22006 and 16016, whose cores lie within 1.3 deg of level.
    """
    centred = piece - piece.mean(axis=0)
    _, vectors = np.linalg.eigh(centred.T @ centred)  # ascending: normal, narrow side, length
    across = rows_times(centred, vectors[:, 1])
    lo, hi = sorted_percentiles(np.sort(across), PIECE_CORE_PERCENTILES)
    core = take_rows(centred, (across >= lo) & (across <= hi))
    return core - core.mean(axis=0)


def column_means(rows: np.ndarray) -> np.ndarray:
    """rows.mean(axis=0) of (N, K) rows, to the last bit, in about half the time: numpy sums down
    an array's rows one after another, as a running sum does, and divides by N."""
    return np.add.accumulate(rows, axis=0)[-1] / len(rows)


def _rms_distance(points: np.ndarray, normal: np.ndarray, d: float) -> float:
    """RMS distance of the points from the plane normal.p + d = 0 (normal of unit length)."""
    return float(np.sqrt(np.mean((rows_times(points, normal) + d) ** 2)))


def fit_line(x: np.ndarray, y: np.ndarray, weight: Optional[np.ndarray] = None) -> tuple:
    """(slope, intercept) of the (weighted) least-squares line y = intercept + slope x, from sums
    centred on the mean abscissa: np.polyfit and np.linalg.lstsq take an SVD and checks that cost
    several times these sums for a line. The abscissae must not all be equal."""
    if weight is None:
        x_mean, y_mean = x.sum() / len(x), y.sum() / len(y)
        dx = x - x_mean
        slope = float((dx * y).sum() / (dx * dx).sum())
    else:
        w_sum = weight.sum()
        x_mean, y_mean = (weight * x).sum() / w_sum, (weight * y).sum() / w_sum
        dx = x - x_mean
        slope = float((weight * dx * y).sum() / (weight * dx * dx).sum())
    return slope, float(y_mean - slope * x_mean)


def fit_plane_lsq(points: np.ndarray) -> tuple:
    """(unit normal, d) of the least-squares plane n.p + d = 0."""
    centroid = column_means(points)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    normal = vt[-1]
    return normal, -float(normal @ centroid)


def ransac_plane(points: np.ndarray, distance_m: float, iterations: int, seed: int) -> Optional[tuple]:
    """Seeded RANSAC plane: (unit normal, d, inlier indices) or None.

    open3d 0.20's segment_plane with every trial run (probability 1: its early stop depends on
    thread timing), re-done in numpy with the very same trials, scores, choice and least-squares
    polish, so that it gives the same planes to the last bit; but the trials are scored together,
    a block at a time, instead of a pass over the points each (`_supports`).
    """
    n = len(points)
    if n < 3:
        return None
    trials = _open3d_triples(n, iterations, seed)
    p0 = take_rows(points, trials[:, 0])
    normals = np.cross(take_rows(points, trials[:, 1]) - p0, take_rows(points, trials[:, 2]) - p0)
    x, y, z = normals.T
    length = np.sqrt((x * x + y * y) + z * z)
    spans = length > 0  # three collinear points span no plane
    a, b, c = (normals[spans] / length[spans, None]).T
    p0 = p0[spans]
    offsets = -((a * p0[:, 0] + b * p0[:, 1]) + c * p0[:, 2])
    columns = np.ascontiguousarray(points.T)
    support = _supports(columns, a, b, c, offsets, distance_m)
    if len(support) == 0 or support.max() == 0:
        return None
    # the most inliers; among equals the smallest RMS distance (squares summed in order, as open3d)
    tied = np.nonzero(support == support.max())[0]
    dist = _plane_distances(columns, a[tied], b[tied], c[tied], offsets[tied], np.empty((2, len(tied), n)))
    inside = dist < distance_m
    rms = np.sqrt(np.cumsum(np.where(inside, dist * dist, 0.0), axis=1)[:, -1] / support[tied])
    inliers = np.nonzero(inside[np.argmin(rms)])[0]
    model = _plane_from_points(take_rows(points, inliers))
    norm = np.linalg.norm(model[:3])
    if norm == 0 or len(inliers) < 3:
        return None
    return model[:3] / norm, float(model[3] / norm), inliers


def _supports(columns: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray,
              distance_m: float) -> np.ndarray:
    """Inlier count of every plane (a, b, c, d) over the points (columns of the (3, N) `columns`),
    as open3d counts them: |a x + b y + c z + d| < distance_m, the terms added in open3d's order.

    The distances of a block of planes come from one matrix product (four passes over its table
    instead of eight: twice as fast), which adds the terms in another order. Either sum lies within
    4.5e-16 (|a x| + |b y| + |c z| + |d|) of the exact value, so the two differ by less than a
    thousandth of `margin`: a point further than the margin from the threshold is counted alike
    either way, and a block with any point nearer to it (next to none) is counted again in open3d's
    order.
    """
    n = columns.shape[1]
    homogeneous = np.empty((4, n))
    homogeneous[:3] = columns
    homogeneous[3] = 1.0
    planes = np.stack([a, b, c, d], axis=1)
    margin = 1e-12 * (float(np.abs(columns).sum(axis=0).max(initial=0.0)) + float(np.abs(d).max(initial=0.0)) + 1.0)
    surely_in, maybe_in = distance_m - margin, distance_m + margin
    support = np.zeros(len(planes), np.int64)
    # blocks of products small enough to stay on one BLAS thread, their table in the cache
    rows = max(1, _GEMM_ONE_THREAD // (4 * n))
    table = np.empty((min(rows, len(planes)), n))
    for i in range(0, len(planes), rows):
        block = slice(i, i + rows)
        dist = np.matmul(planes[block], homogeneous, out=table[:len(planes[block])])
        np.abs(dist, out=dist)
        # counted as bytes summed into 16 bits when every count fits, twice as fast as a count_nonzero
        # a row (count_nonzero along an axis casts and sums, several times slower)
        inside = dist < surely_in
        support[block] = (np.add.reduce(inside.view(np.uint8), axis=1, dtype=np.uint16) if n < 2**16
                          else [np.count_nonzero(row) for row in inside])
        if np.count_nonzero(dist < maybe_in) != support[block].sum():
            exact = _plane_distances(columns, a[block], b[block], c[block], d[block], np.empty((2, len(dist), n)))
            support[block] = [np.count_nonzero(row) for row in exact < distance_m]
    return support


def _plane_distances(columns: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray,
                     buffers: np.ndarray) -> np.ndarray:
    """|a x + b y + c z + d| of every plane (rows) to every point (columns of the (3, N) `columns`),
    the terms added in open3d's order, (a x + c z) + (b y + d), so that the inliers at the
    threshold are open3d's too; written into the first of the two (planes, N) `buffers`."""
    x, y, z = columns
    dist, term = buffers
    np.multiply(a[:, None], x, out=dist)
    np.multiply(c[:, None], z, out=term)
    dist += term
    np.multiply(b[:, None], y, out=term)
    term += d[:, None]
    dist += term
    return np.abs(dist, out=dist)


_STREAMS = threading.local()


def _legacy_stream(seed: int) -> np.random.RandomState:
    """np.random.RandomState(seed), re-seeded rather than made anew: a new one first seeds itself
    from the OS entropy pool, which costs ten times the draws. One per thread."""
    stream = getattr(_STREAMS, "stream", None)
    if stream is None:
        stream = _STREAMS.stream = np.random.RandomState()
    stream.seed(seed)
    return stream


def _open3d_triples(n: int, iterations: int, seed: int) -> np.ndarray:
    """(iterations, 3) indices: the samples of open3d's segment_plane, three distinct points a trial
    drawn by std::uniform_int_distribution(0, n - 1) (libstdc++: multiply-shift with rejection) on
    std::mt19937(seed), which is numpy's legacy RandomState stream; a draw already in its trial is
    dropped and the next one taken."""
    stream = _legacy_stream(seed)
    reject_below = (2**32 - n) % n
    drawn = np.empty(0, np.int64)
    while True:
        if len(drawn) < 3 * iterations:
            raw = stream.randint(0, 2**32, size=3 * iterations - len(drawn) + 8, dtype=np.uint32)
            product = raw.astype(np.uint64) * np.uint64(n)
            accepted = (product >> np.uint64(32))[(product & np.uint64(0xFFFFFFFF)) >= reject_below]
            drawn = np.concatenate([drawn, accepted.astype(np.int64)])
            continue
        trials = drawn[:3 * iterations].reshape(iterations, 3)
        repeats = (trials[:, 1] == trials[:, 0]) | (trials[:, 2] == trials[:, 0]) | (trials[:, 2] == trials[:, 1])
        if not repeats.any():
            return trials
        first = int(np.argmax(repeats))  # drop its repeated draw; the trials after it shift by one
        drawn = np.delete(drawn, 3 * first + (1 if trials[first, 1] == trials[first, 0] else 2))


def _plane_from_points(points: np.ndarray) -> np.ndarray:
    """(a, b, c, d), |(a, b, c)| = 1: open3d's least-squares plane, from the 2x2 minors of the
    scatter matrix, with its sums taken in order (so the plane is open3d's to the last bit)."""
    centroid = [float(np.cumsum(column)[-1]) / len(points) for column in points.T]
    r = points - np.array(centroid)
    xx, xy, xz, yy, yz, zz = (float(np.cumsum(r[:, i] * r[:, j])[-1])
                              for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))
    det_x, det_y, det_z = yy * zz - yz * yz, xx * zz - xz * xz, xx * yy - xy * xy
    if det_x > det_y and det_x > det_z:
        abc = [det_x, xz * yz - xy * zz, xy * yz - xz * yy]
    elif det_y > det_z:
        abc = [xz * yz - xy * zz, det_y, xy * xz - yz * xx]
    else:
        abc = [xy * yz - xz * yy, xy * xz - yz * xx, det_z]
    norm = math.sqrt((abc[0] * abc[0] + abc[1] * abc[1]) + abc[2] * abc[2])
    if norm == 0:
        return np.zeros(4)
    a, b, c = (v / norm for v in abc)
    return np.array([a, b, c, -((a * centroid[0] + b * centroid[1]) + c * centroid[2])])
