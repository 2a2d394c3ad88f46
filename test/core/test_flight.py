"""The flight profile's pieces (stair_detector.flight) on synthetic profiles of known lattice."""
from __future__ import annotations

import numpy as np
import pytest

from stair_detector.flight import _riser_phase


def _profile(a: float, t: float, r: float, steps: int, rng: np.random.Generator, noise_m: float = 0.005):
    """(s, h) returns on `steps` risers and treads of the lattice: nosing j at (a + j t, j r)."""
    s, h = [], []
    for j in range(1, steps + 1):
        n = 40
        s.append(np.full(n, a + j * t))
        h.append(rng.uniform((j - 1) * r, j * r, n))  # riser j
        s.append(rng.uniform(a + j * t, a + (j + 1) * t, n))
        h.append(np.full(n, j * r))  # tread j
    s, h = np.concatenate(s), np.concatenate(h)
    return s + rng.normal(0, noise_m, len(s)), h + rng.normal(0, noise_m, len(h))


@pytest.mark.parametrize("a,t,r", [(1.0, 0.30, 0.17), (2.3, 0.35, 0.19), (-0.4, 0.25, 0.15)])
def test_riser_phase_finds_nosing_zero_of_the_lattice(a, t, r):
    s, h = _profile(a, t, r, 4, np.random.default_rng(7))
    assert _riser_phase(s, h, np.ones(len(s)), t, r) == pytest.approx(a, abs=0.015)


def test_riser_phase_of_nothing_is_none():
    empty = np.zeros(0)
    assert _riser_phase(empty, empty, empty, 0.3, 0.17) is None
    assert _riser_phase(np.ones(3), np.ones(3), np.ones(3), 0.0, 0.17) is None
