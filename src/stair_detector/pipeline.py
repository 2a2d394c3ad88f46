"""The default detector: gravity frame, floor, flight profiles, steps, width, railing.

Stages (each timed in `DetectionResult.stage_ms`):
1. preprocess: range crop, voxel grid, normals facing the sensor;
2. up: given gravity, or the largest level plane checked against the walls, refined on all levels;
3. floor (`pod`): of the horizontal levels below the sensor the one seen nearest it, RANSAC-refined;
4. seeds: candidate climbing directions from risers (vertical surfaces facing the sensor) and from
   the layout of the points above and below the floor;
5. flights (`stube`): the tread/riser polyline fitted to each seed's side profile (flight.py),
   steps read off one by one, validated against the configured building-code ranges;
6. railing: rails beside each measured edge, at rail height above the nosing line.
"""
from __future__ import annotations

import logging
import time
from typing import NamedTuple, Optional

import numpy as np

from . import geometry as geo
from .config import Config
from .flight import (MAX_LEVEL_RMS_M, NONE, FlightFrame, is_strip, max_strip_depth_m, refine_lattice, search_profile,
                     tread_interior)
from .railing import find_railings
from .result import DetectionResult, Floor, Staircase


log = logging.getLogger("stair_detector.detect")


class _Rejected(NamedTuple):
    """Why _measure rejected a lattice; `lattice_off` when what failed points to the lattice's rise or run
    being wrong rather than to the returns being no flight's."""
    why: str
    lattice_off: bool


def _reject(why: str, *args, lattice_off: bool = False) -> _Rejected:
    log.debug("flight candidate rejected: " + why, *args)
    return _Rejected(why, lattice_off)


class _Timer:
    def __init__(self):
        self.stages: dict = {}
        self._t = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        # (a stage run again, the flights on a second floor, adds to its time)
        self.stages[name] = round(self.stages.get(name, 0.0) + (now - self._t) * 1000.0, 2)
        self._t = now


def detect_default(points: np.ndarray, config: Config, gravity: Optional[np.ndarray] = None) -> DetectionResult:
    timer = _Timer()
    pre = config.preprocess
    pts = geo.crop_range(points, pre.min_range_m, pre.max_range_m)
    pts = geo.voxel_down(pts, pre.voxel_leaf_m)
    if len(pts) < 10:
        return DetectionResult(len(points), 0.0, None, [], (0.0, 0.0, 1.0), stage_ms=timer.stages)
    normals = geo.normals_toward_sensor(pts, pre.normal_radius_m, pre.normal_max_nn)
    timer.lap("preprocess")

    rng = np.random.default_rng(config.seed)
    if gravity is not None:
        up = -geo.unit(gravity)
    else:
        up = geo.estimate_up(pts, normals, rng, config.floor.max_sensor_tilt_deg)
    R = geo.rotation_to_up(up)
    g_pts = geo.rows_times(pts, R.T)
    timer.lap("up")

    if gravity is None:
        # every level surface in view (floor, landing, treads) shares the one up: fitted
        # together they pin it better than any one of them, a small landing least of all. A wall's
        # band at a level's height is no level: walls (and posts) are kept out. The other rows of
        # g_pts are taken as they are: a row's product is the same whatever rows go with it
        off_walls = np.flatnonzero(~_tall_structures(g_pts)[0])
        for _ in range(2):
            refined = _refine_up_on_levels(g_pts, off_walls)
            if refined is None:
                break
            up = geo.unit(R.T @ refined)
            R = geo.rotation_to_up(up)
            g_pts = geo.rows_times(pts, R.T)
    g_nrm = geo.rows_times(normals, R.T)
    pitched = _is_pitched(R)
    level_ground = _on_level_ground(R, config.stairs)
    floor = _find_floor(g_pts, g_nrm, config, below_m=0.15, pitched=pitched, level_ground=level_ground)
    if floor is None:
        # a tilting laser's base frame sits a few centimetres above the robot's footprint, and a
        # robot pitched on a flight may see no level lower than the tread ahead
        floor = _find_floor(g_pts, g_nrm, config, below_m=0.05, pitched=pitched, level_ground=level_ground)
    if floor is None and pitched:
        # a tilting laser pitched on a flight may see no level below it: the level nearest in view
        # (a tread ahead) stands in for the floor
        floor = _find_floor(g_pts, g_nrm, config, below_m=-1.0, pitched=pitched, level_ground=level_ground)
    floors = [floor]
    if config.floor.sensor_height_m > 0 and level_ground:
        known = _floor_at_known_height(g_pts, g_nrm, config, floor, -config.floor.sensor_height_m)
        if known is not floor:
            # the floor at the known height first; where no flight stands on it, the level seen
            # nearest is tried as before: a flight seen from above its top, its landing out of view,
            # rises toward the sensor from the floor below (URG 24026, HDL-32E 9071)
            floors = [known, floor]
    timer.lap("floor")

    floor_result, flights = _flights_on(floors[0], pts, g_pts, g_nrm, R, config, timer)
    if not flights and len(floors) > 1:
        # (the floor reported is the one the flights stand on; without a flight, the known one)
        seen_floor, seen_flights = _flights_on(floors[1], pts, g_pts, g_nrm, R, config, timer)
        if seen_flights:
            floor_result, flights = seen_floor, seen_flights
    if config.railing.enabled:
        for stair, frame in flights:
            find_railings(stair, frame, g_pts, R, config.railing)
    timer.lap("railing")
    staircases = [stair for stair, _ in flights]
    return DetectionResult(points_in=len(points), runtime_ms=0.0, floor=floor_result, staircases=staircases,
                           up=tuple(float(c) for c in up), method="default", stage_ms=timer.stages)


def _flights_on(floor, pts, g_pts, g_nrm, R, config, timer) -> tuple:
    """(the Floor result or None, [(Staircase, FlightFrame)]) of one floor (normal, d, inlier mask) or None."""
    if floor is None:
        timer.lap("flights")
        return None, []
    normal_g, d_g, on_floor = floor
    # the level in the gravity frame, not the plane's height under the sensor: a plane fitted
    # to a few ring arcs tilts by a degree or so, which is centimetres a flight away
    floor_h = _floor_height(g_pts, floor)
    floor_result = Floor(plane=(*(R.T @ normal_g), d_g), points=geo.take_rows(pts, on_floor))
    return floor_result, _find_flights(g_pts, g_nrm, on_floor, floor_h, R, config, timer)


LEVEL_BAND_MIN_WIDTH_M = 0.05  # RMS spread of a level band across its longest extent


def _refine_up_on_levels(g_pts: np.ndarray, rows: np.ndarray, max_change_deg: float = 3.0, max_levels: int = 8):
    """Common normal of the horizontal levels below the sensor among the `rows` of g_pts, in the
    gravity frame, or None."""
    z = g_pts[:, 2][rows]  # the column, then its rows: twice as fast as both at once
    below = z[z < -0.1]
    if len(below) < 100:
        return None
    lo = below.min()
    hist = np.bincount(((below - lo) / 0.01).astype(np.int64))
    smooth = geo.smooth3(hist, 1.0)
    peaks = [i for i in np.argsort(-smooth)[:40] if smooth[i] >= 60]
    chosen = []
    for i in peaks:
        if all(abs(i - j) > 4 for j in chosen):
            chosen.append(i)
        if len(chosen) == max_levels:
            break
    # every level lies within half a bin above the highest point below -0.1: the points within
    # 0.02 of one lie below -0.075, and each level is looked for among those alone
    near_levels = np.flatnonzero(z < -0.06)
    z_near = z[near_levels]
    parts = []
    for i in chosen:
        level = lo + (i + 0.5) * 0.01
        q = geo.take_rows(g_pts, rows[near_levels[np.abs(z_near - level) < 0.02]])  # by index: faster than by mask
        if len(q) < 30 or np.ptp(q[:, 0]) + np.ptp(q[:, 1]) <= 1.0:
            continue
        centred = q - geo.column_means(q)
        # a strip (one ring arc, one scan line) tilts freely about its own length, and a slanted
        # surface crosses a height band as one: only an area pins the normal (URG 2117: a strip
        # 4 cm wide moved a 1.0 deg up to 4.4 deg)
        if np.sqrt(np.linalg.eigvalsh(centred.T @ centred / len(q))[1]) >= LEVEL_BAND_MIN_WIDTH_M:
            parts.append(centred)
    if len(parts) < 1:
        return None
    stacked = np.concatenate(parts)
    _, _, vt = np.linalg.svd(stacked, full_matrices=False)
    normal = vt[-1] * np.sign(vt[-1][2])
    if normal[2] < np.cos(np.radians(max_change_deg)):
        return None
    return normal


MAX_FLOOR_TILT_DEG = 10.0  # a floor plane tilted more against the cloud's up is no floor...
# ...unless this share of its returns, and this many times floor.min_points, lie within RANSAC's
# distance of one height
STRIP_FLOOR_SHARE, STRIP_FLOOR_POINTS_FACTOR = 0.8, 4
REACH_TIE_M = 0.05  # levels whose nearest returns lie this close alike are seen as near...
TIED_FLOOR_COUNT_FACTOR = 3  # ...and then the one with this many times the returns is the floor
# a level one rise below the nearest, reaching this little further, with this many times its
# returns is the floor: the nearest is the first tread, seen from a sensor held out over it
TREAD_OVER_FLOOR_REACH_M, TREAD_OVER_FLOOR_COUNT_FACTOR = 0.15, 10
FLOOR_PEAK_SHARE, PITCHED_FLOOR_PEAK_SHARE = 0.01, 0.05  # a level's least share of the strongest one's returns
REACH_MIN_RETURNS = 20  # a reach lies past this many of the nearest returns


def _reach_m(radial: np.ndarray) -> float:
    """How near the sensor's vertical returns at these horizontal distances come: their 10th
    percentile, so that a few stray returns nearer do not count, and past the nearest
    REACH_MIN_RETURNS, so that a small patch (a box top beside the robot) does not either. One
    measure for a level's reach and a cluster's, which are compared."""
    ordered = np.sort(radial)
    # (HDL-32E 19020: a box top's 12 returns 0.93 m off, 0.44 m over the floor, were the floor)
    return float(max(geo.sorted_percentiles(ordered, 10)[0], ordered[min(REACH_MIN_RETURNS, len(ordered)) - 1]))


