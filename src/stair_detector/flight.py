"""Fitting a staircase to the side profile of a flight, in the gravity-aligned frame.

Sparse spinning lidars (an HDL-32E sees one ring per tread at 3 m) leave too few points per tread
for local normals or per-step plane fits. What every sensor does give is the flight's side profile:
projected on its climbing direction, every return lies on one polyline of treads and risers. We fit
that polyline as a whole, nosing j at (a + j*t, j*r) relative to the floor (or landing) level, by
alternating point-to-element assignment and least squares, then read each step off its own points.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .config import StairsConfig
from .geometry import fit_line, rows_times, run_percentiles, smooth3, sorted_median, sorted_percentiles


@dataclass(eq=False)
class ProfileFit:
    """A lattice fitted to a profile's points. Its assignment of every point is made when first
    asked for: most lattices tried lose on the score, which the weighted points give alone."""
    a: float  # position of the virtual nosing 0 (floor level) along the direction
    t: float  # run
    r: float  # rise
    score: float
    tread_w: np.ndarray  # tread level index of each weighted point, in order, or NONE
    points: "_Profile"  # what was fitted, and how
    tol_tread: float
    tol_riser: float
    risers_in_view: bool

    @functools.cached_property
    def _assigned(self) -> tuple:
        inlier, tread_all, riser_all = assign(self.points.s, self.points.h, self.a, self.t, self.r, self.tol_tread,
                                              self.tol_riser, self.risers_in_view)
        # weightless points (walls) may lie on the polyline, but they are no evidence of a step
        weighted = self.points.weighted
        return inlier, np.where(weighted, tread_all, NONE), np.where(weighted, riser_all, NONE), tread_all, riser_all

    @property
    def inlier(self) -> np.ndarray:  # bool per corridor point
        return self._assigned[0]

    @property
    def tread_j(self) -> np.ndarray:  # int per corridor point: tread level index, or NONE
        return self._assigned[1]

    @property
    def riser_j(self) -> np.ndarray:  # int per corridor point: riser index, or NONE
        return self._assigned[2]

    @property
    def tread_all(self) -> np.ndarray:  # tread_j and riser_j with the weightless points too (for extents)
        return self._assigned[3]

    @property
    def riser_all(self) -> np.ndarray:
        return self._assigned[4]


@dataclass
class FlightFrame:
    """A measured flight in the gravity frame, for the searches that follow it (railing, overlap)."""
    d: np.ndarray  # unit climb direction, xy
    lat_dir: np.ndarray  # unit lateral direction, xy (up x d)
    lat_lo: float  # lateral edges
    lat_hi: float
    floor_h: float  # height of the floor the profile is measured from
    s_first: float  # first and last nosing along d
    s_last: float
    h_first: float  # first nosing's height above the floor
    slope: float  # rise per metre along d of the nosing line
    left_is_lat_hi: bool  # whether the robot's left edge is lat_hi


NONE = np.iinfo(np.int32).max


def slope_band_init(points: "_Profile", cfg: StairsConfig) -> Optional[tuple]:
    """(tan_alpha, c0, thickness) of the band of slope alpha holding the profile.

    All points of a staircase lie between the nosing line and the parallel line through the inner
    corners, one rise below: a band that is thinnest at the true slope.
    """
    if points.weight.sum() <= 0:
        return None
    window = cfg.rise_max_m + 0.02
    extremes = _offset_extremes(points.s, points.h)
    coarse = np.arange(cfg.slope_min_deg, cfg.slope_max_deg + 0.01, 1.0)
    best = _best_band(points, np.tan(np.radians(coarse)), window, extremes)
    if best is None:
        return None
    centre = np.degrees(np.arctan(best[1]))
    fine = np.arange(centre - 0.75, centre + 0.76, 0.25)
    best = _best_band(points, np.tan(np.radians(fine)), window, extremes) or best
    _, tan_a, c0, thickness = best
    return tan_a, c0, thickness


def _offset_extremes(s: np.ndarray, h: np.ndarray) -> tuple:
    """(indices of the points that can hold the least h - s tan(a), of those that can hold the
    greatest) for any slope of tan(a) >= 0, a few in a hundred.

    Each offset, fl(h - fl(s tan(a))), grows with h and shrinks with s, rounded or not: a point
    with another at as high an s and as low an h (for the least) never holds it alone. From the
    greatest s down, the least is held by points lower than all before them; from the least s up,
    the greatest by points higher than all before them.
    """
    order = np.argsort(s)  # (among equal abscissae, whichever comes first beats the others alike)
    out = []
    for along, beats in ((order[::-1], np.less), (order, np.greater)):
        h_along = h[along]
        record = (np.minimum if beats is np.less else np.maximum).accumulate(h_along)
        new = np.ones(len(h_along), bool)
        beats(h_along[1:], record[:-1], out=new[1:])
        out.append(along[new])
    return tuple(out)


def _best_band(points: "_Profile", tans, window, extremes):
    k = int(window / 0.01)
    s, h = points.s, points.h
    # weightless points only set where the histogram starts and ends: bin the others alone
    s_pos, h_pos = points.s_w, points.h_w
    # weights of one (every weighted return of a profile) are counted: the same sums, as integers
    w_pos = None if points.unit else points.weight_w
    # where each histogram starts and ends: the offsets' extremes, from the few points that can
    # hold them (_offset_extremes; each as the whole profile's offsets give it)
    low, high = extremes if tans.min() >= 0 else (np.arange(len(s)),) * 2
    lows = (h[low] - np.multiply.outer(tans, s[low])).min(axis=1)
    lengths = (((h[high] - np.multiply.outer(tans, s[high])).max(axis=1) - lows) / 0.01).astype(np.int64) + 1
    hists = []
    c = np.empty(len(s_pos))  # one slope's offsets after another, each worked on in place
    for tan_a, lo, length in zip(tans, lows, lengths):
        np.multiply(s_pos, tan_a, out=c)
        np.subtract(h_pos, c, out=c)
        c -= lo
        c /= 0.01
        hists.append(np.bincount(c.astype(np.int64), weights=w_pos, minlength=length))
    # the windows of all slopes at once, on the histograms padded with zeros to one length
    padded = np.zeros((len(tans), max(int(lengths.max()), k)))
    for row, hist in zip(padded, hists):
        row[:len(hist)] = hist
    csum = np.zeros((len(tans), padded.shape[1] + 1))
    np.cumsum(padded, axis=1, out=csum[:, 1:])
    # the window of k bins holding the most weight; a histogram no longer than k is one window
    sums = csum[:, k:] - csum[:, :-k]
    sums[np.arange(sums.shape[1]) > np.maximum(lengths - k, 0)[:, None]] = -np.inf
    start = np.argmax(sums, axis=1)
    rows = np.arange(len(tans))
    inside = np.where(lengths <= k, csum[rows, lengths], sums[rows, start])
    # the band's thickness from the histogram itself: 3 % and 97 % of the weight in the window
    cdf = np.cumsum(padded[rows[:, None], start[:, None] + np.arange(k)], axis=1)
    total = cdf[:, -1]
    q_lo = np.count_nonzero(cdf < 0.03 * total[:, None], axis=1)
    q_hi = np.count_nonzero(cdf < 0.97 * total[:, None], axis=1)
    thickness = (q_hi - q_lo + 1) * 0.01
    c0 = lows + (start + q_hi + 1) * 0.01
    best = None
    for i in np.nonzero(total > 0)[0]:
        key = (inside[i], -thickness[i])
        if best is None or key[0] > best[0][0] * 1.02 or (key[0] >= best[0][0] * 0.98 and key[1] > best[0][1]):
            best = (key, tans[i], c0[i], thickness[i])
    return best


def assign(s: np.ndarray, h: np.ndarray, a: float, t: float, r: float, tol_tread: float, tol_riser: float,
           risers_in_view: bool = True):
    """Nearest tread or riser of the polyline for every profile point."""
    on_tread, jt, on_riser, jr = _nearest_elements(s, h, a, t, r, tol_tread, tol_riser, risers_in_view)
    # lattice indices as integral floats, cast once at the end: the arithmetic takes no int casts
    tread_j = np.where(on_tread, jt, NONE).astype(np.int64)
    riser_j = np.where(on_riser, jr, NONE).astype(np.int64)
    return on_tread | on_riser, tread_j, riser_j


def _nearest_elements(s, h, a, t, r, tol_tread, tol_riser, risers_in_view):
    """(on a tread, level j, on a riser, riser j) of every profile point, the indices as integral
    floats of the nearest level and riser whether or not the point is on them: the refinement's
    loop masks them itself and takes no int casts."""
    h_rel = h / r
    jt = np.rint(h_rel)
    dt = np.abs(h - jt * r)
    # a tread j spans s in [a + j t, a + (j + 1) t]
    s_rel = (s - a) / t
    on_tread_span = (s_rel >= jt - tol_riser / t) & (s_rel <= jt + 1 + tol_riser / t)
    if not risers_in_view:  # every point is a tread's, an inlier when on its span and near its level
        return on_tread_span & (dt <= tol_tread), jt, np.zeros(len(s), bool), np.zeros(len(s))
    jr = np.rint(s_rel)
    dr = np.abs(s - (a + jr * t))
    on_riser_span = (h_rel >= jr - 1 - tol_tread / r) & (h_rel <= jr + tol_tread / r)
    # a point on both spans goes to the element it is nearer to, in tolerances; one on a span alone
    # to that span's element (by masks: storing infinities off the spans costs far more)
    nearer_tread = (dt / tol_tread) <= (dr / tol_riser)
    on_tread = on_tread_span & (dt <= tol_tread) & (nearer_tread | ~on_riser_span)
    on_riser = on_riser_span & (dr <= tol_riser) & ~(nearer_tread & on_tread_span)
    return on_tread, jt, on_riser, jr


def refine_lattice(s: np.ndarray, h: np.ndarray, weight: np.ndarray, cfg: StairsConfig, tol_tread: float,
                   tol_riser: float, risers_in_view: bool, lattice: tuple) -> Optional[ProfileFit]:
    """The lattice (a, t, r), fitted before on part of these points, refined on them all."""
    return _refine(_Profile(s, h, weight), *lattice, cfg, tol_tread, tol_riser, risers_in_view)


def search_profile(s: np.ndarray, h: np.ndarray, weight: np.ndarray, cfg: StairsConfig, tol_tread: float,
                   tol_riser: float, risers_in_view: bool = True) -> Optional["ProfileSearch"]:
    """The lattices started on a profile from its band's slope and its rise and run periodograms, for
    ProfileSearch.best to choose from; None when no band holds the profile.

    A flight seen from above turns its risers away from the sensor: without `risers_in_view` no
    point is taken for a riser, and the lattice hangs on the treads' nosing edges alone.
    """
    points = _Profile(s, h, weight)
    init = slope_band_init(points, cfg)
    if init is None:
        return None
    tan_a, c0, thickness = init
    r = float(np.clip(thickness / 0.94, cfg.rise_min_m * 0.7, cfg.rise_max_m * 1.2))
    # the nosing line h = c0 + s tan(a) meets the floor (h = 0) at the virtual nosing 0
    a = -c0 / tan_a
    rises = _rise_candidates(h, weight, r, cfg)
    if risers_in_view:
        starts = [(r_try / tan_a, r_try) for r_try in rises]
    else:
        # seen from above, the floor below the flight holds most returns and lends its weight to
        # every period: the heights at which levels lie, however many returns each holds, show the rise
        by_presence = _rise_candidates(h, weight, r, cfg, presence=True)
        rises += [c for c in by_presence if _far_from(c, rises)]
        # the treads' edges set the run from the first pass; the band's slope, smeared by the
        # landing and the floor below, can only spoil the start
        starts = [(float(np.clip(r_try / tan_a, cfg.run_min_m, cfg.run_max_m)), r_try) for r_try in rises]
    runs = _run_candidates(s, weight, cfg)
    starts += [(t_try, t_try * tan_a) for t_try in runs]
    fits = [fit for fit in (_refine(points, a, t_try, r_try, cfg, tol_tread, tol_riser, risers_in_view)
                            for t_try, r_try in starts) if fit is not None]
    return ProfileSearch(points, cfg, tol_tread, tol_riser, risers_in_view, rises, runs, fits)


@dataclass(eq=False)
class ProfileSearch:
    """The lattices started on one profile; `best` chooses the lattice of the flight from them."""
    points: "_Profile"
    cfg: StairsConfig
    tol_tread: float
    tol_riser: float
    risers_in_view: bool
    rises: list  # the candidate rises and runs the lattices were started from
    runs: list
    fits: list  # the lattices refined from the band's starts

    @functools.cached_property
    def pairs(self) -> list:
        """The lattices refined from the rise and run periodograms paired (_paired_fits), fitted when
        first asked for: a second guess, and one up a pitched robot's flight."""
        return _paired_fits(self.points, self.rises, self.runs, self.cfg, self.tol_tread, self.tol_riser)

    @functools.cached_property
    def riser_lattices(self) -> list:
        """(the run tried, the lattice refined from it) for every candidate run, at the rise between
        the tops of its risers' returns (_lattice_from_risers), fitted when first asked for."""
        fits = []
        for t_try in self.runs:
            start = _lattice_from_risers(self.points, t_try, self.tol_tread, self.cfg.min_step_points)
            if start is None:
                continue
            fit = _refine(self.points, start[0], t_try, start[1], self.cfg, self.tol_tread, self.tol_riser, True)
            if fit is not None:
                fits.append((t_try, fit))
        return fits

    def best(self, on_its_flight: bool = False, try_pairs: bool = False,
             from_risers: bool = True) -> Optional[ProfileFit]:
        """The periodic tread/riser polyline that fits the profile, anchored so that h = 0 (the floor)
        is a tread level, or None.

        `on_its_flight`: the profile runs up the flight a pitched robot faces, the one it stands on;
        there the lattices of the risers' tops are tried too, with `from_risers`.
        `try_pairs`: the periodograms' pairs may replace the band's lattice as they do up such a
        flight, anywhere: a second guess, for when the lattice chosen without them was rejected.
        """
        points, cfg, tol_tread, tol_riser = self.points, self.cfg, self.tol_tread, self.tol_riser
        risers_in_view, fits = self.risers_in_view, self.fits
        best = max(fits, key=lambda fit: fit.score) if fits else None
        if (on_its_flight or try_pairs) and risers_in_view:
            # a robot pitched on a flight may see only its last two or three steps, high above the floor
            # behind it: the band's slope, taken from so few, pairs the periodograms' rise and run wrongly,
            # and the lattice settles off both (HDL-32E 8062: a run of 0.19 m and a rise of 0.07 for 0.29
            # and 0.13). A pair replaces the lattice when it explains clearly more, at an accepted rise
            # and run, as a flight's must be to be reported; a near tie is no evidence (HDL-32E 8072: runs
            # of 0.30 m and 0.42 explain 1,800 and 1,833 returns, for 0.30). A second guess takes them
            # the same way. Looking up the flight, the robot sees its risers whole and next to none of
            # its treads, whose few levels may leave the rise periodogram without the true rise
            # (HDL-32E 1052: 0.181, 0.203 and 0.193 m for 0.170), and the lattice settles one level
            # off (0.190 m, the first step seen missed): the lattices of the risers' tops compete too
            longest_period = float(_run_periods(cfg)[-1])
            from_tops = self.riser_lattices if on_its_flight and from_risers else []
            for run_tried, fit in self.pairs + from_tops:
                # (a run periodogram's best at the end of its range is no period found: a steep flight's
                # 0.25 m runs were fitted at 0.44 from there, URG 30057)
                if (run_tried < longest_period and _accepted(fit.r, fit.t, cfg)
                        and (best is None or fit.score >= ON_ITS_FLIGHT_PAIRED_GAIN * best.score)):
                    best = fit
        if (not risers_in_view and best is not None
                and _level_rms(best, points.h_w, points.weight_w) > MAX_LEVEL_RMS_M):
            # seen from above, a lattice at a wrong rise can hold a longer unbroken run of strips than
            # the true one, its treads off its levels, and be rejected as a ramp's (URG 11076: 0.155 m
            # rises for 0.170): the best whose treads lie on their levels wins, when one does
            on_levels = [fit for fit in fits if _level_rms(fit, points.h_w, points.weight_w) <= MAX_LEVEL_RMS_M]
            best = max(on_levels, key=lambda fit: fit.score) if on_levels else best
        if best is not None and risers_in_view and best.t > cfg.run_max_m:
            # the band's slope pairs each rise with a run and puts nosing 0 at a; a far flight's few
            # returns tilt it (HDL-32E 8070: 19 deg for 29), and the lattice then settles on a run
            # longer than any accepted (0.55 m for 0.35). The rise and run periodograms paired
            # directly, with nosing 0 where the risers' returns say for that pair, start from the right
            # lattice. Only then, and it must explain clearly more returns: free pairs fit clutter too
            best_pair = best
            in_range = None  # the best pair whose run is accepted, for a robot on its flight
            for _, fit in self.pairs:
                if fit.score > best_pair.score:
                    best_pair = fit
                if (on_its_flight and fit.t <= cfg.run_max_m and abs(fit.r - best.r) <= PAIRED_MAX_RISE_CHANGE_M
                        and (in_range is None or fit.score > in_range.score)):
                    in_range = fit
            # the run alone was wrong: a pair that changes the rise too fitted something else
            if (best_pair.score >= PAIRED_SCORE_GAIN * best.score
                    and abs(best_pair.r - best.r) <= PAIRED_MAX_RISE_CHANGE_M):
                best = best_pair
            elif in_range is not None and in_range.score >= ON_ITS_FLIGHT_PAIRED_SHARE * best.score:
                # a robot pitched on a flight sees its last steps above it, two risers and the tread
                # between (HDL-32E 2002), whose run no band slope pins: a pair at an accepted run that
                # explains about as much beats a lattice rejected for its run. Only up the flight it
                # faces: elsewhere such pairs fit boxes, ramps and walls as well
                best = in_range
        if best is not None and risers_in_view and best.r < cfg.rise_min_m:
            # a lattice of half the rise and run holds every tread, on every other level, but only the
            # upper half of each riser: the lattice of every other level explains more returns
            # (HDL-32E 11050: 1.6 times). On a ramp, whose ring arcs lie at every level, fewer
            double = _refine(points, best.a, 2.0 * best.t, 2.0 * best.r, cfg, tol_tread, tol_riser, True)
            if double is not None and double.score >= best.score:
                best = double
        if best is not None and risers_in_view:
            best = _resolve_alias(best, points, cfg, tol_tread, tol_riser)
        elif best is not None and 0.5 * best.r >= cfg.rise_min_m and 0.5 * best.t >= cfg.run_min_m:
            # seen from above, a lattice of every other tread (twice the rise and run) holds an
            # unbroken run of strips too; the true one holds the strips in between as well. Only
            # within the accepted ranges: half a small rise puts a level within the tolerance of
            # nearly every height, and some clutter makes a strip there
            half = _refine(points, best.a, 0.5 * best.t, 0.5 * best.r, cfg, tol_tread, tol_riser, False)
            if half is not None and half.score > best.score:
                best = half
        return best


