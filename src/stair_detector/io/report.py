"""report.png of a bag analysis: side profile, top view and the parameters over time.

- Side profile of the best frame: the staircase's points (coloured by step) projected on its climb
  direction (horizontal) and on the height above the floor along `result.up`, with the fitted
  step outline through the nosings.
- Top view of the same frame: stair points, each step's nosing, the left and right width edges,
  the railings, the sensor.
- The main staircase's parameters over time (rise, run, width, height; truth dashed when known).

matplotlib is imported here only, with the Agg backend (no display), through `Figure` directly
so that nothing touches pyplot's global state.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import numpy as np

_MAX_SCATTER = 6000
_PARAM_COLOURS = {"rise_m": "tab:blue", "run_m": "tab:orange", "width_m": "tab:green", "height_m": "tab:purple"}


def _subsample(points: np.ndarray, n: int, *others):
    if len(points) <= n:
        return (points, *others)
    idx = np.linspace(0, len(points) - 1, n).astype(int)  # deterministic, keeps the spatial order
    return (points[idx], *(o[idx] for o in others))


def _unit(v) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    n = np.linalg.norm(a)
    return a / n if n > 1e-12 else a


def _height_fn(result):
    """Height above the floor plane when there is one, else along `up`."""
    up = _unit(result.up)
    if result.floor is not None and len(result.floor.plane) == 4:
        a, b, c, d = (float(v) for v in result.floor.plane)
        n = np.array([a, b, c])
        norm = np.linalg.norm(n)
        if norm > 1e-9:
            sign = 1.0 if n @ up >= 0 else -1.0
            n, d = sign * n / norm, sign * d / norm
            return lambda p: np.asarray(p, float) @ n + d
    return lambda p: np.asarray(p, float) @ up


def _horizontal_basis(up: np.ndarray) -> tuple:
    """(forward, left): the frame's x levelled (y, then z, when x is too close to up), up x forward."""
    axes = np.eye(3)
    k = next(i for i in range(3) if abs(axes[i] @ up) < 0.8)
    fwd = _unit(axes[k] - (axes[k] @ up) * up)
    return fwd, np.cross(up, fwd)


def _main_staircase(result, best_record: Optional[dict]):
    if result is None or not result.staircases:
        return None
    return max(result.staircases, key=lambda s: (s.confidence, s.steps))


def _stair_points(stair) -> tuple:
    """(N, 3) stair points and their step numbers (0 where the result carries none)."""
    pts = np.asarray(stair.points, float).reshape(-1, 3)
    steps = np.asarray(stair.step_index).reshape(-1)
    if len(steps) != len(pts):
        steps = np.zeros(len(pts), int)
    return pts, steps