def _levels_in_view(g_pts: np.ndarray, z: np.ndarray, sel: np.ndarray, below_m: float, share: float,
                    min_points: int) -> list:
    """(height, reach, returns) of each horizontal level among the rows `sel`, lowest first: the
    peaks of their height histogram (2 cm bins) holding at least `share` of the strongest one's
    returns, and their nearest returns' distance from the sensor's vertical (10th percentile)."""
    if len(sel) < min_points:
        return []
    z_sel = z[sel]
    bins = np.arange(z_sel.min(), -below_m + 0.02, 0.02)
    if len(bins) < 2:
        return []
    hist, edges = np.histogram(z_sel, bins=bins)
    smooth = geo.smooth3(hist, 0.5)
    is_peak = (smooth >= np.roll(smooth, 1)) & (smooth >= np.roll(smooth, -1))
    is_peak &= smooth >= max(min_points, share * smooth.max())
    radial = np.hypot(g_pts[:, 0][sel], g_pts[:, 1][sel])  # (each column, then its rows: faster)
    levels = []
    for peak in np.nonzero(is_peak)[0]:
        centre = 0.5 * (edges[peak] + edges[peak + 1])
        members = np.abs(z_sel - centre) < 0.03
        count = np.count_nonzero(members)
        if count >= min_points:
            levels.append((centre, _reach_m(radial[members]), count))
    return levels


def _floor_height(g_pts: np.ndarray, floor: tuple) -> float:
    """The floor's height in the gravity frame: the median of its returns, or the plane's own
    height when it holds none (a floor known to lie where the sensor sees none of it)."""
    normal_g, d_g, on_floor = floor
    if not on_floor.any():
        return float(-d_g / normal_g[2])
    # (the column, then its rows: twice as fast as both at once)
    return float(geo.sorted_median(np.sort(g_pts[:, 2][on_floor])))


def _floor_at_known_height(g_pts: np.ndarray, g_nrm: np.ndarray, config: Config, floor, height: float):
    """The floor at a known `height` in the gravity frame (floor.sensor_height_m under the sensor).

    The level found, when it lies there; else the plane fitted to the returns at that height; else
    the plane at that height, however few returns it holds. An HDL-32E's lowest beam (30.7 deg down)
    meets the ground 1.7 sensor heights out: on a small landing at the top of a flight the robot
    sees none of the landing, and the nearest level in view is a tread or the floor below (11 of the
    25 descending HDL-32E flights missed in the 30 bench sets 0 to 29000).
    """
    if floor is not None and abs(_floor_height(g_pts, floor) - height) <= SEEN_FLOOR_TOLERANCE_M:
        return floor
    fitted = _fit_floor_at(g_pts, g_nrm, config, height, *_heights_and_facing_up(g_pts, g_nrm, config))
    if fitted is not None and abs(_floor_height(g_pts, fitted) - height) <= FITTED_FLOOR_TOLERANCE_M:
        return fitted
    on_floor = np.abs(g_pts[:, 2] - height) < max(config.floor.ransac_distance_m, 0.02)
    return np.array([0.0, 0.0, 1.0]), -height, on_floor


# how far the floor may lie from the known sensor height (a mount's is known to a centimetre or two;
# a tread one rise below, rise_min_m 8 cm, is no floor): the level found nearest, up to 5 cm (a
# degree or two of up error moves a landing's returns by centimetres: URG 21096, 8036, 3.9 and 3.4
# cm); a plane fitted to whatever lies at that height, walls among it, up to 3 cm (HDL-32E 29011:
# 3.9 cm off in a band of wall returns, its landing unseen)
SEEN_FLOOR_TOLERANCE_M = 0.05
FITTED_FLOOR_TOLERANCE_M = 0.03


def _find_floor(g_pts: np.ndarray, g_nrm: np.ndarray, config: Config, below_m: float, pitched: bool,
                level_ground: bool):
    """(normal, d, inlier mask) of the floor in the gravity frame: the level the robot stands on.

    Among the horizontal levels at least `below_m` below the sensor, that is the one seen nearest
    to it: looking out from the robot, its own floor (or landing, or step) comes into view before
    any other. Of two levels seen about as near, the one with far more returns.
    Walls fill more height bins than a small landing does, so the strongest level is no guide.
    A sensor held out over the first tread of a flight (a camera over a stair mock-up) sees that
    tread nearest, and the floor it stands on one rise below, with far more returns: the floor.
    """
    fc = config.floor
    z, facing_up = _heights_and_facing_up(g_pts, g_nrm, config)
    below = z < -below_m
    if below.sum() < fc.min_points:
        return None
    # a level robot on a landing may see it and the treads below as strips by their edges, each a
    # twentieth of the floor below or less (URG 5106: 48 returns facing up on the landing, 393 on the
    # first tread, 9587 on the floor); a pitched robot sees the treads under it so, and they are no floor
    share = PITCHED_FLOOR_PEAK_SHARE if pitched else FLOOR_PEAK_SHARE
    sel = below & facing_up
    by_normals = sel.sum() >= fc.min_points
    levels = _levels_in_view(g_pts, z, np.flatnonzero(sel if by_normals else below), below_m, share,
                             fc.min_points)
    if not levels and by_normals and level_ground:
        # a far floor seen one lidar ring at a time gets normals off by more than the tolerance
        # (HDL-32E 7061: 30 of its 6140 returns face up), but facing up more than sideways. Not for
        # a robot that may stand on a flight: the floor below it is no floor of its own, and the
        # tread it stands on is found next (URG 18077)
        levels = _levels_in_view(g_pts, z, np.flatnonzero(below & (g_nrm[:, 2] > 0.5)), below_m, share,
                                 fc.min_points)
    level, best_reach, best_count = None, np.inf, 0
    for centre, reach, count in levels:
        # a lidar's lowest ring meets the landing it stands on and the tread just below its edge at
        # about one reach: of two levels that near alike, the one with far more returns is the
        # floor (HDL-32E 5091: a landing of 1843 returns at 1.19 m lost to a tread of 293 at 1.23)
        if reach < best_reach - REACH_TIE_M or (reach < best_reach + REACH_TIE_M
                                               and count > TIED_FLOOR_COUNT_FACTOR * best_count):
            level, best_reach, best_count = centre, min(reach, best_reach), count
    if level is None:
        return None
    # (one rise as the levels' 2 cm bins give it: a bin short of rise_min_m counts)
    one_rise = (config.stairs.rise_min_m - 0.02, config.stairs.rise_max_m)
    level = next((centre for centre, reach, count in levels
                  if one_rise[0] <= level - centre <= one_rise[1] and reach < best_reach + TREAD_OVER_FLOOR_REACH_M
                  and count > TREAD_OVER_FLOOR_COUNT_FACTOR * best_count), level)
    return _fit_floor_at(g_pts, g_nrm, config, level, z, facing_up)


def _heights_and_facing_up(g_pts: np.ndarray, g_nrm: np.ndarray, config: Config) -> tuple:
    """(every return's height in the gravity frame, contiguous; whether its normal is within
    floor.horizontal_tolerance_deg of up)."""
    cos_h = np.cos(np.radians(config.floor.horizontal_tolerance_deg))
    return np.ascontiguousarray(g_pts[:, 2]), g_nrm[:, 2] > cos_h


def _fit_floor_at(g_pts: np.ndarray, g_nrm: np.ndarray, config: Config, level: float, z: np.ndarray,
                  facing_up: np.ndarray):
    """(normal, d, inlier mask) of the floor plane fitted to the returns within 6 cm of height
    `level` in the gravity frame, or None when too few lie there; `z` and `facing_up` as
    _heights_and_facing_up gives them, passed in so that _find_floor computes them once."""
    fc = config.floor
    near = np.abs(z - level) < 0.06
    cand = np.nonzero(near & (facing_up | (np.abs(g_nrm[:, 2]) > 0.5)))[0]
    if len(cand) < fc.min_points:
        cand = np.nonzero(near)[0]
    if len(cand) < fc.min_points:
        return None
    if len(cand) > 4000:  # a sample pins a plane as well as the whole floor, at a fraction of the cost
        cand = np.sort(np.random.default_rng(config.seed).choice(cand, 4000, replace=False))
    fit = geo.ransac_plane(geo.take_rows(g_pts, cand), fc.ransac_distance_m, fc.ransac_iterations, config.seed)
    if fit is None:
        return None
    normal, d, inl = fit
    if normal[2] < 0:
        normal, d = -normal, -d
    if normal[2] >= np.cos(np.radians(MAX_FLOOR_TILT_DEG)):
        # least-squares polish on the inliers: RANSAC's normal is only as good as its three samples
        normal, d = geo.fit_plane_lsq(geo.take_rows(g_pts, cand[inl]))
        if normal[2] < 0:
            normal, d = -normal, -d
    else:
        # a strip of floor (a tilting laser's view of a short landing, 10 cm deep) tilts any plane
        # fitted to it toward the beams, along which the range noise smears it (URG 12116: 13 deg).
        # When its returns lie at one height the level is level in the cloud's up; a level of a
        # few dozen returns is no floor on that evidence (URG 12077: 30 returns of a tread behind)
        z_cand = z[cand]
        height = geo.sorted_median(np.sort(z_cand))
        at_height = np.count_nonzero(np.abs(z_cand - height) < fc.ransac_distance_m)
        if at_height < max(STRIP_FLOOR_SHARE * len(cand), STRIP_FLOOR_POINTS_FACTOR * fc.min_points):
            return None
        normal, d = np.array([0.0, 0.0, 1.0]), -height
    dist = geo.rows_times(g_pts, normal) + d
    on_floor = np.abs(dist) < max(fc.ransac_distance_m, 0.02)
    if on_floor.sum() < fc.min_points:
        return None
    return normal, d, on_floor