def _paired_fits(points: "_Profile", rises: list, runs: list, cfg: StairsConfig, tol_tread: float,
                 tol_riser: float) -> list:
    """(the run tried, the lattice refined from it) for every pair of candidate rise and run within
    the accepted slopes, nosing 0 where the risers' returns put it for that pair, in the order of the
    rises, then the runs."""
    slopes = (np.tan(np.radians(cfg.slope_min_deg)), np.tan(np.radians(cfg.slope_max_deg)))
    fits = []
    for r_try in rises:
        for t_try in runs:
            if not slopes[0] <= r_try / t_try <= slopes[1]:
                continue
            at_risers = _riser_phase(points.s, points.h, points.weight, t_try, r_try)
            if at_risers is None:
                continue
            fit = _refine(points, at_risers, t_try, r_try, cfg, tol_tread, tol_riser, True)
            if fit is not None:
                fits.append((t_try, fit))
    return fits


RISER_TOP_PERCENTILE = 95  # a riser's top, its nosing, where this share of its returns lies below


def _lattice_from_risers(points: "_Profile", t: float, tol_m: float, min_returns: int,
                         bin_m: float = 0.01) -> Optional[tuple]:
    """(a, r) of the lattice of run t whose risers stand where the profile's abscissae pile up, one
    run apart, and whose rise is the step between neighbouring risers' tops (the median), nosing j
    at height j r; None without two neighbouring risers of `min_returns` returns or more.

    A riser's returns stand within `tol_m` of its abscissa from the nosing below to its own: however
    few returns its levels hold, its top is a nosing.
    """
    s, h, weight = points.s_w, points.h_w, points.weight_w
    if len(s) < 2 * min_returns or t <= 0:
        return None
    n_bins = max(int(np.ceil(t / bin_m)), 3)
    counts = np.bincount(np.minimum((np.mod(s, t) / bin_m).astype(np.int64), n_bins - 1), weights=weight,
                         minlength=n_bins)
    smooth = counts + 0.5 * (np.roll(counts, 1) + np.roll(counts, -1))  # (the phase wraps around)
    phase = (int(np.argmax(smooth)) + 0.5) * bin_m
    riser = np.round((s - phase) / t)
    on = np.abs(s - phase - riser * t) <= tol_m
    if np.count_nonzero(on) < 2 * min_returns:
        return None
    risers, member, n = np.unique(riser[on], return_inverse=True, return_counts=True)
    # each riser's heights in a run of their own, ascending: every top in one call
    h_by_riser = h[on][np.lexsort((h[on], member))]
    tops = run_percentiles(h_by_riser, np.cumsum(n) - n, n, RISER_TOP_PERCENTILE)
    tops[n < min_returns] = np.nan
    rises = np.diff(tops)[np.diff(risers) == 1]
    rises = rises[np.isfinite(rises) & (rises > 0)]
    if len(rises) == 0:
        return None
    r = float(sorted_median(np.sort(rises)))
    seen = np.isfinite(tops)
    # riser k of the grid is nosing j = k + offset of the lattice
    offset = float(sorted_median(np.sort(np.round(tops[seen] / r) - risers[seen])))
    return phase - offset * t, r


