"""The flight profile's pieces (stair_detector.flight) on synthetic profiles of known lattice."""
from __future__ import annotations

import numpy as np
import pytest

from stair_detector.flight import _lattice_from_risers, _Profile, _riser_phase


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


# a pitched robot's view up its flight: risers 5 to 10 whole, none of the treads nor the floor
@pytest.mark.parametrize("a,t,r", [(-0.92, 0.275, 0.17), (0.4, 0.32, 0.19), (-1.3, 0.25, 0.15)])
def test_lattice_from_risers_tops_gives_the_rise_and_nosing_zero(a, t, r):
    rng = np.random.default_rng(11)
    s = np.concatenate([np.full(60, a + j * t) for j in range(5, 11)]) + rng.normal(0, 0.005, 360)
    h = np.concatenate([rng.uniform((j - 1) * r, j * r, 60) for j in range(5, 11)])
    found = _lattice_from_risers(_Profile(s, h, np.ones(len(s))), t, 0.02, 10)
    assert found is not None
    assert found[1] == pytest.approx(r, abs=0.005)
    assert found[0] == pytest.approx(a, abs=0.015)


def test_lattice_from_one_riser_is_none():
    rng = np.random.default_rng(3)
    s, h = np.full(60, 1.0) + rng.normal(0, 0.005, 60), rng.uniform(0.0, 0.17, 60)
    assert _lattice_from_risers(_Profile(s, h, np.ones(60)), 0.3, 0.02, 10) is None