def _direction_seeds(g_pts, g_nrm, candidates, floor_h, cfg, floor_reach_m: Optional[float]) -> list:
    """(climb direction xy, (lat_lo, lat_hi), (s_lo, s_hi)) boxes where a flight may stand.

    Ascending flights climb away from the sensor, descending ones toward it, unless
    `_rises_from_beyond_view`. `floor_reach_m`: how near the sensor's vertical the floor's returns
    come, None for a robot that may stand on a flight.
    """
    seeds = []
    sin_v = np.sin(np.radians(cfg.vertical_tolerance_deg))
    p = geo.take_rows(g_pts, candidates)
    n = geo.take_rows(g_nrm, candidates)
    vertical = np.abs(n[:, 2]) < sin_v
    # risers face the sensor: the flight climbs away from their normal
    if vertical.sum() >= 20:
        climb = -geo.take_rows(n, vertical)[:, :2]
        climb /= np.linalg.norm(climb, axis=1, keepdims=True)
        az = np.degrees(np.arctan2(climb[:, 1], climb[:, 0]))
        hist, edges = np.histogram(az, bins=180, range=(-180, 180))
        smooth = hist + 0.5 * (np.roll(hist, 1) + np.roll(hist, -1))
        directions = []
        for idx in np.argsort(-smooth)[:60]:
            if smooth[idx] < 15 or len(directions) == 8:
                break
            ang = np.radians(0.5 * (edges[idx] + edges[idx + 1]))
            d = np.array([np.cos(ang), np.sin(ang)])
            if any(d @ prev > np.cos(np.radians(20)) for prev in directions):
                continue
            directions.append(d)
            members = vertical.copy()
            members[vertical] = geo.rows_times(climb, d) > np.cos(np.radians(12))
            seeds.extend((d, *box) for box in _boxes(p[members, :2], d, eps_m=0.45) if box[2] >= 30)
    # the layout of what rises above (or drops below) the floor: a flight is wide across its climb
    # going down, the flight lies between the robot's level and the lower floor, which may spread
    # far and wide and would swamp it
    lower = _lowest_level(p[:, 2], floor_h - 0.05)
    below = (p[:, 2] < floor_h - 0.05) & (p[:, 2] > (lower + 0.05 if lower is not None else -np.inf))
    for ascending, region in ((True, (p[:, 2] > floor_h + 0.05) & (p[:, 2] < 0.0)), (False, below)):
        if region.sum() < 30:
            continue
        in_region = geo.take_rows(p, region)
        for members in _clusters_2d(in_region[:, :2], eps_m=0.3):
            q = in_region[members, :2]
            hq = in_region[members, 2] - floor_h
            centre = q.mean(axis=0)
            uphill = _uphill(q, hq) if ascending else None
            from_above = uphill is not None and _rises_from_beyond_view(q, hq, centre, uphill, floor_reach_m, cfg)
            if uphill is not None:
                axes = [uphill]
            else:
                # a flight may be longer than wide or wider than long: both axes are candidates
                _, evecs = np.linalg.eigh(np.cov((q - centre).T))
                axes = [evecs[:, 0], evecs[:, 1]]
            if not ascending:
                strip_d = _strip_direction(q, hq, cfg.run_max_m)
                if strip_d is not None:
                    axes.insert(0, strip_d)
            for d in axes:
                if (d @ centre < 0) == ascending and not from_above:
                    d = -d
                seeds.extend((d, *box) for box in _boxes(q, d, eps_m=None))
    # the best supported first; a flight is rarely found from the twentieth guess
    seeds.sort(key=lambda seed: -seed[3])
    return [seed[:3] for seed in seeds[:MAX_SEEDS]]


def _rises_from_beyond_view(xy: np.ndarray, h: np.ndarray, centre: np.ndarray, uphill: np.ndarray,
                            floor_reach_m: Optional[float], cfg) -> bool:
    """Whether returns above the floor (at xy, centred on `centre`, h above it) that rise along
    `uphill` are a flight seen from above its top.

    They rise toward the sensor, several rises high, seen nearer than the floor itself but not beside
    the robot: the landing the robot stands on lies in the lidar's blind zone, out of view, and the
    level found is the floor below the flight (HDL-32E 2071, 10011).
    """
    if floor_reach_m is None or uphill @ centre >= 0:
        return False
    h_lo, h_hi = geo.sorted_percentiles(np.sort(h), [5, 95])
    if h_hi - h_lo < cfg.min_steps * cfg.rise_min_m:
        return False
    return FROM_ABOVE_MIN_REACH_M <= _reach_m(np.hypot(xy[:, 0], xy[:, 1])) < floor_reach_m


MAX_SEEDS = 8
# a flight seen from above its top, its landing out of view, lies beyond the lidar's blind zone; what
# rises within this of the sensor's vertical is the robot's own surroundings (a handrail beside a
# tilting laser on a landing, URG 20026: 0.41 m, whose box fitted 1.10 m of a 1.88 m flight)
FROM_ABOVE_MIN_REACH_M = 0.6
# a second fit of a seed whose first failed is a second guess: it must be clearly confident (the
# one false flight such fits gave on 1,560 clouds, a lattice 39 deg across a flight, had 0.50)
RETRY_MIN_CONFIDENCE = 0.55
# std of the profile's offsets below the nosing line, in rises: about 0.29 for a uniformly
# sampled flight, a few hundredths for the rings a lidar leaves on a ramp
MIN_BAND_DEPTH = 0.15
MAX_STEEPER_DEG = 4.0  # the steps' returns climb at most this much steeper than their lattice
LEVEL_ABOVE_SENSOR_MARGIN_M = 0.02  # a level this little under the sensor is seen edge-on, its top hidden
LATE_TREAD_EDGE_M = 0.05  # a tread's nearest returns this far past its lattice nosing miss its front edge
# share of a flight's tread cells (4 cm, clear of its risers and sides) holding returns both above
# and below the tread: none on the ascending flights found in 720 bench scenes, 4 to 67 % for
# "treads" cut from a box's oblique vertical side
MAX_WALLED_TREADS = 0.03
WALL_CELL_M = 0.04
SIDE_CLEARANCE_M = 0.06  # a flight's side boards and posts stand at its edges


def _uphill(xy: np.ndarray, h: np.ndarray, min_grade: float = 0.1) -> Optional[np.ndarray]:
    """Unit xy direction in which the points rise, from the plane fitted to their heights, or None
    when they hardly rise at all.

    Steps and ramps alike rise along their climb, whatever their outline: a flight of three or
    four treads is about as long as wide, and its principal axes may lie anywhere.
    """
    if len(xy) < 10:
        return None
    A = np.column_stack([xy - xy.mean(axis=0), np.ones(len(xy))])
    grad = np.linalg.lstsq(A, h, rcond=None)[0][:2]
    norm = float(np.linalg.norm(grad))
    return grad / norm if norm >= min_grade else None


def _lowest_level(z: np.ndarray, below_m: float, min_share: float = 0.2, max_under: float = 0.05):
    """Height of the floor under `below_m`: the strongest level there, when it holds a good share
    of those points and next to none lie under it (a flight running out of view has no floor
    below it, and its strongest level is its top tread)."""
    zb = z[z < below_m]
    if len(zb) < 50:
        return None
    lo = zb.min()
    hist = np.bincount(((zb - lo) / 0.02).astype(np.int64))
    peak = int(np.argmax(hist))
    if hist[max(peak - 1, 0):peak + 2].sum() < min_share * len(zb) or hist[:max(peak - 1, 0)].sum() > max_under * len(zb):
        return None
    return float(lo + (peak + 0.5) * 0.02)


def _clusters_2d(xy: np.ndarray, eps_m: float, min_points: int = 15) -> list:
    """Index arrays of the 2-D clusters of xy; DBSCAN runs on occupied cells, not on every point."""
    inverse, centres = geo.cell_centroids(xy, eps_m / 3.0)
    pcd = geo.to_o3d(np.column_stack([centres, np.zeros(len(centres))]))
    cell_labels = np.asarray(pcd.cluster_dbscan(eps=eps_m, min_points=1, print_progress=False))
    # (every cell holds points: the points' labels are the cells')
    return [members for lab, members in zip(*geo.index_groups(cell_labels[inverse]))
            if lab >= 0 and len(members) >= min_points]


def _boxes(xy: np.ndarray, d: np.ndarray, eps_m) -> list:
    """((lat_lo, lat_hi), (s_lo, s_hi)) of each 2-D cluster of xy (one box when eps_m is None)."""
    if len(xy) < 15:
        return []
    groups = [np.arange(len(xy))] if eps_m is None else _clusters_2d(xy, eps_m)
    lat_dir = np.array([-d[1], d[0]])
    out = []
    for g in groups:
        members = geo.take_rows(xy, g)
        lat = geo.rows_times(members, lat_dir)
        s = geo.rows_times(members, d)
        out.append(((float(lat.min()), float(lat.max())), (float(s.min()), float(s.max())), len(g)))
    return out


def _find_flights(g_pts, g_nrm, on_floor, floor_h, R, config, timer) -> list:
    """[(Staircase, FlightFrame)], the best first."""
    cfg = config.stairs
    z = g_pts[:, 2]
    ceiling = _ceiling_mask(g_pts)
    candidates = np.nonzero(~on_floor & ~ceiling & (np.abs(z - floor_h) <= cfg.max_height_m)
                            & (np.abs(z - floor_h) > 0.03))[0]
    if len(candidates) < cfg.min_step_points * cfg.min_steps:
        timer.lap("seeds")
        return []  # nothing stands off the floor
    candidate_pts = geo.take_rows(g_pts, candidates)  # gathered once for the tall cells and every seed's box
    tall, cells = _tall_structures(candidate_pts)
    # a robot that may stand on a flight sees the steps it has climbed behind it rise toward it
    # from the floor
    floor_reach = None
    if _on_level_ground(R, cfg) and on_floor.any():  # (a floor known to lie out of view has no reach)
        floor_xy = geo.take_rows(g_pts, np.flatnonzero(on_floor))[:, :2]
        floor_reach = _reach_m(np.hypot(floor_xy[:, 0], floor_xy[:, 1]))
    seeds = _direction_seeds(g_pts, g_nrm, candidates[~tall], floor_h, cfg, floor_reach)
    in_tall_cells = candidates[tall]  # every point of a tall cell: its columns are judged whole
    is_tall = np.zeros(len(g_pts), bool)
    is_tall[in_tall_cells] = True
    # a tread under a handrail shares its map cell with the rail: weightless in the fit like the
    # rail, but its returns still show the step
    overhung = np.zeros(len(g_pts), bool)
    overhung[in_tall_cells[_lowest_short_columns(geo.take_rows(g_pts, in_tall_cells), cells[tall])]] = True
    timer.lap("seeds")
    flights = []
    used = np.zeros(len(g_pts), bool)
    fits = []
    confident = []  # frames of flights fitted with confidence: seeds inside them add nothing
    for d, lat_box, s_box in seeds:
        centre = d * (0.5 * (s_box[0] + s_box[1])) + np.array([-d[1], d[0]]) * (0.5 * (lat_box[0] + lat_box[1]))
        if any(_footprint(centre[None, :], frame, 0.8, 0.3)[0] for frame in confident):
            continue
        stair = _fit_seed(g_pts, g_nrm, candidates, candidate_pts, is_tall, overhung, floor_h, d, lat_box, s_box, R,
                          config)
        if stair is not None:
            fits.append(stair)
            if stair[1].confidence >= 0.7:
                confident.append(stair[3])
    fits.sort(key=lambda item: -item[0])
    for score, stair, members, frame in fits:
        if used[members].mean() > 0.3:
            continue  # the same flight found from another seed
        used |= _footprint(g_pts[:, :2], frame, 0.4, 0.2)  # so that no second flight is found in it
        apart = [(i, _steps_apart(kept, kept_frame, stair, frame)) for i, (kept, kept_frame) in enumerate(flights)]
        twin = next(((i, k) for i, k in apart if k is not None), None)
        if twin is None:
            flights.append((stair, frame))
        elif (twin[1] < 0) == (stair.direction == "up"):
            # one flight seen in two pieces (a step between them out of view): the robot meets the
            # piece at its own end first, the bottom of a flight it climbs, the top of one it goes down
            flights[twin[0]] = (stair, frame)
    timer.lap("flights")
    return flights


def _first_nosing_xy(frame: FlightFrame) -> np.ndarray:
    return frame.s_first * frame.d + 0.5 * (frame.lat_lo + frame.lat_hi) * frame.lat_dir