def _accepted(r: float, t: float, cfg: StairsConfig) -> bool:
    """A lattice's rise and run within the accepted ranges, as a flight's must be to be reported."""
    return cfg.rise_min_m <= r <= cfg.rise_max_m and cfg.run_min_m <= t <= cfg.run_max_m


def _riser_phase(s: np.ndarray, h: np.ndarray, weight: np.ndarray, t: float, r: float,
                 bin_m: float = 0.01) -> Optional[float]:
    """Where nosing 0 lies for a lattice of run t and rise r, from the risers' returns, or None.

    A return on riser j stands at s = a + j t with its height between (j - 1) r and j r: every
    riser's returns pile up at s - ceil(h / r) t = a, while a tread's spread over a run.
    """
    if not (t > 0 and r > 0) or len(s) == 0:
        return None
    v = s - np.ceil(h / r) * t
    lo = float(v.min())
    bins = ((v - lo) / bin_m).astype(np.int64)
    counts = np.bincount(bins, weights=weight)
    if len(counts) < 3 or counts.max() <= 0:
        return None
    return lo + (int(np.argmax(smooth3(counts, 0.5))) + 0.5) * bin_m


def _level_rms(fit: ProfileFit, h: np.ndarray, weight: np.ndarray) -> float:
    """Weighted RMS of the tread points' heights about their levels (the floor excluded), of the
    weighted points' heights h and weights."""
    seen = (fit.tread_w != NONE) & (fit.tread_w != 0)
    if seen.sum() < 3:
        return np.inf
    w = weight[seen]
    # np.average's sums, without its checks
    return float(np.sqrt((((h[seen] - fit.tread_w[seen] * fit.r) ** 2) * w).sum() / w.sum()))


