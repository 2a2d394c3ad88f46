"""The 2016 thesis pipeline (`method: thesis`): Zavrsni.cpp (stairs) and Ograda.cpp (railing).

A faithful port with open3d in place of PCL, kept as the baseline the default detector is measured
against. Parameters come from `config.thesis`. Where the C++ relies on PCL behaviour, the PCL
behaviour is reproduced (RANSAC's adaptive iteration count with probability 0.99, refitting the
coefficients and re-selecting the inliers after RANSAC, SACSegmentation's default of 50 iterations
for the line model), with two deliberate exceptions:

- PCL's VoxelGrid silently passes a cloud through when a 1 cm leaf overflows its 32-bit voxel index
  (clouds wider than about 13 m); open3d's voxel_down_sample has no such limit and always filters.
- The plane loops are bounded by `thesis.max_planes` (the C++ has no bound).

What the thesis measures is mapped onto the `Staircase` contract; what it cannot measure (step
count, rise, run, nosings, confidence) is 0, None or empty. It assumes the cloud's frame has z up
with the floor about 1 m below the sensor (the z pass-through window), so `gravity` is not used.
"""
from __future__ import annotations

import math
import time
from typing import Optional

import numpy as np
import open3d as o3d

from . import geometry as geo
from .config import Config
from .result import DetectionResult, Floor, Railing, Staircase

# PCL's SACSegmentation defaults, which Zavrsni.cpp keeps for the line model (it never calls
# setMaxIterations / setProbability on `lseg`), and the probability of the plane RANSACs.
PCL_DEFAULT_ITERATIONS = 50
PCL_PROBABILITY = 0.99
# Safety bound on the line loop inside one stair plane (the C++ has none).
MAX_LINES_PER_PLANE = 1000
RANSAC_CHUNK = 50  # plane RANSAC trials per open3d call (see segment_plane)
Z_AXIS = np.array([0.0, 0.0, 1.0])


def voxel_grid(points: np.ndarray, leaf_m: float) -> np.ndarray:
    """VoxelGrid: the centroid of the points in each occupied cube of side `leaf_m` (0 = no filter)."""
    if leaf_m <= 0 or len(points) == 0:
        return np.asarray(points, dtype=np.float64)
    return np.asarray(geo.to_o3d(points).voxel_down_sample(leaf_m).points)


def _pcl_trials(inlier_fraction: float, sample_size: int, probability: float = PCL_PROBABILITY) -> float:
    """PCL RANSAC's adaptive trial count k = log(1 - p) / log(1 - w^s)."""
    eps = np.finfo(float).eps
    p_no_outliers = min(max(1.0 - inlier_fraction ** sample_size, eps), 1.0 - eps)
    return math.log(1.0 - probability) / math.log(p_no_outliers)


def segment_plane(points: np.ndarray, distance_m: float, iterations: int) -> Optional[tuple]:
    """SACSegmentation(SACMODEL_PLANE, SAC_RANSAC, optimised coefficients) -> (plane, inlier indices).

    open3d's RANSAC draws from its global generator: the caller seeds it once with
    `o3d.utility.random.seed`. open3d stops early in parallel threads, which makes its answer
    depend on thread timing even with a seed; run with probability 1 (every trial done) it is
    reproducible. So the trials run in chunks of RANSAC_CHUNK with probability 1, and PCL's
    adaptive count (probability 0.99) decides after each chunk whether more are needed, up to
    `iterations`. After RANSAC the coefficients are refitted on the inliers and the inliers
    re-selected with the refitted plane, as PCL does. None when no plane is found.
    """
    n = len(points)
    if n < 3:
        return None
    cloud = geo.to_o3d(points)
    best, done, needed = np.empty(0, np.int64), 0, int(iterations)
    while done < needed:
        trials = min(RANSAC_CHUNK, needed - done)
        _, inliers = cloud.segment_plane(distance_threshold=distance_m, ransac_n=3, num_iterations=trials,
                                         probability=1.0)
        done += trials
        if len(inliers) > len(best):
            best = np.asarray(inliers, dtype=np.int64)
            needed = min(int(iterations), math.ceil(_pcl_trials(len(best) / n, 3)))
    if len(best) < 3:
        return None
    plane = np.append(*geo.fit_plane_lsq(points[best]))  # PCL optimizeModelCoefficients: smallest eigenvector
    refined = np.flatnonzero(np.abs(points @ plane[:3] + plane[3]) <= distance_m)
    if len(refined) == 0:
        return None
    return plane, refined


