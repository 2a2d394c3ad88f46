"""The default detector (work in progress by the lead)."""
from __future__ import annotations

import numpy as np

from .result import DetectionResult


def detect_default(points: np.ndarray, config, gravity=None) -> DetectionResult:
    up = (0.0, 0.0, 1.0) if gravity is None else tuple(-np.asarray(gravity))
    return DetectionResult(points_in=len(points), runtime_ms=0.0, floor=None, staircases=[], up=up)