def _resolve_alias(fit: ProfileFit, points, cfg, tol_tread, tol_riser) -> ProfileFit:
    """The lattice re-indexed one level up or down, when that one runs through the treads.

    When the lowest tread seen is the k-th above the floor (a robot already on the flight, a
    flight starting out of view), rises r k/(k+1) and r k/(k-1) put every seen level within the
    tolerance too and explain as many points; only the levels' residuals tell the true rise, or,
    where the levels hold few returns, how many more of the risers' returns the alias explains.
    """
    h, weight = points.h_w, points.weight_w  # (only weighted points are on levels)
    on_levels = (fit.tread_w != NONE) & (fit.tread_w > 0)
    levels = fit.tread_w[on_levels]
    if len(levels) < 3 or levels.min() < 3:
        return fit
    level_weight = np.bincount(levels - levels.min(), weights=weight[on_levels])
    # a flight above the sensor shows its risers alone, and the few riser returns near a level say
    # little of its height: there an alias must explain clearly more of the risers' returns
    # (seen from below, a fit's score is the weight of its inliers)
    few_on_levels = (np.count_nonzero(level_weight >= cfg.min_step_points) < 2
                     or level_weight.sum() < 0.2 * fit.score)
    k = float(sorted_median(np.sort(levels)))
    best, best_rms = fit, _level_rms(fit, h, weight)
    for shift in (-1, 1):
        r_alt = fit.r * k / (k + shift)
        # the risers stay where they were seen: nosing j moves to j + shift
        alt = _refine(points, fit.a - shift * fit.t, fit.t, r_alt, cfg, tol_tread, tol_riser, True)
        if alt is None:
            continue
        rms = _level_rms(alt, h, weight)
        if few_on_levels:
            if alt.score > ALIAS_SCORE_GAIN * best.score and rms <= best_rms:
                best, best_rms = alt, rms
        elif alt.score >= 0.95 * fit.score and rms < 0.75 * best_rms:
            best, best_rms = alt, rms
    return best