def statistical_outlier_removal(points: np.ndarray, mean_k: int, stddev_mult: float) -> np.ndarray:
    """StatisticalOutlierRemoval: keep points whose mean distance to their k neighbours is within
    mean + stddev_mult * sigma over the cloud."""
    if len(points) < 2:
        return points
    # PCL's meanK neighbours exclude the point itself, open3d's include it (at distance 0): k + 1
    # scales every mean distance by k / (k + 1), which leaves the selection unchanged.
    # open3d refuses a multiplier of 0, which PCL accepts (keep points at or below the mean).
    _, kept = geo.to_o3d(points).remove_statistical_outlier(nb_neighbors=int(mean_k) + 1,
                                                        std_ratio=max(float(stddev_mult), 1e-9))
    return points[np.asarray(kept, dtype=np.int64)]


def _line_distances(points: np.ndarray, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(M, N) distances of every point to each of M lines (unit directions)."""
    v = points[None, :, :] - origins[:, None, :]
    along = np.einsum("mnk,mk->mn", v, directions)
    return np.sqrt(np.maximum(np.einsum("mnk,mnk->mn", v, v) - along ** 2, 0.0))


def _line_valid(direction: np.ndarray, axis: np.ndarray, eps_rad: float, model: str) -> np.ndarray:
    """PCL's isModelValid for SACMODEL_PARALLEL_LINE (or the perpendicular variant, see below)."""
    cos = np.clip(np.abs(direction @ axis), 0.0, 1.0)
    angle = np.arccos(cos)  # min(angle, pi - angle) of PCL, through |cos|
    if model == "parallel":
        return angle <= eps_rad
    return (math.pi / 2 - angle) <= eps_rad


def ransac_line(points: np.ndarray, axis: np.ndarray, eps_rad: float, distance_m: float,
                rng: np.random.Generator, model: str = "parallel",
                max_iterations: int = PCL_DEFAULT_ITERATIONS,
                probability: float = PCL_PROBABILITY) -> np.ndarray:
    """SACSegmentation(SACMODEL_PARALLEL_LINE, SAC_RANSAC, optimised coefficients): inlier indices.

    PCL's SACMODEL_PARALLEL_LINE accepts a line only when the LINE's direction lies within `eps_rad`
    of `axis` (isModelValid); an invalid model counts 0 inliers, and the refitted line is
    validated again before its inliers are selected, so a fit that leans off the axis yields no
    inliers at all. model="perpendicular" instead accepts lines within `eps_rad` of perpendicular
    to the axis - not the thesis, see `detect_thesis`.

    The RANSAC loop is PCL's: two distinct random points per trial, the trial count adapted to
    log(1 - p) / log(1 - w^2) after each better model, at most max_iterations + 1 trials. The
    trials are evaluated in one batch, then the sequential stopping rule is replayed, which gives
    the same answer as the loop.
    """
    n = len(points)
    if n < 2:
        return np.empty(0, np.int64)
    trials = max_iterations + 1
    first = rng.integers(n, size=trials)
    second = rng.integers(n - 1, size=trials)
    second = second + (second >= first)
    origins = points[first]
    delta = points[second] - origins
    length = np.linalg.norm(delta, axis=1)
    ok = length > 0
    directions = np.zeros_like(delta)
    directions[ok] = delta[ok] / length[ok, None]
    valid = ok & _line_valid(directions, axis, eps_rad, model)
    counts = np.zeros(trials, np.int64)
    chunk = max(1, int(4e6 // max(n, 1)))
    idx = np.flatnonzero(valid)
    for start in range(0, len(idx), chunk):
        sel = idx[start:start + chunk]
        counts[sel] = (_line_distances(points, origins[sel], directions[sel]) <= distance_m).sum(axis=1)

    best, best_count, k, done = -1, -1, 1.0, 0
    for t in range(trials):
        if done >= k:
            break
        if counts[t] > best_count:
            best, best_count = t, int(counts[t])
            k = _pcl_trials(best_count / n, 2, probability)
        done += 1
    if best < 0 or not valid[best] or best_count < 2:
        return np.empty(0, np.int64)
    inliers = np.flatnonzero(_line_distances(points, origins[best:best + 1], directions[best:best + 1])[0]
                             <= distance_m)
    # optimizeModelCoefficients: the line through the inliers' centroid along their principal axis,
    # refitted WITHOUT the axis constraint; selectWithinDistance then checks the constraint again.
    centroid = points[inliers].mean(axis=0)
    _, _, vt = np.linalg.svd(points[inliers] - centroid, full_matrices=False)
    direction = vt[0]
    if not _line_valid(direction[None, :], axis, eps_rad, model)[0]:
        return np.empty(0, np.int64)
    return np.flatnonzero(_line_distances(points, centroid[None, :], direction[None, :])[0] <= distance_m)


def pca_end_points(points: np.ndarray) -> tuple:
    """pcl::PCA project / getMinMax3D / reconstruct: the extreme points along the principal axis.

    Like PCL, min and max are taken per PCA coordinate; reconstructing them keeps the principal
    coordinate and the other two coordinates' extremes, so the end points sit off the line's
    middle by the spread across it (a few millimetres here).
    """
    mean = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - mean, full_matrices=False)
    if vt.shape[0] < 3:  # fewer than 3 points: complete the basis
        basis = np.linalg.qr(np.vstack([vt, np.eye(3)]).T)[0].T[:3]
    else:
        basis = vt
    proj = (points - mean) @ basis.T
    lo = mean + proj.min(axis=0) @ basis
    hi = mean + proj.max(axis=0) @ basis
    return lo, hi


def euclidean_clusters(points: np.ndarray, tolerance_m: float, min_size: int, max_size: int) -> list:
    """EuclideanClusterExtraction: connected components of the graph "closer than tolerance_m".

    Exact, and light on memory for a 1 m tolerance: points that share a grid cell of side
    tolerance / sqrt(3) are always connected; two cells (at most 2 cells apart on each axis) are
    connected when their closest pair of points is within the tolerance. Clusters outside
    [min_size, max_size] are dropped (not split), the rest returned largest first, as PCL does.
    """
    n = len(points)
    if n == 0:
        return []
    cell = tolerance_m / math.sqrt(3.0) * (1.0 - 1e-9)
    keys = np.floor((points - points.min(axis=0)) / cell).astype(np.int64)
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(inverse, kind="stable")
    bounds = np.searchsorted(inverse[order], np.arange(len(uniq) + 1))
    members = [order[bounds[c]:bounds[c + 1]] for c in range(len(uniq))]
    lookup = {tuple(k): c for c, k in enumerate(uniq.tolist())}
    parent = list(range(len(uniq)))

    def find(c: int) -> int:
        while parent[c] != c:
            parent[c] = parent[parent[c]]
            c = parent[c]
        return c

    offsets = [(a, b, c) for a in range(-2, 3) for b in range(-2, 3) for c in range(-2, 3)
               if (a, b, c) > (0, 0, 0)]
    tol2 = tolerance_m ** 2
    for ca, key in enumerate(uniq.tolist()):
        pa = points[members[ca]]
        for off in offsets:
            cb = lookup.get((key[0] + off[0], key[1] + off[1], key[2] + off[2]))
            if cb is None:
                continue
            ra, rb = find(ca), find(cb)
            if ra == rb:
                continue
            pb = points[members[cb]]
            if len(pa) * len(pb) <= 250_000:
                d2 = ((pa[:, None, :] - pb[None, :, :]) ** 2).sum(axis=2).min()
                near = d2 <= tol2
            else:
                near = float(np.min(np.asarray(geo.to_o3d(pa).compute_point_cloud_distance(geo.to_o3d(pb))))) <= tolerance_m
            if near:
                parent[ra] = rb
    roots = np.array([find(c) for c in range(len(uniq))])[inverse]
    clusters = [np.flatnonzero(roots == r) for r in np.unique(roots)]
    clusters = [c for c in clusters if min_size <= len(c) <= max_size]
    clusters.sort(key=lambda c: (-len(c), c[0]))
    return clusters


def _angle_deg(n1: np.ndarray, n2: np.ndarray) -> float:
    cos = abs(float(n1 @ n2)) / math.sqrt(float(n1 @ n1) * float(n2 @ n2))
    return math.degrees(math.acos(min(cos, 1.0)))


def _oriented_up(plane: np.ndarray) -> np.ndarray:
    plane = plane / np.linalg.norm(plane[:3])
    return -plane if plane[2] < 0 else plane


def _zavrsni(cloud: np.ndarray, cfg, rng: np.random.Generator, line_model: str, stage_ms: dict) -> dict:
    """Zavrsni.cpp on the voxelised cloud: floor, stair planes, lines, the figures it prints."""
    out = {"floor": None, "floor_points": np.empty((0, 3)), "stairs": 0}
    t0 = time.perf_counter()
    ground = cloud[(cloud[:, 2] >= cfg.floor_z_min_m) & (cloud[:, 2] <= cfg.floor_z_max_m)]
    found = segment_plane(ground, cfg.ransac_distance_m, cfg.ransac_iterations)
    stage_ms["floor"] = (time.perf_counter() - t0) * 1000.0
    if found is None:
        return out
    floor = _oriented_up(found[0])
    out["floor"], out["floor_points"] = floor, ground[found[1]]
    n1 = floor[:3]

    stair_points, line_ms = [], 0.0
    best_angle, best_plane = 0.0, None
    mean_width_sum, stairs = 0.0, 0
    longest, longest_ends = 0.0, None
    z_low, z_high = math.inf, -math.inf
    axis = Z_AXIS
    eps_rad = math.radians(cfg.line_eps_deg)
    t0 = time.perf_counter()
    remaining, total, planes = cloud, len(cloud), 0
    # The floor's inliers stay in the cloud: Zavrsni.cpp segments the whole voxelised cloud again.
    while len(remaining) > cfg.remaining_fraction * total and planes < cfg.max_planes:
        found = segment_plane(remaining, cfg.ransac_distance_m, cfg.ransac_iterations)
        if found is None:
            break
        plane, inliers = found
        angle = _angle_deg(n1, plane[:3])
        if cfg.plane_angle_min_deg < angle < cfg.plane_angle_max_deg:
            if angle > best_angle:
                best_angle, best_plane = angle, plane
            plane_pts = statistical_outlier_removal(remaining[inliers], cfg.sor_mean_k, cfg.sor_stddev)
            stair_points.append(plane_pts)
            tl = time.perf_counter()
            # "suma": this plane's longest line. Zavrsni.cpp keeps the end points of the longest
            # line over ALL planes (najnaj) and averages the per-plane longest lines, planes
            # without any line counting 0 in that mean - reproduced as written.
            plane_longest, rest, lines = 0.0, plane_pts, 0
            while len(rest) > cfg.remaining_fraction * len(plane_pts) and lines < MAX_LINES_PER_PLANE:
                # With axis (0, 0, 1) PCL's PARALLEL_LINE only accepts lines within line_eps_deg of
                # VERTICAL. A plane inclined 15-45 degrees holds no line steeper than its own
                # inclination (>= 45 degrees off vertical), so on a clean stair plane every trial
                # is invalid and the loop ends at once: no width and no height. All it can catch
                # is two points stacked nearly vertically inside the 1 cm slab (where the slab
                # cuts a riser, or noise); their inliers are a blob a few cm across whose PCA
                # refit mostly leans out of the cone (no inliers, loop ends), else a "line" of a
                # few cm - a measure of the slab's thickness, never of the stair's width.
                # line_model="perpendicular" gives the step-edge lines the thesis meant.
                line = ransac_line(rest, axis, eps_rad, cfg.line_distance_m, rng, model=line_model)
                if len(line) == 0:
                    break
                lo, hi = pca_end_points(rest[line])
                length = float(np.linalg.norm(hi - lo))
                z_low, z_high = min(z_low, lo[2], hi[2]), max(z_high, lo[2], hi[2])
                if length > plane_longest:
                    plane_longest = length
                    if length > longest:
                        longest, longest_ends = length, (lo, hi)
                rest = np.delete(rest, line, axis=0)
                lines += 1
            line_ms += (time.perf_counter() - tl) * 1000.0
            mean_width_sum += plane_longest
            stairs += 1
        remaining = np.delete(remaining, inliers, axis=0)
        planes += 1
    stage_ms["planes"] = (time.perf_counter() - t0) * 1000.0 - line_ms
    stage_ms["lines"] = line_ms
    out.update(stairs=stairs, slope_deg=best_angle, plane=best_plane,
               points=np.vstack(stair_points) if stair_points else np.empty((0, 3)),
               width_m=mean_width_sum / stairs if stairs and longest_ends is not None else None,
               height_m=z_high - z_low if longest_ends is not None else None,
               ends=longest_ends, planes=planes)
    return out


def _ograda(cloud: np.ndarray, cfg, stair: dict, climb: Optional[np.ndarray]) -> Optional[Railing]:
    """Ograda.cpp on the voxelised cloud: box beside the stairs, planes removed, largest cluster."""
    box = cloud[(cloud[:, 1] >= cfg.railing_y_min_m) & (cloud[:, 1] <= cfg.railing_y_max_m)
                & (cloud[:, 0] >= cfg.railing_x_min_m) & (cloud[:, 0] <= cfg.railing_x_max_m)]
    remaining, total, planes = box, len(box), 0
    while len(remaining) > cfg.remaining_fraction * total and planes < cfg.max_planes:
        found = segment_plane(remaining, cfg.railing_plane_distance_m, cfg.railing_plane_iterations)
        if found is None:
            break
        remaining = np.delete(remaining, found[1], axis=0)
        planes += 1
    clusters = euclidean_clusters(remaining, cfg.railing_cluster_tolerance_m,
                                  cfg.railing_cluster_min_points, cfg.railing_cluster_max_points)
    if not clusters:
        return None
    # Ograda.cpp saves every cluster and calls the railing "such a cluster"; the largest is taken.
    pts = remaining[clusters[0]]
    # The thesis reports no rail height. Here: the rail top's height above the stair plane
    # (A3..D3, through the nosings on a sparse cloud), measured vertically at the rail's own x, y,
    # over the part of the cluster beside the stair points; failing that, above their lowest z.
    height = None
    plane, stair_pts = stair.get("plane"), stair.get("points")
    if plane is not None and abs(plane[2]) > 1e-6:
        sel = pts
        if climb is not None and stair_pts is not None and len(stair_pts):
            along, s = pts @ climb, stair_pts @ climb
            inside = (along >= s.min()) & (along <= s.max())
            if inside.any():
                sel = pts[inside]
        plane_z = -(plane[0] * sel[:, 0] + plane[1] * sel[:, 1] + plane[3]) / plane[2]
        height = float(np.max(sel[:, 2] - plane_z))
    elif stair_pts is not None and len(stair_pts):
        height = float(pts[:, 2].max() - stair_pts[:, 2].min())
    start, end = pca_end_points(pts)
    # The thesis's box is on -y, the right side seen climbing; a box moved to +y is the left side.
    side = "left" if (cfg.railing_y_min_m + cfg.railing_y_max_m) > 0 else "right"
    return Railing(side=side, height_m=height, start=tuple(start), end=tuple(end), points=pts)


def detect_thesis(points: np.ndarray, config: Config, line_model: str = "parallel") -> DetectionResult:
    """The thesis pipeline on one cloud (z up, floor about 1 m below the sensor) -> DetectionResult.

    line_model: "parallel" is the thesis as written (PCL SACMODEL_PARALLEL_LINE with axis z, i.e.
    near-vertical lines, which measure nothing on a clean stair plane); "perpendicular" swaps in
    lines within line_eps_deg of horizontal, the step edges whose longest one the thesis meant as
    the width. Not reachable through `detect()`; for tests and comparisons.

    One staircase is reported when at least one plane lies between plane_angle_min_deg and
    plane_angle_max_deg from the floor: slope = the steepest such plane, width = the mean over
    those planes of their longest line, height = max z - min z of all line end points,
    first_nosing_left / right = the end points of the longest line (left = larger y), plane = A3..D3.
    """
    if line_model not in ("parallel", "perpendicular"):
        raise ValueError(f"line_model must be 'parallel' or 'perpendicular', got {line_model!r}")
    start = time.perf_counter()
    cfg = config.thesis
    # every stage is listed, 0 when skipped (no floor: no plane loop; no stairs: no railing)
    stage_ms: dict = {"voxel": 0.0, "floor": 0.0, "planes": 0.0, "lines": 0.0, "railing": 0.0}
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[np.isfinite(pts).all(axis=1)]

    t0 = time.perf_counter()
    cloud = voxel_grid(pts, cfg.voxel_leaf_m)
    stage_ms["voxel"] = (time.perf_counter() - t0) * 1000.0

    o3d.utility.random.seed(int(config.seed))
    rng = np.random.default_rng(config.seed)
    stair = _zavrsni(cloud, cfg, rng, line_model, stage_ms)
    floor = None
    up = (0.0, 0.0, 1.0)
    if stair["floor"] is not None:
        floor = Floor(plane=tuple(float(c) for c in stair["floor"]), points=stair["floor_points"])
        up = tuple(float(c) for c in stair["floor"][:3])

    staircases = []
    if stair["stairs"]:
        plane = _oriented_up(stair["plane"])
        up_v = np.asarray(up)
        horizontal = plane[:3] - (plane[:3] @ up_v) * up_v
        # The stair plane's upward normal leans downhill: climbing is the opposite way.
        climb = -horizontal / np.linalg.norm(horizontal) if np.linalg.norm(horizontal) > 1e-9 else None
        left = right = None
        if stair["ends"] is not None:
            a, b = stair["ends"]
            # Zavrsni.cpp calls the PCA minimum "left", but the PCA axis sign is arbitrary: the
            # contract's left is the +y end.
            left, right = (a, b) if a[1] >= b[1] else (b, a)
        railing = None
        if config.railing.enabled:
            t0 = time.perf_counter()
            o3d.utility.random.seed(int(config.seed))  # Ograda.cpp is a separate program
            railing = _ograda(cloud, cfg, {"plane": plane, "points": stair["points"]}, climb)
            stage_ms["railing"] = (time.perf_counter() - t0) * 1000.0
        staircases.append(Staircase(
            direction="up", steps=0, rise_m=None, run_m=None,
            width_m=stair["width_m"], slope_deg=stair["slope_deg"], height_m=stair["height_m"],
            step_rises_m=[], step_runs_m=[],
            first_nosing_left=None if left is None else tuple(left),
            first_nosing_right=None if right is None else tuple(right),
            left_edge_distance_m=None if left is None else float(np.linalg.norm(left)),
            right_edge_distance_m=None if right is None else float(np.linalg.norm(right)),
            railing_left=railing is not None and railing.side == "left",
            railing_right=railing is not None and railing.side == "right",
            railing_height_m=None if railing is None else railing.height_m,
            plane=tuple(float(c) for c in plane),
            climb_direction=None if climb is None else tuple(float(c) for c in climb),
            confidence=None,
            nosings=[], railings=[] if railing is None else [railing],
            points=stair["points"], step_index=np.zeros(len(stair["points"]), np.int32)))
    return DetectionResult(points_in=len(pts), runtime_ms=(time.perf_counter() - start) * 1000.0,
                           floor=floor, staircases=staircases, up=up, method="thesis", stage_ms=stage_ms)
