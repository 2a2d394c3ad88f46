"""The detection entry point: `detect(points, config, gravity) -> DetectionResult`."""
from __future__ import annotations

import time
from typing import Optional

import numpy as np

from .config import Config
from .errors import StairDetectorError
from .result import DetectionResult


class DetectionError(StairDetectorError):
    """The cloud cannot be analysed (empty, near-empty, wrong shape)."""


def prepare_points(points, config: Config) -> np.ndarray:
    """(N, 3) finite float64 points, or DetectionError saying what is wrong."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise DetectionError(f"expected an (N, 3) array of points, got shape {arr.shape}")
    finite = np.isfinite(arr)
    if not finite.all():  # the row test and the copy only when there is something to drop
        arr = arr[finite.all(axis=1)]
    if len(arr) < config.min_points:
        raise DetectionError(f"cloud has {len(arr)} finite points, fewer than min_points ({config.min_points})")
    return arr


def detect(points, config: Optional[Config] = None, gravity=None) -> DetectionResult:
    """Find and measure the staircases in one cloud.

    points: (N, 3) in any frame; non-finite rows are ignored.
    gravity: optional vector pointing down in the cloud's frame (e.g. from tf or an IMU); without
    it, up is estimated from the cloud.
    """
    config = config or Config()
    start = time.perf_counter()
    pts = prepare_points(points, config)
    if gravity is not None:
        g = np.asarray(gravity, dtype=float)
        if g.shape != (3,) or not np.all(np.isfinite(g)) or np.linalg.norm(g) < 1e-9:
            raise DetectionError(f"gravity must be a non-zero finite 3-vector, got {gravity!r}")
        gravity = g / np.linalg.norm(g)
    if config.method == "thesis":
        from .thesis import detect_thesis
        result = detect_thesis(pts, config)
    else:
        from .pipeline import detect_default
        result = detect_default(pts, config, gravity)
    result.points_in = len(pts)
    result.runtime_ms = (time.perf_counter() - start) * 1000.0
    return result