# RMS of tread heights about the rise lattice: about 1 cm for real treads under 1-2 cm of range
# noise, 1.7 cm for ring arcs spread evenly over the +-3 cm tolerance (a ramp)
MAX_LEVEL_RMS_M = 0.015
PAIRED_SCORE_GAIN = 1.2  # how many more returns a lattice started from the periodograms' pair must explain
PAIRED_MAX_RISE_CHANGE_M = 0.01
ON_ITS_FLIGHT_PAIRED_SHARE = 0.95  # ... or, up the flight a pitched robot faces, this share at an accepted run
# up the flight a pitched robot faces, a pair at an accepted rise and run that explains this much
# more than the lattice it would replace (the band's, or a pair before it) wins
ON_ITS_FLIGHT_PAIRED_GAIN = 1.05
ALIAS_SCORE_GAIN = 1.1  # how much more of the risers' returns an alias explains when levels hold few


def _periodogram(values: np.ndarray, weight: np.ndarray, periods: np.ndarray, bin_m: float = 0.01,
                 presence: bool = False) -> np.ndarray:
    """|mean of exp(2 pi i v / period)| for each period, over a weighted histogram of the values
    (a few hundred bins instead of every point); `presence` counts each bin once, however many
    returns it holds, so that one crowded value does not drown the others."""
    total = weight.sum()
    if total <= 0:
        return np.zeros(len(periods))
    lo = values.min()
    hist = np.bincount(((values - lo) / bin_m).astype(np.int64), weights=weight)
    if presence:
        hist = (hist > 0).astype(float)
        total = hist.sum()
    centres = lo + (np.arange(len(hist)) + 0.5) * bin_m
    keep = hist > 0
    angle = (2 * np.pi) * centres[keep][None, :] / periods[:, None]
    w = hist[keep]
    return np.hypot(rows_times(np.cos(angle), w), rows_times(np.sin(angle), w)) / total