def _steps_apart(a_stair: Staircase, a: FlightFrame, b_stair: Staircase, b: FlightFrame,
                 max_gap_m: float = 0.5) -> Optional[int]:
    """How many steps above flight a's first nosing flight b's lies, when b lies on a's lattice:
    the same direction, climb, rise and run, a whole number of steps off, beside or in line; else None."""
    if a_stair.direction != b_stair.direction or float(a.d @ b.d) < np.cos(np.radians(5.0)):
        return None
    rise, run = a_stair.rise_m, a_stair.run_m
    if abs(b_stair.rise_m - rise) > 0.15 * rise or abs(b_stair.run_m - run) > 0.15 * run:
        return None
    offset = _first_nosing_xy(b) - _first_nosing_xy(a)
    dh = (b.floor_h + b.h_first) - (a.floor_h + a.h_first)
    k = int(round(dh / rise))
    if k == 0 or abs(dh - k * rise) > 0.25 * rise or abs(float(offset @ a.d) - k * run) > 0.3 * run:
        return None
    b_mid, b_half = float(offset @ a.lat_dir) + 0.5 * (a.lat_lo + a.lat_hi), 0.5 * (b.lat_hi - b.lat_lo)
    if max(b_mid - b_half - a.lat_hi, a.lat_lo - b_mid - b_half) > max_gap_m:
        return None
    return k


def _search_direction(d: np.ndarray, score, span_deg: float) -> np.ndarray:
    """The unit xy direction within span_deg of d that maximises score(direction): 1 deg steps,
    then 0.2 deg steps around the best."""
    best, best_score = d, -np.inf
    for step_deg, span in ((1.0, span_deg), (0.2, 1.0)):
        centre = np.arctan2(best[1], best[0])
        for off in np.radians(np.arange(-span, span + 1e-9, step_deg)):
            cand = np.array([np.cos(centre + off), np.sin(centre + off)])
            value = score(cand)
            if value > best_score:
                best, best_score = cand, value
    return best


def _refine_direction(xy: np.ndarray, use: np.ndarray, d: np.ndarray, span_deg: float = 10.0) -> np.ndarray:
    """The climb direction that stacks the risers sharpest in the side profile.

    Seen along the right direction every riser collapses to one abscissa; a few degrees off, a
    1 m wide riser smears over several centimetres and passes for a tread.
    """
    q = geo.wide_rows(xy[use])  # multiplied by every candidate direction
    if len(q) < 20:
        return d

    def sharpness(cand):
        sv = geo.rows_times(q, cand)
        hist = np.bincount(((sv - sv.min()) / 0.01).astype(np.int64))
        return float(hist @ hist)  # whole counts: the float sum of their squares was exact too

    return _search_direction(d, sharpness, span_deg)


def _ceiling_mask(g_pts: np.ndarray, min_fraction: float = 0.05) -> np.ndarray:
    """Points of horizontal levels above the sensor: a ceiling or a soffit, never a tread.

    Judged by height alone: above the sensor, a ring arc's normal is as likely to point down as a
    real ceiling's, so normals cannot tell.
    """
    z = np.ascontiguousarray(g_pts[:, 2])
    z_above = z[z > 0.3]
    mask = np.zeros(len(z), bool)
    if len(z_above) < 50:
        return mask
    bins = np.arange(0.3, z_above.max() + 0.04, 0.03)
    if len(bins) < 2:
        return mask
    hist, edges = np.histogram(z_above, bins=bins)
    for peak in np.nonzero(hist > max(min_fraction * len(z_above), 50))[0]:
        level = (z >= edges[peak] - 0.03) & (z < edges[peak + 1] + 0.03)
        xy = geo.take_rows(g_pts, level)[:, :2]
        if np.ptp(xy[:, 0]) > 2.0 and np.ptp(xy[:, 1]) > 2.0 and _area_coverage(xy) > 0.3:
            mask |= level
    return mask


def _area_coverage(xy: np.ndarray, cell_m: float = 0.25) -> float:
    """Share of the bounding box's cells that hold points: a ceiling fills its box, the band of
    walls at one height (a lidar ring around a room) only rims it."""
    _, n = geo.cell_ids(xy, cell_m)
    extent = np.array([np.ptp(xy[:, 0]), np.ptp(xy[:, 1])])  # column by column: down an (N, 2) array is slow
    box = np.prod(np.floor(extent / cell_m) + 1)
    return n / max(box, 1.0)


def _footprint(xy: np.ndarray, frame: FlightFrame, s_margin_m: float, lat_margin_m: float) -> np.ndarray:
    """Which of the (N, 2) ground points lie over the flight, its box grown by the margins."""
    s = geo.rows_times(xy, frame.d)
    lat = geo.rows_times(xy, frame.lat_dir)
    s_lo, s_hi = sorted((frame.s_first, frame.s_last))
    return ((s > s_lo - s_margin_m) & (s < s_hi + s_margin_m)
            & (lat > frame.lat_lo - lat_margin_m) & (lat < frame.lat_hi + lat_margin_m))


# map cells in which walls, posts and furniture are told from steps: what spans more height in
# one cell than a riser can is tall
TALL_CELL_M = 0.1
TALL_EXTENT_M = 0.45


def _lowest_short_columns(p: np.ndarray, cells: np.ndarray, max_gap_m: float = 0.3) -> np.ndarray:
    """Points not part of a tall structure when judged by column: in each map cell, the lowest
    column of returns (no gap over `max_gap_m`) when it stands no taller than a riser can. `cells`:
    the points' map cells as _tall_structures numbered them among more points."""
    inverse = geo.renumbered(cells)  # (as cell_ids numbers the cells of these points alone)
    if len(p) == 0:
        return np.zeros(0, bool)
    z_rel = p[:, 2] - p[:, 2].min()
    # by cell, then by height: one sort on a packed key, several times faster than np.lexsort
    order = np.argsort(inverse * (float(z_rel.max()) + 1.0) + z_rel)
    z, cell = p[:, 2][order], inverse[order]  # (the column, then its rows: faster)
    new_column = np.ones(len(z), bool)
    new_column[1:] = (cell[1:] != cell[:-1]) | (np.diff(z) > max_gap_m)
    starts = np.flatnonzero(new_column)
    ends = np.append(starts[1:], len(z)) - 1
    lowest = np.ones(len(starts), bool)
    lowest[1:] = cell[starts[1:]] != cell[starts[:-1]]
    free_column = (z[ends] - z[starts] <= TALL_EXTENT_M) & lowest
    free = np.empty(len(p), bool)
    free[order] = free_column[np.cumsum(new_column) - 1]
    return free


def _tall_structures(p: np.ndarray) -> tuple:
    """(which points lie in map cells whose content spans more height than a riser can: walls,
    posts, furniture; every point's map cell, numbered by cell_ids).

    They are kept out of the direction seeds and carry no weight in the profile fit, since a wall
    at the back of a room faces the sensor exactly like a riser does.
    """
    inverse, n = geo.cell_ids(p[:, :2], TALL_CELL_M)
    hi = np.full(n, -np.inf)
    lo = np.full(n, np.inf)
    np.maximum.at(hi, inverse, p[:, 2])
    np.minimum.at(lo, inverse, p[:, 2])
    return (hi - lo)[inverse] > TALL_EXTENT_M, inverse


def _fit_seed(g_pts, g_nrm, candidates, candidate_pts, is_tall, overhung, floor_h, d, lat_box, s_box, R, config):
    stair, fit = _fit_box(g_pts, g_nrm, candidates, candidate_pts, is_tall, overhung, floor_h, d, lat_box,
                          (s_box[0] - 1.5, s_box[1] + 3.0), R, config)
    if stair is None and s_box[1] < 0.0:
        # a flight that climbs toward the sensor goes down away from it, to the floor below, which in
        # a box reaching 1.5 m past the seed's far end can hold several times the treads' returns
        # and swamp the fit (HDL-32E 2001: 361 returns on 1.2 m of floor, 30 to 60 on each tread
        # strip): again, in a box that ends half a metre past that end, along the seed's own
        # direction (refined on the box it can turn off the flight: HDL-32E 6101 and URG 10106,
        # with next to nothing past that end, are found by the kept direction alone)
        stair, fit = _fit_box(g_pts, g_nrm, candidates, candidate_pts, is_tall, overhung, floor_h, d, lat_box,
                              (s_box[0] - 0.5, s_box[1] + 3.0), R, config, keep_direction=True)
        if stair is not None and stair[1].confidence < RETRY_MIN_CONFIDENCE:
            stair = None
    if stair is None or stair[1].direction != "down" or len(stair[2]) == 0:
        return stair
    # a descending flight drops away from the sensor, where its far treads hold few returns and
    # seed nothing: its lattice is carried on in a box along the fitted direction that reaches
    # far below. Not fitted afresh there: the lower floor beyond would swamp a short flight
    frame = stair[3]
    # seen from above, the tread strips are ring arcs whose minor axes lean toward the sensor, and the
    # climb taken from them can be 4 to 7 deg off (HDL-32E 6061, 8071); side walls run along the flight
    d = frame.d
    along_walls = _side_walls_direction(g_pts, g_nrm, d, frame.lat_lo, frame.lat_hi,
                                        sorted((frame.s_first, frame.s_last)))
    if along_walls is not None:
        turn_deg = np.degrees(np.arccos(min(1.0, float(along_walls @ d))))
        if WALL_TURN_MIN_DEG < turn_deg < WALL_TURN_MAX_DEG:
            d = along_walls
    s_steps = geo.rows_times(g_pts[stair[2], :2], d)
    longer, _ = _fit_box(g_pts, g_nrm, candidates, candidate_pts, is_tall, overhung, floor_h, d,
                         (frame.lat_lo, frame.lat_hi),
                         (float(s_steps.min()) - 3.0, float(s_steps.max()) + 1.5), R, config,
                         lattice=(fit.a, fit.t, fit.r))
    # with as many steps, the fit that scores higher (confidence times the returns it explains)
    better = longer is not None and (longer[1].steps, longer[0]) > (stair[1].steps, stair[0])
    return longer if better else stair


