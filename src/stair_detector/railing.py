"""Railings: structures running along a measured flight at rail height above its nosings.

The search band is placed from the flight's own edges (the thesis hard-coded a box on the right
side, and its own comment asked for this). A railing shows as a rail, returns at one height above
the nosing line along the flight, or as posts, thin columns standing on the treads (a low tilting
laser often sees the posts and never the rail). A side wall is told apart by returns all along the
flight below rail height or by returns above it; a rail mounted on a wall is what stands off its face.
"""
from __future__ import annotations

import logging

import numpy as np

from . import geometry as geo
from .config import RailingConfig
from .flight import FlightFrame
from .result import Railing, Staircase

log = logging.getLogger("stair_detector.detect")

BIN_M = 0.05  # along the flight
# stringers and side boards of the flight itself reach a few centimetres above the nosing line
LOW_M = 0.15
# headroom over a flight is 2 m and more: returns higher than this above the nosings are a ceiling
WALL_TOP_M = 1.9
RAIL_HALF_M = 0.06  # a rail's returns lie within this of its height (slope error over the flight included)
WALL_OFFSET_M = 0.035  # a wall rail stands at least this far off the wall's face
# and at most this far: a bracket's clearance (4-6 cm) and the rail's own section, with range noise
WALL_REACH_M = 0.15
# a rail is seen along at least this much (one ring's piece of a rail a few metres off); a row of
# post tops is not
RAIL_RUN_M = 0.2
RAIL_PIECE_M = 0.1  # a lidar ring crosses a sloping rail in a piece at least this long; a post top is narrower
# below rail height, returns unbroken along this much (a bin's gap bridged: a tilting laser's scan
# line spaces its returns on a wall far off) are a wall; the last tread's post and the landing's,
# 0.25 m apart and each smeared along the beam by range noise, join into half a metre
WALL_RUN_M = 0.7
POST_BINS = 4  # a post seen at an angle, with range noise, spans at most this many bins along the flight
# a wall seen at grazing incidence shows as slivers, one per azimuth column, of a few returns each;
# a spinning lidar's rings, 10 cm apart a few metres off, leave four on a post below rail height
POST_MIN_RETURNS = 4
# a wall rail stands out this many times over the wall's own scatter in front of its face
SCATTER_RATIO = 3.0
# one post is a railing's when this many returns show it rising this much of the band under the
# rail (LOW_M to height_min_m - 0.05, 0.4 m by default)
NEWEL_MIN_RETURNS, NEWEL_MIN_RISE_M = 30, 0.3


def _bins(s: np.ndarray) -> np.ndarray:
    return np.unique(np.floor(s / BIN_M).astype(np.int64))


def _extent(s: np.ndarray) -> float:
    """Length along the flight of the occupied bins (5th to 95th percentile of the bins, so that a
    densely seen stretch near the sensor weighs no more than a sparse one far away)."""
    if len(s) == 0:
        return 0.0
    b = _bins(s)
    lo, hi = geo.sorted_percentiles(b, [5, 95])  # (np.unique's bins: ascending)
    return float(hi - lo + 1) * BIN_M


def _runs(s: np.ndarray, gap: int = 0) -> list:
    """(first, last) bins of the runs of occupied bins, bridging up to `gap` empty bins."""
    b = _bins(s)
    if len(b) == 0:
        return []
    cuts = np.nonzero(np.diff(b) > gap + 1)[0]
    starts = np.concatenate([[0], cuts + 1])
    ends = np.concatenate([cuts, [len(b) - 1]])
    return [(int(b[i]), int(b[j])) for i, j in zip(starts, ends)]


def _run_lengths(s: np.ndarray, gap: int = 0) -> list:
    """Lengths along the flight (m) of the runs of occupied bins, bridging up to `gap` empty bins."""
    return [(b - a + 1) * BIN_M for a, b in _runs(s, gap)]


def _rail_seen(s: np.ndarray) -> float:
    """Length along the flight over which the rail is seen: its longest unbroken run, or its pieces
    together. Each ring of a spinning lidar crosses a sloping rail once, in a short piece, so a
    rail several metres off is seen as a dashed line; a post's top, narrower than a piece, adds nothing."""
    lengths = _run_lengths(s, gap=1)
    pieces = sum(x for x in lengths if x >= RAIL_PIECE_M - 1e-9)
    return max(max(lengths, default=0.0), pieces)