def _run_periods(cfg: StairsConfig) -> np.ndarray:
    """The runs the run periodogram is evaluated at, every 5 mm of the accepted range."""
    return np.arange(cfg.run_min_m, cfg.run_max_m + 1e-9, 0.005)


def _run_candidates(s: np.ndarray, weight: np.ndarray, cfg: StairsConfig) -> list:
    """Runs at which the profile's abscissae repeat: risers stack at one abscissa each, one run apart."""
    runs = _run_periods(cfg)
    if weight.sum() <= 0:
        return []
    power = _periodogram(s, weight, runs)
    # like rises, sub-multiples of the run score too: keep the longest run near the best power
    good = np.nonzero(power >= 0.85 * power.max())[0]
    if not len(good) or power.max() <= 0.15:
        return []
    # ... and the strongest one, in case the longest is a multiple picked up by a repeat
    return sorted({float(runs[good[-1]]), float(runs[int(np.argmax(power))])})


def _rise_candidates(h: np.ndarray, weight: np.ndarray, r0: float, cfg: StairsConfig,
                     presence: bool = False) -> list:
    """The band thickness under-estimates the rise when corners are unsampled; try the periodogram's
    best rise too (tread levels sit at integer multiples of the rise above the floor)."""
    rises = np.arange(cfg.rise_min_m, cfg.rise_max_m + 1e-9, 0.0025)
    power = _periodogram(h, weight, rises, bin_m=0.005, presence=presence)
    # sub-multiples of the true rise score as well: prefer the largest rise close to the best power
    good = np.nonzero(power >= 0.85 * power.max())[0]
    r_period = float(rises[good[-1]]) if len(good) else r0
    cands = [r0, r_period, float(rises[int(np.argmax(power))])]
    return [c for i, c in enumerate(cands) if _far_from(c, cands[:i])]


RISE_TIE_M = 0.004  # candidate rises this close count as one: the lattice is refined from the first alone


def _far_from(rise: float, others: list) -> bool:
    """Whether a candidate rise lies more than RISE_TIE_M from every one of `others`."""
    return all(abs(rise - other) > RISE_TIE_M for other in others)


def max_strip_depth_m(run_m: float) -> float:
    """How deep (5 % to 95 % of its returns) a tread strip seen from above may be: seen from
    above, every tread shows the strip between its nosing and the shadow of the nosing above it,
    one run at most, while the floor below the flight spreads far beyond."""
    return 1.2 * run_m + 0.05


STRIP_PERCENTILES = (5, 95)  # a strip's depth: what lies between these percentiles of its abscissae