def _fit_box(g_pts, g_nrm, candidates, candidate_pts, is_tall, overhung, floor_h, d, lat_box, s_range, R, config,
             lattice=None, keep_direction=False):
    """(_measure's result or None, the profile fit or None) of the candidates (at candidate_pts) in a box
    along d; with `lattice` (a, t, r) along d, that lattice is refined and d is kept; with
    `keep_direction`, d is kept and the lattice fitted afresh."""
    cfg = config.stairs
    lat_dir = np.array([-d[1], d[0]])
    idx, p = candidates, candidate_pts
    lat = geo.rows_times(p[:, :2], lat_dir)
    margin = 0.3
    # (selections as indices: gathering by a mask costs three times np.flatnonzero and a take)
    sel = np.flatnonzero((lat > lat_box[0] - margin) & (lat < lat_box[1] + margin))
    # the abscissae of the box's strip across alone (a row's product is the same whatever rows go with it)
    idx, p = idx[sel], geo.take_rows(p, sel)
    s_all = geo.rows_times(p[:, :2], d)
    sel = np.flatnonzero((s_all > s_range[0]) & (s_all < s_range[1]))
    idx, p = idx[sel], geo.take_rows(p, sel)  # the normals of the box alone, not of every candidate
    # surfaces that run along the climb (side walls, rails seen as lines) say nothing of the steps
    n = geo.take_rows(g_nrm, idx)
    across = np.flatnonzero(~((np.abs(geo.rows_times(n[:, :2], d)) < 0.5) & (np.abs(n[:, 2]) < 0.5)))
    idx, p = idx[across], geo.take_rows(p, across)
    if len(idx) < cfg.min_step_points * cfg.min_steps:
        return None, None
    h = p[:, 2] - floor_h
    weight = np.where(is_tall[idx], 0.0, 1.0)
    # a flight below the robot's level goes down from it, and turns its risers away from the sensor
    risers_in_view = weight[h > 0.05].sum() >= weight[h < -0.05].sum()
    if lattice is None and not keep_direction:
        d = _climb_direction(p[:, :2], h, weight, d, risers_in_view, cfg)
    tol_tread = max(cfg.level_tolerance_m, 0.02)
    tol_riser = tol_tread + 0.02
    s = geo.rows_times(p[:, :2], d)
    on_its_flight = _faces_up_along(R, d)
    if lattice is not None:
        search, fit = None, refine_lattice(s, h, weight, cfg, tol_tread, tol_riser, risers_in_view, lattice)
    else:
        search = search_profile(s, h, weight, cfg, tol_tread, tol_riser, risers_in_view)
        fit = None if search is None else search.best(on_its_flight=on_its_flight)
    if fit is None:
        return None, None
    box_overhung = overhung[idx]

    def measure(lattice_fit):
        return _measure(lattice_fit, d, idx, p, s, h, weight, box_overhung, g_pts, g_nrm, floor_h, R, config,
                        tol_riser)

    measured = measure(fit)
    other = None  # after a rejection, the one other lattice measured, and the confidence it must reach
    if isinstance(measured, _Rejected) and search is not None and risers_in_view:
        if on_its_flight:
            # a lattice of the risers' tops that explains more returns but is rejected as measured
            # does not lose the flight the lattice chosen without them measures (HDL-32E 32022, in a
            # set not tuned on)
            other, min_confidence = search.best(on_its_flight=True, from_risers=False), cfg.min_confidence
        elif measured.lattice_off:
            # a lattice at half the rise, or at a run the band's slope paired wrongly, measures steps
            # of uneven rise or climbs more gently than its returns (HDL-32E 17090: 0.43 m runs for
            # 0.34, 26040: 0.089 m rises for 0.164). The periodograms' pairs, which up a pitched
            # robot's flight are tried first, are then a second guess; kept, like _fit_seed's, only
            # when clearly confident: anywhere else free pairs fit clutter too (tried first on every
            # box, they gave 39 more false flights on 3,720 clouds, the 36 checked at confidences of
            # 0.31 to 0.59, for 3 more flights at 0.70 to 0.73)
            other, min_confidence = search.best(try_pairs=True), RETRY_MIN_CONFIDENCE
    if other is not None and (other.a, other.t, other.r) != (fit.a, fit.t, fit.r):
        again = measure(other)
        if not isinstance(again, _Rejected) and again[1].confidence >= min_confidence:
            return again, other
    return (None if isinstance(measured, _Rejected) else measured), fit


def _climb_direction(xy, h, weight, d, risers_in_view, cfg) -> np.ndarray:
    """The seed's climb direction d refined on the box's returns."""
    if risers_in_view:
        return _refine_direction(xy, weight > 0, d)
    strip_d = _strip_direction(xy[weight > 0], h[weight > 0], cfg.run_max_m)
    if strip_d is None:
        return d
    return strip_d if strip_d @ d > 0 else -strip_d


def _pooled_slope(x: np.ndarray, y: np.ndarray, groups: np.ndarray, keep: list) -> float:
    """dy/dx within groups (each group centred on its own mean), or 0 with too little spread."""
    num = den = 0.0
    for g in keep:
        m = groups == g
        if m.sum() < 5:
            continue
        dx = x[m] - x[m].mean()
        num += float(dx @ (y[m] - y[m].mean()))
        den += float(dx @ dx)
    return num / den if den > 0.01 else 0.0


def _steps_are_flat(s, h, tj, rj, steps, sensor_height_m: float, pitched: bool, max_tread_deg: float = 5.0,
                    max_riser_deg: float = 20.0) -> bool:
    """Treads level along the climb and risers upright: what tells steps from a ramp.

    s and h are measured from the sensor's vertical and from the floor, the sensor
    `sensor_height_m` above it. A return's range error moves it along its beam: a lidar's treads
    seen a few degrees below the sensor smear down and away at the beams' slope, and tilt between
    level and that slope (HDL-32E 2100 and 16040: 6 to 9 deg, three to four metres out). Only
    steps that rise from the floor (step 1 first) are given that allowance: a tread seen as one
    such ring arc says nothing of its own tilt, and box tops lined up at a lattice's levels above
    the floor pass for treads (HDL-32E 19000: three box tops 0.34 to 0.51 m up, each one arc 8 cm
    deep).

    Seen from below by a robot pitched on the flight the treads are only grazed, and their few
    returns smear along the beams, a few degrees off level; the risers then hold the returns, and
    stand upright. From a robot on the floor, a box's side beside a ramp does too (URG 1088).
    """
    riser_slope = abs(_pooled_slope(h, s, rj, steps))
    on_treads, on_risers = _one_of(tj, steps), _one_of(rj, steps)
    beam_slope = 0.0
    if on_treads.any() and steps[0] == 1:
        s_t = s[on_treads]
        s_t = np.where(s_t >= 0.0, np.maximum(s_t, 0.1), np.minimum(s_t, -0.1))  # (a tread under the sensor)
        beam_slope = float(geo.sorted_median(np.sort((h[on_treads] - sensor_height_m) / s_t)))
    beam_slope = float(np.clip(beam_slope, -MAX_BEAM_SMEAR_SLOPE, MAX_BEAM_SMEAR_SLOPE))
    tread_slope, allowance = _pooled_slope(s, h, tj, steps), np.tan(np.radians(max_tread_deg))
    if min(beam_slope, 0.0) - allowance <= tread_slope <= max(beam_slope, 0.0) + allowance:
        # risers holding a fraction of the level treads' returns are their nosings' corners, a few
        # returns each, which lean any way (HDL-32E 23110: 150 returns on the risers leaning 22 deg
        # against 395 on treads level within 5): the treads decide
        return (riser_slope <= np.tan(np.radians(max_riser_deg))
                or on_risers.sum() < FEW_RISERS_SHARE * on_treads.sum())
    grazed = pitched and on_treads.any() and geo.sorted_median(np.sort(h[on_treads])) > sensor_height_m
    return (grazed and on_risers.sum() >= RISERS_OVER_GRAZED_TREADS * on_treads.sum()
            and riser_slope <= np.tan(np.radians(UPRIGHT_DEG)))


# the beams' slope allowed for at most: treads seen more steeply lie near, where their returns cover
# their depth and their slope is their own (a ramp's must not pass for smear)
MAX_BEAM_SMEAR_SLOPE = float(np.tan(np.radians(15.0)))
RISERS_OVER_GRAZED_TREADS = 4.0  # risers holding this many times the treads' returns decide alone
UPRIGHT_DEG = 5.0  # ... when they stand this close to upright
FEW_RISERS_SHARE = 0.5  # risers holding less than this share of level treads' returns say nothing of the tilt


def _walled_treads(s, lat, h, tj, interior, levels, r) -> float:
    """Share of the levels' tread cells, in plan, that also hold returns both above and below the
    level (5 cm to one rise less 2 cm off it). Away from its risers and the flight's sides a tread
    has a riser's returns on one side at most; a box's oblique side, cut at the lattice levels,
    passes for treads and has returns at every height through them."""
    on_levels = _one_of(tj, levels)
    if not on_levels.any():
        return 0.0
    lat_lo, lat_hi = geo.sorted_percentiles(np.sort(lat[on_levels]), [2, 98])
    clear = interior & (lat > lat_lo + SIDE_CLEARANCE_M) & (lat < lat_hi - SIDE_CLEARANCE_M)
    cell, n_cells = geo.cell_ids(np.column_stack([s, lat]), WALL_CELL_M)
    cells = walled = 0
    for j in levels:
        m = (tj == j) & clear
        if m.sum() < 3:
            continue
        dh = h - float(geo.sorted_median(np.sort(h[m])))
        has_above = np.bincount(cell[(dh >= 0.05) & (dh <= r - 0.02)], minlength=n_cells) > 0
        has_below = np.bincount(cell[(dh <= -0.05) & (dh >= -(r - 0.02))], minlength=n_cells) > 0
        level_cells = np.unique(cell[m])
        cells += len(level_cells)
        walled += int((has_above[level_cells] & has_below[level_cells]).sum())
    return walled / cells if cells else 0.0


STRIP_SLICE_REACH_M = 1.2  # a tread's returns in a height slice lie this near its middle (half a wide flight's width)


def _strip_direction(xy: np.ndarray, h: np.ndarray, max_run_m: float) -> Optional[np.ndarray]:
    """The climb direction of a flight seen from above, along which its tread strips are thinnest.

    Seen from above, each tread shows the strip between its nosing and the shadow of the nosing
    above it; both edges are lines across the flight. Thin height slices below the floor that are
    such strips (one run deep at most, and longer than deep) pool their scatter matrices; the
    pooled matrix's minor axis is the climb, with no lattice fitted yet.
    """
    below = h < -0.05
    slices = np.floor(h[below] / 0.02).astype(np.int64)
    q = xy[below]
    pooled, n = np.zeros((2, 2)), 0
    for rows in geo.index_groups(slices)[1]:
        if len(rows) < 10:
            continue
        in_slice = q[rows]
        # a handrail sloping down beside the flight, or a wall's ring arc, crosses the slice's height
        # metres from the tread and would tilt its axes (HDL-32E 3101: the climb 27 deg off)
        middle = [geo.sorted_median(np.sort(in_slice[:, k])) for k in (0, 1)]  # (np.median's, without its checks)
        in_slice = in_slice[np.hypot(in_slice[:, 0] - middle[0], in_slice[:, 1] - middle[1]) <= STRIP_SLICE_REACH_M]
        if len(in_slice) < 10:
            continue
        c = in_slice - geo.column_means(in_slice)
        scatter = c.T @ c
        _, evecs = np.linalg.eigh(scatter)
        # the 5th and 95th percentiles along both axes at once, from the two axes' sorted coordinates end to end
        count = len(in_slice)
        ends = geo.run_percentiles(np.sort((c @ evecs).T, axis=1).ravel(), np.array([0, 0, count, count]),
                                   np.full(4, count), np.array([5.0, 95.0, 5.0, 95.0]))
        minor, major = ends[1] - ends[0], ends[3] - ends[2]
        if minor <= max_strip_depth_m(max_run_m) and major >= 2.0 * minor:
            pooled += scatter
            n += count
    if n < 30:
        return None
    return np.linalg.eigh(pooled)[1][:, 0]


