"""Railings: thin structures running along a measured flight at rail height above its nosings.

The search box is placed from the flight's own edges (the thesis hard-coded it on the right side,
and its own comment asked for this). A side wall is told apart from a rail by its height spread: a
wall fills the whole band above the nosing line, a rail sits in a few centimetres of it.
"""
from __future__ import annotations

import numpy as np

from . import geometry as geo
from .config import RailingConfig
from .result import Railing, Staircase


def find_railings(stair: Staircase, g_pts: np.ndarray, R: np.ndarray, cfg: RailingConfig) -> None:
    """Fill stair.railings / railing_left / railing_right / railing_height_m in place."""
    frame = getattr(stair, "_frame", None)
    if frame is None:
        return
    d, lat_dir = frame["d"], frame["lat_dir"]
    s = g_pts[:, :2] @ d
    lat = g_pts[:, :2] @ lat_dir
    # height above the nosing line h(s) = h_first + slope * (s - s_first)
    s_lo, s_hi = sorted((frame["s_first"], frame["s_last"]))
    nosing_h = frame["h_first"] + frame["slope"] * (s - frame["s_first"]) + frame["floor_h"]
    above = g_pts[:, 2] - nosing_h
    length = max(s_hi - s_lo, 0.3)
    in_span = (s >= s_lo - 0.2) & (s <= s_hi + 0.2)
    in_height = (above >= cfg.height_min_m - 0.1) & (above <= cfg.height_max_m + 0.1)
    found = []
    for side_name_hi, edge, outward in (("hi", frame["lat_hi"], 1.0), ("lo", frame["lat_lo"], -1.0)):
        rel = (lat - edge) * outward  # > 0 outside the flight
        box = in_span & in_height & (rel >= -cfg.side_inset_m) & (rel <= cfg.side_margin_m)
        idx = np.nonzero(box)[0]
        if len(idx) < cfg.cluster_min_points:
            continue
        idx = _drop_wall(idx, rel, above)
        if len(idx) < cfg.cluster_min_points:
            continue
        best = None
        for cluster in _clusters(g_pts[idx], cfg):
            members = idx[cluster]
            along = s[members]
            if along.max() - along.min() < cfg.min_length_fraction * length:
                continue
            spread = np.percentile(above[members], 90) - np.percentile(above[members], 10)
            if spread > 0.25:
                continue  # a wall or a panel, not a rail
            if best is None or len(members) > len(best):
                best = members
        if best is None:
            continue
        height = float(np.percentile(above[best], 90))
        if not (cfg.height_min_m <= height <= cfg.height_max_m):
            continue
        order = np.argsort(s[best])
        start_g, end_g = g_pts[best[order[0]]], g_pts[best[order[-1]]]
        is_left = (side_name_hi == "hi") == frame["left_is_lat_hi"]
        found.append(Railing(side="left" if is_left else "right", height_m=height, start=tuple(R.T @ start_g),
                             end=tuple(R.T @ end_g), points=(R.T @ g_pts[best].T).T))
    stair.railings = found
    stair.railing_left = any(r.side == "left" for r in found)
    stair.railing_right = any(r.side == "right" for r in found)
    stair.railing_height_m = float(np.mean([r.height_m for r in found])) if found else None


def _drop_wall(idx: np.ndarray, rel: np.ndarray, above: np.ndarray) -> np.ndarray:
    """Remove a wall plane (a sharp peak in the lateral coordinate spanning the height band)."""
    r = rel[idx]
    bins = np.arange(r.min(), r.max() + 0.02, 0.02)
    if len(bins) < 2:
        return idx
    hist, edges = np.histogram(r, bins=bins)
    peak = int(np.argmax(hist))
    in_peak = (r >= edges[peak] - 0.02) & (r <= edges[peak + 1] + 0.02)
    spread = np.ptp(above[idx[in_peak]]) if in_peak.any() else 0.0
    if in_peak.sum() > 0.5 * len(idx) and spread > 0.4:
        return idx[~in_peak]
    return idx


def _clusters(points: np.ndarray, cfg: RailingConfig) -> list:
    pcd = geo.to_o3d(points)
    labels = np.asarray(pcd.cluster_dbscan(eps=cfg.cluster_tolerance_m, min_points=3, print_progress=False))
    out = []
    for lab in np.unique(labels):
        if lab < 0:
            continue
        m = np.nonzero(labels == lab)[0]
        if cfg.cluster_min_points <= len(m) <= cfg.cluster_max_points:
            out.append(m)
    return out