def is_strip(s: np.ndarray, run_m: float) -> bool:
    """Whether a level's abscissae span a tread strip's depth at most."""
    lo, hi = sorted_percentiles(np.sort(s), STRIP_PERCENTILES)
    return hi - lo <= max_strip_depth_m(run_m)


def _tread_strips(s: np.ndarray, h: np.ndarray, weight: np.ndarray, r: float, t: float, tol_m: float,
                  min_points: int = 5) -> list:
    """(level j, nosing abscissa, weight) of every tread strip below the floor level.

    A level's strip is all its points, wherever they lie along the climb: assigned to tread spans
    one run long, even the floor below the flight would look like one.
    """
    j = np.round(h / r).astype(np.int64)
    near = np.flatnonzero((np.abs(h - j * r) <= tol_m) & (weight > 0) & (j < 0))
    if len(near) == 0:
        return []
    # every level's points as one run, in the cloud's order for their weight and by abscissa for
    # the percentiles of all levels at once
    by_level = near[np.argsort(j[near], kind="stable")]
    # the levels' runs, read off their sorted indices (np.unique would sort them again)
    j_by_level = j[by_level]
    starts = np.flatnonzero(np.concatenate([[True], j_by_level[1:] != j_by_level[:-1]]))
    levels, counts = j_by_level[starts], np.diff(np.append(starts, len(j_by_level)))
    # (the abscissae sorted, then sorted stably by level: the values np.lexsort orders so, in half
    # its time; the points it might order otherwise lie at one level and abscissa)
    s_near = s[near]
    by_s = np.argsort(s_near)
    s_by_level = s_near[by_s[np.argsort(j[near][by_s], kind="stable")]]
    big = np.flatnonzero(counts >= min_points)
    rank = np.repeat(np.arange(len(starts)), counts)  # each point's level run, for a search within runs
    levels, starts, counts = levels[big], starts[big], counts[big]
    lo, hi, middle = (run_percentiles(s_by_level, starts, counts, q) for q in (*STRIP_PERCENTILES, 50))
    depth = max_strip_depth_m(t)
    strip = hi - lo <= depth
    # the nosing: the strip's edge toward the level below, of the returns within a strip's depth of
    # its middle (a few returns of clutter at the level's height elsewhere in the box would be its
    # 2nd percentile: URG 56, 3 of 119 returns 2 m off)
    keys = rank * _RUN_KEY_M + s_by_level
    core_lo = np.searchsorted(keys, big * _RUN_KEY_M + middle - depth, "left")
    core_hi = np.searchsorted(keys, big * _RUN_KEY_M + middle + depth, "right")
    nosing = run_percentiles(s_by_level, core_lo, core_hi - core_lo, 2)
    return [(int(level), float(edge), float(weight[by_level[start:start + count]].sum()))
            for level, edge, start, count in zip(levels[strip], nosing[strip], starts[strip], counts[strip])]


_RUN_KEY_M = 1.0e4  # runs of abscissae set apart by this much in one sorted key: far more than any box


def _unbroken_weight(strips: list) -> float:
    """Weight of the longest run of consecutive levels among the (j, nosing, weight) strips."""
    best = total = 0.0
    prev = None
    for j, _, w in sorted(strips):
        total = total + w if prev is not None and j == prev + 1 else w
        prev = j
        best = max(best, total)
    return float(best)


def tread_interior(s: np.ndarray, tread_j: np.ndarray, a: float, t: float, margin_m: float) -> np.ndarray:
    """Points of tread j lying clear of the risers at its two ends."""
    s_rel = s - (a + tread_j * t)
    return (s_rel > margin_m) & (s_rel < t - margin_m)


def _rise_from_risers(h: np.ndarray, j: np.ndarray) -> Optional[float]:
    """The rise from risers alone (a flight above the sensor shows no treads).

    Riser j spans heights [(j - 1) r, j r], so every point bounds r from both sides; over many
    risers the bounds close in on r even when each riser holds only two or three ring arcs.
    """
    up = j >= 1
    h, j = h[up], j[up]
    if len(j) < 3 or j.min() == j.max():
        return None
    j = j.astype(float)
    lo = float(np.max(h / j))
    upper = j >= 2
    hi = float(np.min(h[upper] / (j[upper] - 1))) if upper.any() else lo
    return 0.5 * (lo + hi) if hi >= lo else lo


def _nosing_line(js: np.ndarray, ss: np.ndarray) -> tuple:
    """(run, a) of the line ss = a + run * js through the strips' nosings, robust to a stray strip.

    A level's strip holds whatever lies at its height: a far surface at that height puts its
    front edge metres off, and one such strip tilts a least-squares line through a dozen good
    ones by a whole run at the landing. The median pairwise slope and intercept pick the line; the
    strips within half a run of it are fitted again.
    """
    if len(js) >= 3:
        i, k = np.triu_indices(len(js), 1)
        run = float(sorted_median(np.sort((ss[k] - ss[i]) / (js[k] - js[i]))))
        a = float(sorted_median(np.sort(ss - run * js)))
        near = np.abs(ss - (a + run * js)) <= 0.5 * abs(run)
        if 2 <= near.sum() < len(js):
            js, ss = js[near], ss[near]
    return fit_line(js, ss)