def _rail_line(s: np.ndarray, above: np.ndarray, s_behind: np.ndarray, above_behind: np.ndarray) -> np.ndarray:
    """Mask of the returns at the rail height seen along the most of the flight.

    Counted in distinct bins along the flight, not in returns, so that a dense patch near the
    sensor does not outvote a rail seen all along; less the bins of the returns behind a wall's
    face at that height, so that the wall's range noise in front of it does not pass for a rail.
    """
    best, best_n = np.zeros(len(s), bool), 0
    for c in np.arange(above.min(), above.max() + 0.01, 0.02) if len(above) else []:
        m = np.abs(above - c) <= RAIL_HALF_M
        n = len(_bins(s[m])) - len(_bins(s_behind[np.abs(above_behind - c) <= RAIL_HALF_M]))
        if n > best_n:
            best, best_n = m, n
    return best


def _scatter(front: np.ndarray, face: np.ndarray, height: float) -> float:
    """Returns to expect within RAIL_HALF_M of `height` in front of a wall with no rail, from the
    heights of the returns in front of its face (`front`) and on it (`face`).

    Range noise throws about the same share of a wall's returns off its face at every height, so
    the share seen at the other heights, times the wall's returns at this one: a wall seen from
    close by thins out with height, and an even spread would miss a rail above its dense part."""
    at_front = np.abs(front - height) <= RAIL_HALF_M
    at_face = np.abs(face - height) <= RAIL_HALF_M
    return float(np.count_nonzero(~at_front)) * np.count_nonzero(at_face) / max(np.count_nonzero(~at_face), 1)


def _posts(s: np.ndarray, above: np.ndarray, cfg: RailingConfig) -> list:
    """(returns, rise) of each thin column standing clear of the others and rising post_min_height_m."""
    posts = []
    for first, last in _runs(s):
        if last - first + 1 > POST_BINS:
            continue
        m = (s >= first * BIN_M) & (s < (last + 1) * BIN_M)
        returns = int(m.sum())
        if returns >= POST_MIN_RETURNS and (rise := float(above[m].max() - above[m].min())) >= cfg.post_min_height_m:
            posts.append((returns, rise))
    return posts


def _posts_make_a_railing(posts: list) -> bool:
    """Two posts, or one seen well from top to bottom of the band under the rail: a low tilting
    laser sees the railing's first post from close by and the next ones, a metre on, barely
    (URG 5045: 138 returns over 0.39 m, then 11 returns over 0.08 m; HDL 3010: 37 returns)."""
    return len(posts) >= 2 or any(n >= NEWEL_MIN_RETURNS and rise >= NEWEL_MIN_RISE_M for n, rise in posts)