def _side_profile(ax, result, stair) -> None:
    ax.set_title("side profile (best frame)")
    ax.set_xlabel("along the climb direction [m]")
    ax.set_ylabel("height above the floor [m]" if result is not None and result.floor is not None
                  else "height along up [m]")
    if stair is None:
        ax.text(0.5, 0.5, "no staircase detected", ha="center", va="center", transform=ax.transAxes)
        return
    height = _height_fn(result)
    climb = _unit(stair.climb_direction)
    up = _unit(result.up)
    lateral = np.cross(up, climb)
    pts, steps = _stair_points(stair)
    if len(pts):
        p, st = _subsample(pts, _MAX_SCATTER, steps)
        sc = ax.scatter(p @ climb, height(p), c=st, cmap="viridis", s=3, linewidths=0, label="stair points")
        ax.figure.colorbar(sc, ax=ax, label="step", fraction=0.04, pad=0.01)
        # Floor points in the band of the flight, for context.
        if result.floor is not None and len(result.floor.points):
            f = np.asarray(result.floor.points, float)
            lat = pts @ lateral
            s_all = pts @ climb
            keep = ((f @ lateral >= lat.min() - 0.2) & (f @ lateral <= lat.max() + 0.2)
                    & (f @ climb >= s_all.min() - 1.5) & (f @ climb <= s_all.max() + 0.5))
            f = _subsample(f[keep], _MAX_SCATTER // 3)[0]
            if len(f):
                ax.scatter(f @ climb, height(f), c="0.7", s=2, linewidths=0, label="floor")
    if stair.nosings:
        centres = np.array([(np.asarray(l, float) + np.asarray(r, float)) / 2 for l, r in stair.nosings])
        s_n, h_n = centres @ climb, height(centres)
        rise = float(stair.rise_m) if stair.rise_m else 0.0
        run = float(stair.run_m) if stair.run_m else 0.3
        order = np.argsort(h_n)
        s_n, h_n = s_n[order], h_n[order]
        # The outline climbs: riser i at s_i from h_(i-1) to h_i, then tread i at h_i to s_(i+1).
        sign = 1.0 if len(s_n) < 2 or s_n[-1] >= s_n[0] else -1.0
        xs = [s_n[0] - sign * run, s_n[0]]
        h0 = h_n[0] - rise
        ys = [h0, h0]
        for i in range(len(s_n)):
            xs.append(s_n[i])
            ys.append(h_n[i])
            nxt = s_n[i + 1] if i + 1 < len(s_n) else s_n[i] + sign * run
            xs.append(nxt)
            ys.append(h_n[i])
        ax.plot(xs, ys, "-", color="tab:red", lw=1.5, label="fitted steps")
        ax.plot(s_n, h_n, "o", color="black", ms=4, label="nosings")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=7, markerscale=2)


def _top_view(ax, result, stair) -> None:
    ax.set_title("top view (best frame)")
    if stair is None:
        ax.text(0.5, 0.5, "no staircase detected", ha="center", va="center", transform=ax.transAxes)
        return
    up = _unit(result.up)
    fwd, left = _horizontal_basis(up)
    k = int(np.argmax(np.abs(fwd)))
    if k == 0:  # REP 103: x forward, y left
        ax.set_xlabel("forward (x, levelled) [m]")
        ax.set_ylabel("left (up × x) [m]")
    else:  # e.g. a camera frame: name the axes as they are
        axis = "xyz"[k]
        ax.set_xlabel(f"{axis} levelled [m]")
        ax.set_ylabel(f"up × {axis} [m]")

    def xy(p):
        p = np.asarray(p, float).reshape(-1, 3)
        return p @ fwd, p @ left

    pts, steps = _stair_points(stair)
    if len(pts):
        p, st = _subsample(pts, _MAX_SCATTER, steps)
        x, y = xy(p)
        ax.scatter(x, y, c=st, cmap="viridis", s=2, linewidths=0)
    if stair.nosings:
        lefts = np.array([l for l, _ in stair.nosings], float)
        rights = np.array([r for _, r in stair.nosings], float)
        for l, r in zip(lefts, rights):
            xl, yl = xy(l)
            xr, yr = xy(r)
            ax.plot([xl[0], xr[0]], [yl[0], yr[0]], "-", color="black", lw=0.8)
        for ends, colour, label in ((lefts, "tab:blue", "left edge"), (rights, "tab:red", "right edge")):
            x, y = xy(ends)
            ax.plot(x, y, "-o", color=colour, lw=2, ms=3, label=label)
    for rail in stair.railings:
        x, y = xy(np.array([rail.start, rail.end], float))
        height = "posts only" if rail.height_m is None else f"{rail.height_m:.2f} m"
        ax.plot(x, y, "-", color="tab:green", lw=4, alpha=0.7, label=f"railing {rail.side} ({height})")
        if len(rail.points):
            rp = _subsample(np.asarray(rail.points, float), 1500)[0]
            rx, ry = xy(rp)
            ax.scatter(rx, ry, c="tab:green", s=1, linewidths=0)
    ax.plot([0], [0], "k^", ms=8, label="sensor")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=7)