def _plausible(r: float, t: float, cfg: StairsConfig) -> bool:
    """A lattice worth refining: within half again of the accepted rise and run ranges."""
    return 0.5 * cfg.rise_min_m <= r <= 1.5 * cfg.rise_max_m and 0.5 * cfg.run_min_m <= t <= 1.5 * cfg.run_max_m


class _Profile:
    """A profile's points as _refine takes them, gathered once for every lattice refined on them:
    weightless points take no part in the lattice, which is refined and scored on the others alone."""

    def __init__(self, s: np.ndarray, h: np.ndarray, weight: np.ndarray):
        self.s, self.h, self.weight = s, h, weight
        self.weighted = weight > 0
        use = np.flatnonzero(self.weighted)
        self.s_w, self.h_w, self.weight_w = s[use], h[use], weight[use]
        # weights of 0 and 1 alone (a profile's are): any sum of them is exact, in any order
        self.unit = bool(((weight == 0.0) | (weight == 1.0)).all())


def _refine(points: _Profile, a, t, r, cfg, tol_tread, tol_riser, risers_in_view) -> Optional[ProfileFit]:
    s, h, weight = points.s_w, points.h_w, points.weight_w
    # weights of one (the weighted points' with weights of 0 and 1 alone) leave every product and
    # sum of them as it is: they are left out
    ones = points.unit
    unmoved = False  # whether the last step left the lattice where it was, to the last bit
    for _ in range(10):
        if not _plausible(r, t, cfg):
            return None
        on_tread, tread_j, on_riser, riser_j = _nearest_elements(s, h, a, t, r, tol_tread, tol_riser, risers_in_view)
        tsel = on_tread & (tread_j != 0)
        if risers_in_view:
            # a riser's ring arc near a tread level is no measure of that level: use tread interiors
            # (seen from above, a tread shows only its part by the nosing, and no riser above it)
            tsel &= tread_interior(s, tread_j, a, t, tol_riser)
        # the selections as indices: gathering by a mask costs three times np.flatnonzero and a take
        tsel, rsel = tsel.nonzero()[0], on_riser.nonzero()[0]
        new_r = r
        levels = tread_j.take(tsel)
        if len(levels) >= 3 and levels.min() != levels.max():
            w_levels = levels if ones else weight.take(tsel) * levels
            new_r = float((w_levels * h.take(tsel)).sum() / (w_levels * levels).sum())
        else:
            bound = _rise_from_risers(h.take(rsel), riser_j.take(rsel))
            if bound is not None:
                new_r = bound
        new_a, new_t = a, t
        jr = riser_j.take(rsel)
        strips = [] if risers_in_view else _tread_strips(s, h, weight, new_r, t, tol_tread)
        if len(strips) >= 2:
            # each tread's nosing is its edge toward the level below, the lowest abscissa of its points
            js = np.array([j for j, _, _ in strips], float)
            ss = np.array([e for _, e, _ in strips])
            new_t, new_a = _nosing_line(js, ss)
        elif len(jr) >= 3 and jr.min() != jr.max():
            new_t, new_a = fit_line(jr, s.take(rsel), None if ones else weight.take(rsel))
        elif len(jr) >= 3:
            # one riser: keep the run, slide the lattice so that riser sits where it was seen
            j0 = int(jr[0])
            # np.average's sums, without its checks
            if ones:
                new_a = float(s.take(rsel).sum() / len(rsel) - j0 * t)
            else:
                w = weight.take(rsel)
                new_a = float((s.take(rsel) * w).sum() / w.sum() - j0 * t)
        else:
            new_t = t * new_r / r
        converged = abs(new_r - r) < 1e-4 and abs(new_t - t) < 1e-4 and abs(new_a - a) < 1e-4
        unmoved = (new_a, new_t, new_r) == (a, t, r)
        a, t, r = new_a, new_t, new_r
        if converged:
            break
    if not _plausible(r, t, cfg):
        return None
    if not unmoved:  # (a lattice that did not move has its elements assigned already)
        on_tread, tread_j, on_riser, _ = _nearest_elements(s, h, a, t, r, tol_tread, tol_riser, risers_in_view)
    tread_w = np.where(on_tread, tread_j, NONE).astype(np.int64)
    score = None
    if not risers_in_view:
        # the levels at both ends (the landing, the floor below) reward long runs that fit just
        # them, and a fine rise finds some level within tolerance of any point: only an unbroken
        # run of tread strips counts (of the weighted points alone, as on all of them)
        score = _unbroken_weight(_tread_strips(s, h, weight, r, t, tol_tread))
    elif points.unit:
        # the weight of all the inliers: with weights of 0 and 1 alone, the count of the weighted ones
        score = float(np.count_nonzero(on_tread | on_riser))
    fit = ProfileFit(a=a, t=t, r=r, score=score, tread_w=tread_w, points=points, tol_tread=tol_tread,
                     tol_riser=tol_riser, risers_in_view=risers_in_view)
    if score is None:
        fit.score = float(points.weight[fit.inlier].sum())
    return fit
