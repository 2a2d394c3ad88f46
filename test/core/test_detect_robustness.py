"""Odd clouds: detect() answers with a result or a DetectionError, never with another exception."""
from __future__ import annotations

import numpy as np
import pytest

from stair_detector.config import Config, config_from_dict
from stair_detector.detect import DetectionError, detect

RNG = np.random.default_rng(7)


def _plane(n, z=-0.7, size=4.0):
    return np.column_stack([RNG.uniform(-size, size, n), RNG.uniform(-size, size, n), np.full(n, z)])


ODD_CLOUDS = {
    "one point repeated": np.tile([[1.0, 2.0, -0.5]], (500, 1)),
    "a line": np.column_stack([np.linspace(1, 5, 800), np.zeros(800), np.full(800, -0.7)]),
    "a floor only": _plane(5000),
    "a floor a few cm below": _plane(3000, z=-0.16),
    "a tiny floor patch": _plane(300, size=0.2),
    "uniform noise": RNG.uniform(-5, 5, (20000, 3)),
    "points far away": RNG.uniform(1e5, 1e5 + 10, (3000, 3)),
    "all inside min_range": RNG.uniform(-0.2, 0.2, (3000, 3)),
    "a wall only": np.column_stack([np.full(4000, 3.0), RNG.uniform(-3, 3, 4000), RNG.uniform(-1, 2, 4000)]),
    "a ceiling only": _plane(4000, z=1.5),
    "two floors": np.concatenate([_plane(3000), _plane(3000, z=-1.9)]),
    "a box": np.concatenate([_plane(3000), np.column_stack([RNG.uniform(2, 2.5, 800), RNG.uniform(-0.3, 0.3, 800),
                                                           np.full(800, -0.5)])]),
    "float32 input with NaNs": np.where(RNG.random((4000, 3)) < 0.2, np.nan, _plane(4000)).astype(np.float32),
}


@pytest.mark.parametrize("name", sorted(ODD_CLOUDS))
@pytest.mark.parametrize("method", ["default", "thesis"])
def test_odd_clouds_never_raise_anything_else(name, method):
    cfg = config_from_dict({"method": method})
    try:
        result = detect(ODD_CLOUDS[name], cfg)
    except DetectionError:
        return
    assert result.points_in > 0
    result.to_dict()  # serialisable


@pytest.mark.parametrize("name", ["a floor only", "uniform noise", "a wall only", "two floors"])
def test_odd_clouds_hold_no_staircase(name):
    assert detect(ODD_CLOUDS[name], Config()).staircases == []