FLOOR_EDGE_BAND_M, FLOOR_EDGE_MIN_NORMAL_Z = 0.02, 0.9  # the floor's returns: this near its height, facing up


def _floor_band(g_pts, floor_h, d, band_m, facing_up=None) -> tuple:
    """(lateral, abscissa) along d of the returns within band_m of the floor's height, and among
    `facing_up` (a mask) where given: projected after selecting, the band's rows alone."""
    near = np.abs(g_pts[:, 2] - floor_h) < band_m
    xy = geo.take_rows(g_pts, near if facing_up is None else near & facing_up)[:, :2]
    return geo.rows_times(xy, np.array([-d[1], d[0]])), geo.rows_times(xy, d)


def _front_edge(s: np.ndarray) -> float:
    """A tread's (or the floor's) front edge along the climb: its returns nearest the level below."""
    return float(geo.sorted_percentiles(np.sort(s), 2)[0])


def _floor_edge(g_pts, g_nrm, floor_h, d, lat_dir, p, observed_at, a, t, min_points) -> Optional[float]:
    """The front edge of the floor a flight goes down from, along d: the floor's returns nearest the
    drop, across the flight's observed points and within a run of the lattice's nosing 0, or None."""
    lat_seen = geo.rows_times(geo.take_rows(p, observed_at)[:, :2], lat_dir)
    if len(lat_seen) == 0:
        return None
    lat, s = _floor_band(g_pts, floor_h, d, FLOOR_EDGE_BAND_M, g_nrm[:, 2] > FLOOR_EDGE_MIN_NORMAL_Z)
    near = (lat >= lat_seen.min()) & (lat <= lat_seen.max()) & (s >= a - 0.5 * t) & (s <= a + t)
    if np.count_nonzero(near) < min_points:
        return None
    return _front_edge(s[near])


def _one_of(values: np.ndarray, wanted: list) -> np.ndarray:
    """np.isin(values, wanted) for a few wanted step indices: a comparison each costs less than
    np.isin's set-up."""
    found = np.zeros(len(values), bool)
    for w in set(wanted):
        found |= values == w
    return found


def _reach(own: np.ndarray, with_walls: np.ndarray, max_gap_m: float = 0.1) -> tuple:
    """(lo, hi) of a step across the climb: its own returns' extent, grown over the returns on
    walls and posts that continue it without a gap (a riser's end meets the wall; a room wall a
    metre beside the flight is no part of it)."""
    lo, hi = geo.sorted_percentiles(np.sort(own), [0.5, 99.5])
    values = np.sort(with_walls)
    # the runs of values without a gap; the step spans those that overlap its own extent, which
    # follow one another in the sorted values: one slice of them
    run_starts = np.flatnonzero(np.diff(values) > max_gap_m) + 1
    first, end = np.searchsorted(values, lo, "left"), np.searchsorted(values, hi, "right")
    if first < end:
        start = np.concatenate([[0], run_starts])[np.searchsorted(run_starts, first, "right")]
        stop = np.append(run_starts, len(values))[np.searchsorted(run_starts, end - 1, "right")]
        slice_lo, slice_hi = geo.sorted_percentiles(values[start:stop], [0.5, 99.5])
        lo, hi = min(lo, slice_lo), max(hi, slice_hi)
    return float(lo), float(hi)


# a robot tilted this much is not standing on a level floor (the cloud's frame is level on one),
# and the level it sees nearest need not be its floor
PITCHED_DEG = 8.0
FACING_DEG = 20.0  # a pitched robot faces up its flight within this


# regular runs a flight needs past a pitched robot's first step for the lattice to place that step's nosing
FIRST_NOSING_ON_LATTICE_MIN_RUNS = 4
NOSING_SHIFT_FACTOR = 1.5  # a nosing measured off by up to this many max_run_deviation_m...


def _one_nosing_off(runs: list, i: int, t: float, max_deviation_m: float) -> bool:
    """Whether run i is off the lattice's run t only because a nosing it shares with a neighbour
    was measured off: that shortens one run and lengthens the other by as much (a far tread's
    dozen returns put its front edge 8 cm off, URG 8096). A flight that ends (a landing, a wall,
    the field of view) changes one run alone."""
    limit = NOSING_SHIFT_FACTOR * max_deviation_m
    return any(0 <= j < len(runs) and abs(runs[i] + runs[j] - 2.0 * t) <= max_deviation_m
               and abs(runs[i] - t) <= limit and abs(runs[j] - t) <= limit for j in (i - 1, i + 1))


def _on_level_ground(R: np.ndarray, cfg) -> bool:
    """Whether the robot is tilted less than any accepted flight (slope_min_deg): it stands on no flight."""
    return bool(R[2, 2] > np.cos(np.radians(cfg.slope_min_deg)))


def _is_pitched(R: np.ndarray) -> bool:
    """Whether up (row 2 of the cloud-to-gravity rotation R) is PITCHED_DEG or more off the cloud's z axis."""
    return bool(R[2, 2] <= np.cos(np.radians(PITCHED_DEG)))


def _faces_up_along(R: np.ndarray, d: np.ndarray) -> bool:
    """Whether the robot is pitched nose up (REP 103: x forward) and faces within FACING_DEG of d:
    up the flight it stands on."""
    heading = R[:2, 0]
    return (_is_pitched(R) and R[2, 0] > 0.0
            and float(heading @ d) >= np.cos(np.radians(FACING_DEG)) * float(np.hypot(*heading)))


def _floor_is_a_tread(g_pts, floor_h, d, lat_steps, a, t) -> bool:
    """Whether the level a pitched robot took for the floor is a tread ahead of it, standing on a
    riser hidden under the sensor: the level shows as one tread strip beside the flight, its front
    edge at nosing 0 (a) ahead of the sensor (at s = 0), or up to half a run behind it: a pitched
    tilting laser sees that tread from above, all but its front part (URG 11047: from 12 cm
    behind nosing 0, a run of 27 cm)."""
    if a <= 0.0 or len(lat_steps) < 10:
        return False
    lat_lo, lat_hi = geo.sorted_percentiles(np.sort(lat_steps), [5, 95])
    lat, s = _floor_band(g_pts, floor_h, d, 0.03)
    level = (lat > lat_lo) & (lat < lat_hi) & (s < a + t)
    if level.sum() < 10:
        return False
    front_edge = _front_edge(s[level])
    return is_strip(s[level], t) and -TREAD_EDGE_AHEAD * t <= front_edge - a <= TREAD_EDGE_BEHIND * t


TREAD_EDGE_AHEAD, TREAD_EDGE_BEHIND = 0.25, 0.5  # how far, in runs, a tread's seen front edge lies from its nosing


WALL_TURN_MIN_DEG, WALL_TURN_MAX_DEG = 0.5, 10.0  # a descending flight's climb turned to its walls' within these
WALL_MAX_THICKNESS_M, WALL_MIN_LENGTH_RMS_M = 0.03, 0.3  # a wall's face: its returns' RMS across and along it


def _nearest_face(rel: np.ndarray, near: np.ndarray) -> np.ndarray:
    """The `near` returns of the face nearest the flight: the first group of them no more than 5 cm
    apart across it (`rel`, > 0 outward)."""
    order = near[np.argsort(rel[near])]
    cuts = np.flatnonzero(np.diff(rel[order]) > 0.05)
    return order[:cuts[0] + 1] if len(cuts) else order


def _side_walls_direction(g_pts, g_nrm, d, lat_lo, lat_hi, s_span, reach_m: float = 0.6) -> Optional[np.ndarray]:
    """The unit xy direction of the side walls beside a flight (each a straight face 30 cm RMS
    along or longer, 3 cm RMS across or thinner), weighted by their returns, turned toward d; None
    without one. The edges are searched 30 cm inward as well: a climb a few degrees off leaves a
    wall that far inside an edge at the flight's far end."""
    lat_dir = np.array([-d[1], d[0]])
    upright = np.flatnonzero(np.abs(g_nrm[:, 2]) < 0.3)
    p, n = geo.take_rows(g_pts, upright), geo.take_rows(g_nrm, upright)
    s, lat = geo.rows_times(p[:, :2], d), geo.rows_times(p[:, :2], lat_dir)
    across = (np.abs(geo.rows_times(n[:, :2], lat_dir)) > 0.9) & (s >= s_span[0] - 0.5) & (s <= s_span[1] + 0.5)
    total, weight = np.zeros(2), 0
    for edge, sign in ((lat_lo, -1.0), (lat_hi, 1.0)):
        rel = (lat - edge) * sign  # > 0 outside the flight
        near = np.flatnonzero(across & (rel > -0.3) & (rel < reach_m))
        if len(near) < 50:
            continue
        face = _nearest_face(rel, near)
        if len(face) < 50:
            continue
        xy = p[face, :2] - geo.column_means(p[face, :2])
        spread, axes = np.linalg.eigh(xy.T @ xy / len(xy))
        if np.sqrt(spread[1]) < WALL_MIN_LENGTH_RMS_M or np.sqrt(spread[0]) > WALL_MAX_THICKNESS_M:
            continue
        major = axes[:, 1] if axes[:, 1] @ d > 0 else -axes[:, 1]
        total, weight = total + len(face) * major, weight + len(face)
    return geo.unit(total) if weight else None


def _to_side_walls(g_pts, g_nrm, d, lat_lo, lat_hi, s_span, z_span, reach_m: float = 0.6) -> tuple:
    """(lat_lo, lat_hi) moved out to the faces of side walls that run along the flight beside it.

    A lidar seen from a landing leaves one short ring arc on each tread, which reaches neither
    side; the walls the flight runs between show whole.
    """
    lat_dir = np.array([-d[1], d[0]])
    z = g_pts[:, 2]
    # the tests on one column first, over the whole cloud; the products along d and across it
    # on the rows that pass them alone (a row's product is the same whatever rows go with it)
    upright_in_band = np.flatnonzero((z >= z_span[0]) & (z <= z_span[1]) & (np.abs(g_nrm[:, 2]) < 0.3))
    p, n = geo.take_rows(g_pts, upright_in_band), geo.take_rows(g_nrm, upright_in_band)
    s = geo.rows_times(p[:, :2], d)
    sel = (np.abs(geo.rows_times(n[:, :2], lat_dir)) > 0.9) & (s >= s_span[0]) & (s <= s_span[1])
    lat, s_sel = geo.rows_times(p[sel, :2], lat_dir), s[sel]
    edges = [lat_lo, lat_hi]
    for side, sign in ((0, -1.0), (1, 1.0)):
        rel = (lat - edges[side]) * sign  # > 0 outside the flight
        near = np.flatnonzero((rel > -0.05) & (rel < reach_m))
        if len(near) < 30:
            continue
        first = _nearest_face(rel, near)
        if len(first) >= 30 and np.ptp(s_sel[first]) >= 0.5 * (s_span[1] - s_span[0]):
            face = float(geo.sorted_median(np.sort(rel[first])))
            if face > 0.0:
                edges[side] += sign * face
    return edges[0], edges[1]