def _over_time(ax, records: list, tracks: list, truth: Optional[dict]) -> None:
    ax.set_title("main staircase over time")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("[m]")
    stamps = [r.get("stamp") for r in records if r.get("stamp") is not None]
    t0 = min(stamps) if stamps else 0.0
    errors = [r.get("stamp") - t0 for r in records if r.get("error") and r.get("stamp") is not None]
    if errors:
        ax.plot(errors, [0.0] * len(errors), "x", color="red", label="frame with an error")
    if not tracks:
        ax.text(0.5, 0.5, f"no staircase detected in {len(records)} frames", ha="center", va="center",
                transform=ax.transAxes)
        if errors:
            ax.legend(loc="upper right", fontsize=7)
        return
    series = tracks[0]["series"]
    t = np.array([(s.get("stamp") or t0) - t0 for s in series])
    for key, colour in _PARAM_COLOURS.items():
        values = np.array([np.nan if s.get(key) is None else s[key] for s in series], float)
        ax.plot(t, values, "o-", color=colour, ms=3, lw=1, label=key)
        if truth and truth.get(key) is not None:
            ax.axhline(float(truth[key]), color=colour, ls="--", lw=1, alpha=0.8)
    steps_ax = ax.twinx()
    steps_ax.plot(t, [s.get("steps") for s in series], "s", color="0.4", ms=3, label="steps")
    steps_ax.set_ylabel("visible steps")
    handles, labels = ax.get_legend_handles_labels()
    h2, l2 = steps_ax.get_legend_handles_labels()
    if truth:
        from matplotlib.lines import Line2D
        handles.append(Line2D([], [], color="0.3", ls="--"))
        labels.append("truth")
    ax.legend(handles + h2, labels + l2, loc="upper center", bbox_to_anchor=(0.5, -0.14), fontsize=7,
              ncol=len(handles) + len(h2), frameon=False)
    ax.grid(True, alpha=0.3)
    ax.set_xlim(-0.05, max(0.1, max(stamps) - t0 + 0.05) if stamps else 1.0)


def _caption(records: list, tracks: list, truth: Optional[dict]) -> str:
    n = len(records)
    failed = sum(1 for r in records if r.get("error"))
    if not tracks:
        return f"{n} frames, {failed} with errors, no staircase"
    tr = tracks[0]
    p = tr["parameters"]

    def med(key, fmt):
        return "-" if p.get(key) is None else fmt.format(p[key]["median"])

    text = (f"{tr['direction']} staircase seen in {tr['frames_seen']}/{n} frames: rise {med('rise_m', '{:.3f}')} m, "
            f"run {med('run_m', '{:.3f}')} m, width {med('width_m', '{:.2f}')} m, "
            f"slope {med('slope_deg', '{:.1f}')} deg")
    if truth:
        parts = [f"{k} {truth[k]:.3f}" for k in ("rise_m", "run_m", "width_m") if truth.get(k) is not None]
        if parts:
            text += "   (truth: " + ", ".join(parts) + ")"
    return text


def write_report(path, records: list, tracks: list, best_result=None, best_record: Optional[dict] = None,
                 truth: Optional[dict] = None, title: str = "") -> Path:
    """Draw the report of an analysis (frames.jsonl records, tracks from `track_staircases`, the
    full DetectionResult of the best frame) into the PNG `path`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    fig = Figure(figsize=(13, 9), dpi=90, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 2, height_ratios=[1.2, 1.0])
    stair = _main_staircase(best_result, best_record)
    _side_profile(fig.add_subplot(grid[0, 0]), best_result, stair)
    _top_view(fig.add_subplot(grid[0, 1]), best_result, stair)
    _over_time(fig.add_subplot(grid[1, :]), records, tracks, truth)
    best = "" if best_record is None else f"   best frame {best_record.get('frame_index')}"
    fig.suptitle(f"{title}{best}\n{_caption(records, tracks, truth)}", fontsize=10)
    tmp = path.with_name(path.name + ".tmp")
    fig.savefig(tmp, format="png")
    os.replace(tmp, path)
    return path