def find_railings(stair: Staircase, frame: FlightFrame, g_pts: np.ndarray, R: np.ndarray,
                  cfg: RailingConfig) -> None:
    """Fill stair.railings / railing_left / railing_right / railing_height_m in place."""
    d, lat_dir = frame.d, frame.lat_dir
    s = geo.rows_times(g_pts[:, :2], d)
    s_lo, s_hi = sorted((frame.s_first, frame.s_last))
    length = max(s_hi - s_lo, 0.3)
    # below its lowest measured nosing the flight goes on down to one rise above its floor: a
    # sensor standing on the flight sees its railing beside and behind itself
    h_lo = frame.h_first + frame.slope * (s_lo - frame.s_first)
    back = max(h_lo - stair.rise_m, 0.0) / frame.slope if frame.slope > 0 else 0.0
    # every band below lies along the flight's span: the returns beside it alone are searched (a
    # row's product is the same whatever rows go with it)
    in_span = np.flatnonzero((s >= s_lo - 0.3 - back) & (s <= s_hi + 0.3))
    p, s = geo.take_rows(g_pts, in_span), s[in_span]
    lat = geo.rows_times(p[:, :2], lat_dir)
    # height above the nosing line h(s) = h_first + slope * (s - s_first)
    above = p[:, 2] - (frame.h_first + frame.slope * (s - frame.s_first) + frame.floor_h)
    need = min(cfg.min_length_fraction * length, cfg.min_length_m)
    at_rail_heights = (above >= LOW_M) & (above <= cfg.height_max_m + 0.15)
    found = []
    for side_is_hi, edge, outward in ((True, frame.lat_hi, 1.0), (False, frame.lat_lo, -1.0)):
        rel = (lat - edge) * outward  # > 0 outside the flight
        band = (rel >= -cfg.side_inset_m) & (rel <= cfg.side_margin_m)
        structure = band & at_rail_heights
        count = int(structure.sum())
        if count < cfg.min_points:
            log.debug("railing %s: %d returns in the band", outward, count)
            continue
        low = structure & (above < cfg.height_min_m - 0.1)
        # a wall runs on below rail height wherever the band is seen at all; posts leave gaps
        wall_run = max(_run_lengths(s[low], gap=1), default=0.0)
        high = band & (above > cfg.height_max_m + 0.3) & (above < WALL_TOP_M)
        is_wall = wall_run >= WALL_RUN_M or high.sum() > cfg.max_wall_fraction * count
        if is_wall:
            wall_rel = float(geo.sorted_median(np.sort(rel[low] if low.any() else rel[structure])))
            # measured from the wall's face, not from the flight's edge: a wall stands a few
            # centimetres either side of the edge measured on the treads, and its rail as far again
            # inside it
            cand = at_rail_heights & (rel < wall_rel - WALL_OFFSET_M) & (rel >= wall_rel - WALL_REACH_M)
            face = structure & (rel >= wall_rel - WALL_OFFSET_M)
            behind = structure & (rel > wall_rel + WALL_OFFSET_M)
        else:
            cand = structure
            behind = np.zeros(len(s), bool)
        top = cand & (above >= cfg.height_min_m - 0.05)
        behind &= above >= cfg.height_min_m - 0.05
        rail_pts = np.zeros(len(s), bool)
        rail_pts[np.nonzero(top)[0][_rail_line(s[top], above[top], s[behind], above[behind])]] = True
        height = float(geo.sorted_median(np.sort(above[rail_pts]))) if rail_pts.any() else None
        seen_m = _rail_seen(s[rail_pts])
        if seen_m < RAIL_RUN_M or not cfg.height_min_m <= height <= cfg.height_max_m:
            height = None
        elif is_wall and rail_pts.sum() < 3 * (behind & (np.abs(above - height) <= RAIL_HALF_M)).sum():
            # range noise scatters a wall's returns to both sides of its face; a rail stands
            # on one side only
            height = None
        elif is_wall and rail_pts.sum() < SCATTER_RATIO * (scatter := _scatter(above[cand], above[face], height)):
            log.debug("railing %s: %d returns at %.2f m, %.1f of a wall's scatter expected", outward,
                      rail_pts.sum(), height, scatter)
            height = None
        if height is None:
            low_cand = cand & (above < cfg.height_min_m - 0.05)
            posts = [] if is_wall else _posts(s[low_cand], above[low_cand], cfg)
            if not _posts_make_a_railing(posts):
                log.debug("railing %s: no rail (seen along %.2f m) and posts %s (wall %s)", outward, seen_m, posts,
                          is_wall)
                continue
        if _extent(s[cand]) < need:
            log.debug("railing %s: runs %.2f m of a %.2f m flight", outward, _extent(s[cand]), length)
            continue
        pts = np.nonzero(rail_pts if height is not None else cand)[0]
        order = np.argsort(s[pts])
        start_g, end_g = p[pts[order[0]]], p[pts[order[-1]]]
        is_left = side_is_hi == frame.left_is_lat_hi
        found.append(Railing(side="left" if is_left else "right", height_m=height, start=tuple(R.T @ start_g),
                             end=tuple(R.T @ end_g), points=(R.T @ p[cand].T).T))
    stair.railings = found
    stair.railing_left = any(r.side == "left" for r in found)
    stair.railing_right = any(r.side == "right" for r in found)
    heights = [r.height_m for r in found if r.height_m is not None]
    stair.railing_height_m = float(np.mean(heights)) if heights else None
