"""The benchmark's matcher (bench/accuracy.py): which reported staircase is the flight."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import accuracy  # noqa: E402

# a flight 2 m wide whose first nosing runs along y at x = 1, the second 0.3 m further
TRUTH = {"kind": "descending", "sensor": "hdl32e", "seed": 0, "is_staircase": True, "steps_visible": 4,
         "width_m": 2.0, "rise_m": 0.17, "run_m": 0.3, "slope_deg": 29.5, "visible_height_m": 0.68,
         "direction": "down", "railing_left": False, "railing_right": False,
         "first_nosing_left": (1.0, 1.0, -0.8), "first_nosing_right": (1.0, -1.0, -0.8),
         "nosings": [((1.0, 1.0, -0.8), (1.0, -1.0, -0.8)), ((1.3, 1.0, -0.97), (1.3, -1.0, -0.97))]}


def _result(left_y: float, right_y: float, x: float = 1.0) -> dict:
    stair = {"direction": "down", "steps": 4, "rise_m": 0.17, "run_m": 0.3, "width_m": left_y - right_y,
             "slope_deg": 29.5, "height_m": 0.68, "first_nosing_left": (x, left_y, -0.8),
             "first_nosing_right": (x, right_y, -0.8), "railing_left": False, "railing_right": False}
    return {"staircases": [stair]}


def test_flight_seen_across_part_of_its_width_is_found_where_its_seen_part_lies():
    # the seen part's midpoint is 0.6 m from the nosing's midpoint but on the nosing
    row = accuracy.evaluate(_result(1.0, 0.2), TRUTH)
    assert (row["tp"], row["fp"], row["fn"]) == (1, 0, 0)
    assert row["errors"]["width_m"] == pytest.approx(1.2)


@pytest.mark.parametrize("left_y,right_y,x", [(2.4, 1.8, 1.0), (0.3, -0.3, 2.1)])
def test_staircase_beyond_the_nosings_ends_or_past_the_flight_is_a_false_positive(left_y, right_y, x):
    row = accuracy.evaluate(_result(left_y, right_y, x), TRUTH)
    assert (row["tp"], row["fp"], row["fn"]) == (0, 1, 1)