def _measure(fit, d, idx, p, s, h, weight, overhung, g_pts, g_nrm, floor_h, R, config, tol_riser):
    """Steps, per-step rise and run, width and nosings from the fitted polyline's inliers, of the
    profile's points p (the rows idx of g_pts), along d at s and h above the floor, as (score,
    Staircase, member rows, FlightFrame), or _Rejected; the `overhung` points (weightless, under a
    rail) count towards a step being seen."""
    cfg = config.stairs
    lat_dir = np.array([-d[1], d[0]])
    a, t, r = fit.a, fit.t, fit.r
    tj, rj = fit.tread_j, fit.riser_j
    min_pts = cfg.min_step_points

    countable = (weight > 0) | overhung
    tj_seen = np.where(countable, fit.tread_all, NONE)
    rj_seen = np.where(countable, fit.riser_all, NONE)
    on_levels, on_risers = tj_seen[tj_seen != NONE], rj_seen[rj_seen != NONE]
    observed = np.concatenate([on_levels, on_risers])
    observed_at = (tj != NONE) | (rj != NONE)
    if len(observed) == 0:
        return _reject("no step element seen")
    # the returns seen on each level and riser, counted once rather than by a comparison each time asked
    j_min, j_max = int(observed.min()), int(observed.max())
    level_counts, riser_counts = (np.bincount(js - j_min, minlength=j_max - j_min + 1) for js in (on_levels, on_risers))

    def returns_on(counts, j):
        return int(counts[j - j_min]) if j_min <= j <= j_max else 0

    def on_level(j):
        return returns_on(level_counts, j)

    # step j is riser j with the level j above it (the floor is level 0)
    def level_seen(j):
        # seen from above, a far tread can keep a return or two between two well-seen ones after
        # the voxel grid (HDL-32E 8011: level -7 holds 1, between 15 and 17; the simulator counted
        # 5 returns on it): a tread seen poorly, not the flight's end. Not beside the lowest level,
        # the floor below, which shows past the shadow of a last tread that may be out of view
        return (j == 0 or on_level(j) >= max(min_pts // 2, 3)
                or (j <= -2 and j - 1 > j_min and on_level(j) >= 1 and on_level(j - 1) >= min_pts
                    and on_level(j + 1) >= min_pts))

    def seen(j):
        # a riser of its own, or the two levels it joins (seen from above, risers hide)
        return returns_on(riser_counts, j) >= min_pts or (level_seen(j) and level_seen(j - 1)
                                                         and on_level(j) + on_level(j - 1) >= min_pts)

    # the longest run of seen steps; a robot already on the flight sees it begin above the floor
    runs_found = []
    j = j_min
    while j <= j_max:
        if seen(j):
            start = j
            while seen(j + 1):
                j += 1
            runs_found.append((start, j))
        j += 1
    if not runs_found:
        return _reject("no run of seen steps")
    # the longest run wins; among equals, the one beside the floor
    j_lo, j_hi = max(runs_found, key=lambda run: (run[1] - run[0], -min(abs(run[0] - 1), abs(run[1]))))
    hidden_riser = None
    pitched = _is_pitched(R)
    # (ahead of the sensor, at s = 0, below a flight that climbs from there)
    before_flight = pitched and j_hi >= 1 and a + (j_lo - 1) * t > 0.0
    if (j_lo - 1 >= 1 or before_flight) and on_level(j_lo - 1) >= min_pts:
        # a level above the floor stands on a riser, even one hidden under the sensor (a robot
        # pitched on the flight sees the tread before it, not the step below that); so does a
        # level below the floor that a pitched robot sees before the flight's first riser
        j_lo -= 1
        hidden_riser = j_lo
    elif pitched and j_lo == 1 and abs(a + t) <= abs(a + j_hi * t) and _floor_is_a_tread(
            g_pts, floor_h, d, geo.rows_times(geo.take_rows(p, observed_at)[:, :2], lat_dir), a, t):
        j_lo, hidden_riser = 0, 0
    # the robot starts at the end of the flight nearest to it (the sensor is at s = 0)...
    direction = "up" if abs(a + j_lo * t) <= abs(a + j_hi * t) else "down"
    on_flight = pitched and a + j_lo * t < 0.0 < a + j_hi * t
    if on_flight:
        # ...unless it stands on the flight, pitched: a lidar sees the steps behind it as well as
        # those ahead, and the robot goes the way it faces (REP 103: x forward), up the flight when
        # it faces up it (HDL-32E 9112: 3 steps behind, 4 ahead, taken from the top as 8 going down)
        direction = "up" if float(R[:2, 0] @ d) >= 0.0 else "down"
    # risers in the order the robot meets them
    steps = list(range(j_lo, j_hi + 1)) if direction == "up" else list(range(j_hi, j_lo - 1, -1))
    # a robot already on the flight goes on from the first riser ahead of it (the sensor is at
    # s = 0): the steps under and behind it are done
    if direction == "up":
        steps = [j for j in steps if a + j * t > 0.0]
    elif on_flight:
        steps = [j for j in steps if a + j * t < 0.0]
    if len(steps) < cfg.min_steps:
        return _reject("%d steps, fewer than min_steps", len(steps))

    # level heights: measured tread heights where a tread was seen, else the fitted lattice
    interior = tread_interior(s, tj, a, t, tol_riser)

    def level_height(j):
        if j == 0:
            return 0.0, True  # the floor the heights are measured from
        if not pitched and j * r >= -floor_h - LEVEL_ABOVE_SENSOR_MARGIN_M:
            # a level at or above the sensor shows no top: the returns at its height are the riser
            # above it, spread along the beams (URG 4095: 0.836 m for 0.865). A pitched robot's
            # lattice can be an alias, k/(k +- 1) of the rise, that those heights pull back in part
            # (URG 4107: 0.188 m for 0.199, 0.240 from the lattice)
            return j * r, False
        m = (tj == j) & interior
        return (float(geo.sorted_median(np.sort(h[m]))), True) if m.sum() >= 3 else (j * r, False)

    # a flight climbing away with its risers unseen (open risers: slabs on stringers) shows its
    # treads as the lidar's ring arcs, a ring or two to a tread, which need not fall on a tread's
    # front (HDL-32E 12000: the first tread's nearest arc 0.12 m past its nosing, which broke the
    # runs' regularity there). Where risers are seen, a tread's missing front shows a wrong lattice
    risers_unseen = direction == "up" and 2 * sum(returns_on(riser_counts, j) >= min_pts for j in steps) < len(steps)

    def nosing_position(j):
        """Nosing j along d: riser j where it was seen, else the front edge of tread j."""
        if j == hidden_riser:
            return a + j * t, False  # the part of its tread in view need not reach its front edge
        m = rj == j
        if m.sum() >= 3:
            return float(geo.sorted_median(np.sort(s[m]))), True
        m = tj == j
        if m.sum() >= 3:
            # the tread's front edge: its points nearest the lower level
            edge = _front_edge(s[m])
            # (a tread of a few returns is no tread to trust: a ramp's ring arcs climb at regular
            # heights too, HDL-32E 29113's first with 8 returns past its lattice nosing)
            if not (risers_unseen and on_level(j) >= 2 * min_pts and edge - (a + j * t) > LATE_TREAD_EDGE_M):
                return edge, True
        if j == 0 and direction == "down":
            # the floor's own front edge, whose returns the profile leaves out, where the lattice
            # puts it a run or more away (URG 1116: the floor is the first tread below the landing,
            # its edge at -1.02 m, the lattice's nosing at -1.26, hung on the one tread below it);
            # near it the lattice, fitted on every tread's edge, is the finer measure
            floor_edge = _floor_edge(g_pts, g_nrm, floor_h, d, lat_dir, p, observed_at, a, t, min_pts)
            if floor_edge is not None and abs(floor_edge - a) > cfg.max_run_deviation_m:
                return floor_edge, True
        return a + j * t, False

    levels = []  # (height, measured) of the lower level of step 1 ... upper level of step n
    nosings = []  # (s, h, measured)
    step_members = []
    step_extent = []  # the same, with points on walls and posts, which reach the flight's edges
    levels.append(level_height(steps[0] - 1 if direction == "up" else steps[0]))
    for j in steps:
        pos, ok = nosing_position(j)
        if direction == "up":
            levels.append(level_height(j))
            nosings.append((pos, levels[-1][0], ok))
        else:
            nosings.append((pos, levels[-1][0], ok))
            levels.append(level_height(j - 1))
        step_members.append((tj == j) | (rj == j))
        step_extent.append((fit.tread_all == j) | (fit.riser_all == j))
    if direction == "down" and min(steps) >= 1 and floor_h + levels[0][0] >= 0.0:
        # a flight above the floor that goes down from the robot is one seen from above its top:
        # its top lies below the sensor (lattices up a wall or a handrail to above it: URG 21019,
        # HDL-32E 16081)
        return _reject("going down from above the sensor")
    rises = [abs(levels[i + 1][0] - levels[i][0]) for i in range(len(steps))]
    runs = [abs(nosings[i + 1][0] - nosings[i][0]) for i in range(len(steps) - 1)]

    if (pitched and len(runs) >= FIRST_NOSING_ON_LATTICE_MIN_RUNS and nosings[0][2]
            and abs(runs[0] - t) > cfg.max_run_deviation_m and abs(runs[1] - t) <= cfg.max_run_deviation_m):
        # a robot pitched on the flight sees the step under it in part, and its nosing's returns
        # can lie a whole 0.2 m off (HDL-32E 22072: a run of 0.115 m, then nine of 0.30 to 0.33,
        # and the flight of 11 steps ended at its first): behind a long regular flight, the
        # lattice places that nosing, as it does a hidden riser's
        nosings[0] = (a + steps[0] * t, nosings[0][1], False)
        runs[0] = abs(nosings[1][0] - nosings[0][0])
    if direction == "down" and len(runs) >= 2 and all(ok for _, _, ok in nosings):
        # seen from above, the lattice's run hangs on the treads' strips below the floor: one strip
        # when the floor is the first tread, whose run is then its start's (URG 1116: 0.443 m for
        # nosings measured 0.333 and 0.341 apart). Every nosing measured, their run is the flight's
        t = float(geo.sorted_median(np.sort(runs)))
    # a flight ends where its steps stop being regular (a landing, a wall, the field of view)
    n_ok = len(steps)
    for i, rise in enumerate(rises):
        if not (cfg.rise_min_m <= rise <= cfg.rise_max_m) or abs(rise - r) > cfg.max_rise_deviation_m:
            n_ok = i
            break
    for i, run in enumerate(runs):
        if i + 1 >= n_ok:
            break
        if abs(run - t) > cfg.max_run_deviation_m and not _one_nosing_off(runs[:n_ok - 1], i, t,
                                                                          cfg.max_run_deviation_m):
            n_ok = i + 1
            break
    if n_ok < cfg.min_steps:
        return _reject("%d regular steps, fewer than min_steps", n_ok, lattice_off=True)
    steps, rises, runs = steps[:n_ok], rises[:n_ok], runs[:n_ok - 1]
    nosings, step_members, step_extent = nosings[:n_ok], step_members[:n_ok], step_extent[:n_ok]

    # the levels the steps join (the floor excluded) and, with their risers, all the steps' returns
    treads_seen = _one_of(tj, steps + [j - 1 for j in steps if j - 1 != 0])
    on_steps = treads_seen | _one_of(rj, steps)
    level_rms = float(np.sqrt(np.mean((h[treads_seen] - tj[treads_seen] * r) ** 2))) if treads_seen.any() else 0.0
    if direction == "down" and treads_seen.sum() >= 10 and level_rms > MAX_LEVEL_RMS_M:
        # seen from above only treads show; they sit at whole rises, ring arcs on a ramp do not
        return _reject("tread heights off the rise lattice: a ramp")
    band_depth = float(np.std(h[on_steps] - s[on_steps] * (r / t)) / r) if on_steps.any() else 0.0
    cloud_slope = float(np.degrees(np.arctan(geo.fit_line(s[on_steps], h[on_steps])[0]))) if on_steps.sum() > 3 else 0.0
    lattice_slope = float(np.degrees(np.arctan2(r, t)))
    log.debug("band depth %.3f rise, level rms %.4f m, cloud slope %.1f vs lattice %.1f deg", band_depth, level_rms,
              cloud_slope, lattice_slope)
    if on_steps.sum() >= 10 and cloud_slope < cfg.slope_min_deg - 2.0:
        # the returns themselves climb too gently: a ramp's ring arcs fitted as steps
        return _reject("returns climb at %.1f deg, under slope_min_deg", cloud_slope)
    if on_steps.sum() >= 10 and cloud_slope > lattice_slope + MAX_STEEPER_DEG:
        # the steps' returns lie in the band between the nosing line and the inner corners, which
        # climbs at the lattice's slope: returns climbing clearly steeper were fitted at too small a
        # rise (a box, a wall)
        return _reject("returns climb at %.1f deg, steeper than the steps' %.1f deg", cloud_slope, lattice_slope,
                       lattice_off=True)
    if direction == "up" and on_steps.sum() >= 10 and band_depth < MIN_BAND_DEPTH:
        # steps fill the band between the nosing line and the inner corners, one rise deep;
        # a lidar's rings on a ramp make flat arcs that pass for treads but lie on one line
        return _reject("points on one line: a ramp")
    # a ramp fits a fine staircase within the tolerances, but its treads are not level. Seen from
    # above a flight shows treads only, as ring arcs whose spread along the climb says little of
    # their tilt: there the rise lattice check above is the test
    if direction == "up" and not _steps_are_flat(s, h, tj, rj, steps, sensor_height_m=-floor_h, pitched=pitched):
        return _reject("treads not level or risers not upright")
    # the offsets across the climb, once the steps pass the tests that need none (most candidates fail one)
    lat = geo.rows_times(p[:, :2], lat_dir)
    if direction == "up" and _walled_treads(s, lat, h, tj, interior, [j for j in steps if j != 0], r) > MAX_WALLED_TREADS:
        return _reject("returns above and below the treads: vertical sides cut at the levels")
    rise_m = float(np.mean(rises))
    run_m = float(np.mean(runs)) if runs else float(t)
    slope_deg = float(np.degrees(np.arctan2(rise_m, run_m)))
    if not (cfg.rise_min_m <= rise_m <= cfg.rise_max_m and cfg.run_min_m <= run_m <= cfg.run_max_m
            and cfg.slope_min_deg <= slope_deg <= cfg.slope_max_deg):
        return _reject("rise, run or slope out of range")

    # width: each well-seen step's lateral extent, combined below
    extents = []
    # a step far below the landing's edge shows a dozen returns across part of it: a step with a
    # tenth of the best-seen step's returns says nothing of the width
    well_seen = max(min_pts, 5, 0.1 * max(int(m.sum()) for m in step_members))
    for m, m_all in zip(step_members, step_extent):
        if m.sum() >= well_seen:
            extents.append(_reach(lat[m], lat[m_all | m]))
    if not extents:
        return _reject("no step wide enough to measure")
    ext = np.array(extents)
    # a step seen only in part (occluded, or one ring arc across it) is narrower than the flight:
    # the outer quartile of the steps' ends, not their median
    lat_lo, lat_hi = (float(geo.sorted_percentiles(ends, q)[0]) for ends, q in zip(np.sort(ext, axis=0).T, (25, 75)))
    judged_width = lat_hi - lat_lo  # what min_width_m is held against
    if direction == "down":
        # seen from above, a lidar's ring arc on a tread need not reach its ends
        s_span = sorted((nosings[0][0], nosings[-1][0]))
        z_span = (floor_h + min(h for h, _ in levels), floor_h + max(h for h, _ in levels) + 0.5)
        seen_lo, seen_hi = lat_lo, lat_hi
        lat_lo, lat_hi = _to_side_walls(g_pts, g_nrm, d, lat_lo, lat_hi, s_span, z_span)
        if lat_lo < seen_lo and lat_hi > seen_hi:
            # walls on both sides give the width of treads seen as arcs a tenth of it long (HDL-32E
            # 15111: 0.1 m of 1.16). A wall on one side alone does not: lattices whose treads' own
            # extent was too narrow came out 0.76 and 1.10 m too wide from one (10061, 16041)
            judged_width = lat_hi - lat_lo
    if judged_width < cfg.min_width_m:
        return _reject("narrower than min_width_m")
    width = lat_hi - lat_lo

    members = np.zeros(len(idx), bool)
    step_of_point = np.zeros(len(idx), np.int32)
    for i, m in enumerate(step_members):
        inside = m & (lat >= lat_lo - 0.05) & (lat <= lat_hi + 0.05)
        members |= inside
        step_of_point[inside] = i + 1

    def to_cloud(s_val, lat_val, h_val):
        g = s_val * np.append(d, 0.0) + lat_val * np.append(lat_dir, 0.0) + np.array([0.0, 0.0, h_val + floor_h])
        return R.T @ g

    nosing_pts = [(to_cloud(ns, lat_hi, nh), to_cloud(ns, lat_lo, nh)) for ns, nh, _ in nosings]
    # left is the robot's left when facing the flight (the sensor frame's +y for a flight ahead)
    centre_first = 0.5 * (nosing_pts[0][0] + nosing_pts[0][1])
    view_dir = R @ centre_first
    view_left = np.cross([0.0, 0.0, 1.0], [view_dir[0], view_dir[1], 0.0])
    if view_left @ np.append(lat_dir, 0.0) < 0:
        nosing_pts = [(right, left) for left, right in nosing_pts]
        left_is_lat_hi = False
    else:
        left_is_lat_hi = True
    first_left, first_right = nosing_pts[0]

    # envelope plane through the nosings (the thesis's stair plane A, B, C, D)
    ns_arr = np.array([[ns, nh] for ns, nh, _ in nosings])
    if len(ns_arr) >= 2:
        slope_fit = geo.fit_line(ns_arr[:, 0], ns_arr[:, 1])[0]
    else:
        slope_fit = r / t
    normal_g = geo.unit(np.array([-slope_fit * d[0], -slope_fit * d[1], 1.0]))
    anchor_g = np.array([*(ns_arr[0, 0] * d), ns_arr[0, 1] + floor_h])
    normal_c = R.T @ normal_g
    plane = (*normal_c, -float(normal_g @ anchor_g))

    climb_c = R.T @ np.append(d, 0.0)
    # the share of the corridor's returns that the steps explain. Seen from above, the treads show
    # as thin strips beside walls seen whole, and the floor below fills the corridor: there only
    # what lies over the flight counts
    frame = FlightFrame(d=d, lat_dir=lat_dir, lat_lo=lat_lo, lat_hi=lat_hi, floor_h=floor_h,
                        s_first=float(ns_arr[0, 0]), s_last=float(ns_arr[-1, 0]), h_first=float(ns_arr[0, 1]),
                        slope=float(slope_fit), left_is_lat_hi=left_is_lat_hi)
    counted = np.ones(len(idx), bool)
    if direction == "down":
        counted = (weight > 0) & _footprint(p[:, :2], frame, 0.5 * t, 0.0)
    inlier_frac = float((members & counted).sum() / max(counted.sum(), 1))
    regularity = float(np.exp(-np.std(rises) / 0.02) * (np.exp(-np.std(runs) / 0.04) if runs else 0.8))
    measured = np.mean([ok for _, _, ok in nosings])
    confidence = float(np.clip(min(1.0, len(steps) / 4.0) * (0.4 + 0.6 * regularity) * (0.5 + 0.5 * measured)
                               * min(1.0, 0.3 + inlier_frac), 0.0, 1.0))

    log.debug("%d steps, confidence %.2f (regularity %.2f, nosings measured %.2f, inliers %.2f)", len(steps),
              confidence, regularity, measured, inlier_frac)
    if confidence < cfg.min_confidence:
        return _reject("confidence below min_confidence")
    stair = Staircase(
        direction=direction, steps=len(steps), rise_m=rise_m, run_m=run_m, width_m=width, slope_deg=slope_deg,
        height_m=float(sum(rises)), step_rises_m=[float(v) for v in rises], step_runs_m=[float(v) for v in runs],
        first_nosing_left=tuple(first_left), first_nosing_right=tuple(first_right),
        left_edge_distance_m=float(np.linalg.norm(first_left)), right_edge_distance_m=float(np.linalg.norm(first_right)),
        railing_left=False, railing_right=False, railing_height_m=None, plane=tuple(float(c) for c in plane),
        climb_direction=tuple(float(c) for c in climb_c), confidence=confidence,
        nosings=[(tuple(lp), tuple(rp)) for lp, rp in nosing_pts],
        points=(R.T @ geo.take_rows(g_pts, idx[members]).T).T, step_index=step_of_point[members],
    )
    score = float(confidence * (len(steps) * 1000 + members.sum()))
    return score, stair, idx[members], frame
