"""Railings: structures running along a measured flight at rail height above its nosings.

The search band is placed from the flight's own edges (the thesis hard-coded a box on the right
side, and its own comment asked for this). A sparse lidar sees a handrail as a few returns on the
rail and many on its posts, so both count; a side wall is told apart by what it has above rail
height.
"""
from __future__ import annotations

import logging

import numpy as np

from .config import RailingConfig
from .flight import FlightFrame
from .result import Railing, Staircase


def _covers(values: np.ndarray, lo: float, hi: float, bin_m: float = 0.1) -> float:
    """Fraction of the bins of [lo, hi] holding at least one value."""
    n = max(int(np.ceil((hi - lo) / bin_m)), 1)
    idx = np.floor((values - lo) / bin_m).astype(np.int64)
    idx = idx[(idx >= 0) & (idx < n)]
    return len(np.unique(idx)) / n


log = logging.getLogger("stair_detector.detect")


def find_railings(stair: Staircase, frame: FlightFrame, g_pts: np.ndarray, R: np.ndarray,
                  cfg: RailingConfig) -> None:
    """Fill stair.railings / railing_left / railing_right / railing_height_m in place."""
    d, lat_dir = frame.d, frame.lat_dir
    s = g_pts[:, :2] @ d
    lat = g_pts[:, :2] @ lat_dir
    s_lo, s_hi = sorted((frame.s_first, frame.s_last))
    # height above the nosing line h(s) = h_first + slope * (s - s_first)
    above = g_pts[:, 2] - (frame.h_first + frame.slope * (s - frame.s_first) + frame.floor_h)
    length = max(s_hi - s_lo, 0.3)
    in_span = (s >= s_lo - 0.3) & (s <= s_hi + 0.3)
    found = []
    for side_is_hi, edge, outward in ((True, frame.lat_hi, 1.0), (False, frame.lat_lo, -1.0)):
        rel = (lat - edge) * outward  # > 0 outside the flight
        band = in_span & (rel >= -cfg.side_inset_m) & (rel <= cfg.side_margin_m)
        structure = band & (above >= 0.05) & (above <= cfg.height_max_m + 0.15)
        count = int(structure.sum())
        if count < cfg.min_points:
            log.debug("railing %s: %d returns in the band", outward, count)
            continue
        low = structure & (above < cfg.height_min_m - 0.15)
        if _covers(s[low], s_lo, s_hi) > 0.6 or (band & (above > cfg.height_max_m + 0.3)).sum() > \
                cfg.max_wall_fraction * count:
            # a wall: returns all along the flight below rail height. A rail mounted on it stands
            # a few centimetres off its face.
            wall_rel = float(np.median(rel[low])) if low.any() else float(np.median(rel[structure]))
            structure &= rel < wall_rel - 0.035
            if structure.sum() < 3:
                log.debug("railing %s: a wall and nothing off it", outward)
                continue
        along = s[structure]
        lo, hi = np.percentile(along, [5, 95])
        if hi - lo < cfg.min_length_fraction * length:
            log.debug("railing %s: runs %.2f m of a %.2f m flight", outward, hi - lo, length)
            continue
        top = structure & (above >= cfg.height_min_m - 0.05)
        if top.sum() < 3:
            continue
        height = float(np.median(above[top]))
        if not (cfg.height_min_m <= height <= cfg.height_max_m):
            log.debug("railing %s: top at %.2f m above the nosings", outward, height)
            continue
        rail = np.nonzero(top)[0]
        order = np.argsort(s[rail])
        start_g, end_g = g_pts[rail[order[0]]], g_pts[rail[order[-1]]]
        is_left = side_is_hi == frame.left_is_lat_hi
        found.append(Railing(side="left" if is_left else "right", height_m=height, start=tuple(R.T @ start_g),
                             end=tuple(R.T @ end_g), points=(R.T @ g_pts[structure].T).T))
    stair.railings = found
    stair.railing_left = any(r.side == "left" for r in found)
    stair.railing_right = any(r.side == "right" for r in found)
    stair.railing_height_m = float(np.mean([r.height_m for r in found])) if found else None
