"""Typed configuration: defaults live here in code; YAML files and rosparam dicts only override.

Every leaf field carries its unit in its name and its allowed range in the field metadata, so a
bad value is refused with the key, the value and what is allowed, before anything runs.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from .errors import StairDetectorError


class ConfigError(StairDetectorError):
    """A configuration key is unknown, of the wrong type or out of range."""


MAX_SENSOR_HEIGHT_M = 10.0  # floor.sensor_height_m's bound: no robot carries its sensor higher


def sensor_height_from_translation(z_m: float) -> float | None:
    """floor.sensor_height_m from tf's translation cloud frame -> floor frame (the cloud frame's
    origin in the floor frame): its z, or None when no sensor could be mounted there. 0, which
    the key takes for "unknown", is refused too: from tf it would put the sensor on the floor."""
    z_m = float(z_m)
    return z_m if math.isfinite(z_m) and 0.0 < z_m <= MAX_SENSOR_HEIGHT_M else None


def with_sensor_height(config: "Config", height_m: float) -> "Config":
    """`config` with floor.sensor_height_m set to a height from tf (sensor_height_from_translation's)."""
    return dataclasses.replace(config, floor=dataclasses.replace(config.floor, sensor_height_m=float(height_m)))


def _num(default, lo=None, hi=None, doc=""):
    return field(default=default, metadata={"min": lo, "max": hi, "doc": doc})


def _choice(default, choices, doc=""):
    return field(default=default, metadata={"choices": tuple(choices), "doc": doc})


@dataclass
class PreprocessConfig:
    min_range_m: float = _num(0.3, 0.0, 100.0, "points closer to the sensor are dropped (robot body)")
    max_range_m: float = _num(12.0, 0.1, 1000.0, "points farther from the sensor are dropped")
    voxel_leaf_m: float = _num(0.02, 0.0, 1.0, "voxel grid leaf; 0 disables down-sampling")
    normal_radius_m: float = _num(0.12, 0.01, 2.0, "neighbourhood radius for surface normals")
    normal_max_nn: int = _num(12, 3, 200, "at most this many neighbours for a normal")


@dataclass
class FloorConfig:
    ransac_iterations: int = _num(200, 1, 100000, "RANSAC iterations for the floor plane (its points are pre-selected by height; the thesis ran 1000 on the whole cloud)")
    ransac_distance_m: float = _num(0.02, 0.001, 0.5, "RANSAC inlier distance for the floor plane")
    horizontal_tolerance_deg: float = _num(12.0, 1.0, 45.0, "a surface is horizontal within this angle of up")
    max_sensor_tilt_deg: float = _num(45.0, 0.0, 180.0,
                                      "when up is estimated, prefer the candidate within this angle of the frame's +z; "
                                      "90 or more: any orientation (camera frames), up's sign putting the surfaces "
                                      "below the sensor")
    min_points: int = _num(30, 3, 10**7, "a floor needs at least this many points")
    sensor_height_m: float = _num(0.0, 0.0, MAX_SENSOR_HEIGHT_M,
                                  "height of the cloud frame's origin above the floor the robot stands on, along up, "
                                  "when known (a fixed mount: the tf from base_footprint); the floor is then taken "
                                  "there even when none of it is in view. 0: unknown, the floor is the level seen "
                                  "nearest the sensor. Not used while the robot is tilted by slope_min_deg or more")


@dataclass
class StairsConfig:
    rise_min_m: float = _num(0.08, 0.01, 1.0, "smallest accepted step rise")
    rise_max_m: float = _num(0.25, 0.01, 1.0, "largest accepted step rise")
    run_min_m: float = _num(0.18, 0.01, 2.0, "smallest accepted tread depth (run)")
    run_max_m: float = _num(0.45, 0.01, 2.0, "largest accepted tread depth (run)")
    slope_min_deg: float = _num(15.0, 0.0, 90.0, "smallest accepted flight slope atan(rise/run)")
    slope_max_deg: float = _num(50.0, 0.0, 90.0, "largest accepted flight slope")
    min_steps: int = _num(2, 1, 100, "fewer visible steps than this is not a staircase (a curb is one)")
    min_width_m: float = _num(0.5, 0.0, 10.0, "narrower flights are rejected (building codes ask 0.8 m and more)")
    max_height_m: float = _num(4.0, 0.1, 50.0, "stair points are searched up to this height above the floor")
    vertical_tolerance_deg: float = _num(20.0, 1.0, 45.0, "a surface is vertical (a riser) within this angle")
    level_tolerance_m: float = _num(0.03, 0.002, 0.2, "points within this height of a tread level belong to it")
    min_step_points: int = _num(8, 1, 10**6, "a step is seen when its tread and riser hold this many points")
    max_rise_deviation_m: float = _num(0.04, 0.001, 0.5, "each step's rise may differ from the mean by this much")
    max_run_deviation_m: float = _num(0.10, 0.001, 1.0, "each step's run may differ from the mean by this much; two "
                                      "runs about one nosing measured off, by 1.5 times this if they sum to two runs")
    min_confidence: float = _num(0.3, 0.0, 1.0, "flights fitted with less confidence are not reported")


@dataclass
class RailingConfig:
    enabled: bool = field(default=True, metadata={"doc": "search for railings beside each flight"})
    height_min_m: float = _num(0.6, 0.0, 3.0, "lowest rail height above the nosing line")
    height_max_m: float = _num(1.2, 0.0, 3.0, "highest rail height above the nosing line")
    side_margin_m: float = _num(0.30, 0.0, 2.0, "search this far outside each edge (thesis: width/2 + 0.25)")
    side_inset_m: float = _num(0.10, 0.0, 2.0, "and this far inside each edge")
    min_points: int = _num(10, 1, 10**7, "a railing needs this many returns (posts and rail together)")
    min_length_fraction: float = _num(0.4, 0.0, 1.0,
                                      "a railing runs along at least this fraction of the flight's length")
    min_length_m: float = _num(0.35, 0.0, 10.0, "or along this length, when shorter (a long flight is seen in part)")
    post_min_height_m: float = _num(0.2, 0.0, 3.0, "without a rail in sight, two posts rising this much make a railing "
                                    "(or one seen well)")
    max_wall_fraction: float = _num(0.3, 0.0, 1.0,
                                    "more returns than this fraction above rail height means a wall, not a rail")


@dataclass
class ThesisConfig:
    """The thesis's Zavrsni.cpp / Ograda.cpp parameters, used by `method: thesis` only."""
    voxel_leaf_m: float = _num(0.01, 0.0, 1.0, "VoxelGrid leaf")
    floor_z_min_m: float = _num(-5.0, -100.0, 100.0, "PassThrough on z for the floor: lower limit")
    floor_z_max_m: float = _num(-0.5, -100.0, 100.0, "PassThrough on z for the floor: upper limit")
    ransac_iterations: int = _num(1000, 1, 100000, "RANSAC iterations for planes")
    ransac_distance_m: float = _num(0.01, 0.001, 1.0, "RANSAC distance for planes")
    remaining_fraction: float = _num(0.3, 0.0, 1.0, "segment planes while this fraction of the cloud remains")
    plane_angle_min_deg: float = _num(15.0, 0.0, 90.0, "a stair plane is at least this steep")
    plane_angle_max_deg: float = _num(45.0, 0.0, 90.0, "and at most this steep")
    sor_mean_k: int = _num(50, 1, 1000, "StatisticalOutlierRemoval meanK")
    sor_stddev: float = _num(1.0, 0.0, 100.0, "StatisticalOutlierRemoval stddev multiplier")
    line_eps_deg: float = _num(10.0, 0.0, 90.0, "PARALLEL_LINE angle tolerance to the z axis")
    line_distance_m: float = _num(0.01, 0.001, 1.0, "PARALLEL_LINE RANSAC distance")
    max_planes: int = _num(50, 1, 10000, "safety bound on the plane loop (the thesis had none)")
    railing_y_min_m: float = _num(-1.0, -100.0, 100.0, "railing box: y lower limit (Ograda.cpp)")
    railing_y_max_m: float = _num(-0.25, -100.0, 100.0, "railing box: y upper limit")
    railing_x_min_m: float = _num(0.0, -1000.0, 1000.0, "railing box: x lower limit")
    railing_x_max_m: float = _num(100.0, -1000.0, 1000.0, "railing box: x upper limit")
    railing_plane_iterations: int = _num(100, 1, 100000, "RANSAC iterations for plane removal")
    railing_plane_distance_m: float = _num(0.05, 0.001, 1.0, "RANSAC distance for plane removal")
    railing_cluster_tolerance_m: float = _num(1.0, 0.01, 10.0, "Euclidean cluster tolerance")
    railing_cluster_min_points: int = _num(100, 1, 10**7, "smallest railing cluster")
    railing_cluster_max_points: int = _num(25000, 1, 10**8, "largest railing cluster")


@dataclass
class Config:
    method: str = _choice("default", ("default", "thesis"),
                          "default: this package's detector; thesis: the 2016 thesis pipeline")
    min_points: int = _num(100, 1, 10**9, "a cloud with fewer finite points is refused as near-empty")
    seed: int = _num(0, 0, 2**32 - 1, "seed of every random choice (RANSAC)")
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    floor: FloorConfig = field(default_factory=FloorConfig)
    stairs: StairsConfig = field(default_factory=StairsConfig)
    railing: RailingConfig = field(default_factory=RailingConfig)
    thesis: ThesisConfig = field(default_factory=ThesisConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _check_leaf(key: str, f: dataclasses.Field, value: Any) -> Any:
    meta = f.metadata
    if "choices" in meta:
        if not isinstance(value, str) or value not in meta["choices"]:
            raise ConfigError(f"{key}: {value!r} is not allowed; choose one of {', '.join(meta['choices'])}")
        return value
    if f.type in ("bool", bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: {value!r} is not allowed; expected true or false")
        return value
    if f.type in ("int", int):
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ConfigError(f"{key}: {value!r} is not allowed; expected an integer")
    elif f.type in ("float", float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: {value!r} is not allowed; expected a number")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{key}: {value!r} is not allowed; expected a finite number")
    lo, hi = meta.get("min"), meta.get("max")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(f"{key}: {value!r} is out of range; allowed {lo} to {hi}")
    return value


def _apply(obj: Any, overrides: Mapping[str, Any], prefix: str) -> None:
    if not isinstance(overrides, Mapping):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'}: expected a mapping of keys, got {overrides!r}")
    fields = {f.name: f for f in dataclasses.fields(obj)}
    for name, value in overrides.items():
        key = f"{prefix}{name}"
        if name not in fields:
            raise ConfigError(f"{key}: unknown key; allowed keys here: {', '.join(sorted(fields))}")
        current = getattr(obj, name)
        if dataclasses.is_dataclass(current):
            _apply(current, value, key + ".")
        else:
            setattr(obj, name, _check_leaf(key, fields[name], value))


def _check_consistency(cfg: Config) -> None:
    pairs = [
        ("stairs.rise_min_m", cfg.stairs.rise_min_m, "stairs.rise_max_m", cfg.stairs.rise_max_m),
        ("stairs.run_min_m", cfg.stairs.run_min_m, "stairs.run_max_m", cfg.stairs.run_max_m),
        ("stairs.slope_min_deg", cfg.stairs.slope_min_deg, "stairs.slope_max_deg", cfg.stairs.slope_max_deg),
        ("railing.height_min_m", cfg.railing.height_min_m, "railing.height_max_m", cfg.railing.height_max_m),
        ("preprocess.min_range_m", cfg.preprocess.min_range_m, "preprocess.max_range_m", cfg.preprocess.max_range_m),
        ("thesis.floor_z_min_m", cfg.thesis.floor_z_min_m, "thesis.floor_z_max_m", cfg.thesis.floor_z_max_m),
    ]
    for lo_key, lo, hi_key, hi in pairs:
        if lo > hi:
            raise ConfigError(f"{lo_key}: {lo!r} is larger than {hi_key} ({hi!r}); allowed: {lo_key} <= {hi_key}")


def config_from_dict(overrides: Mapping[str, Any] | None = None, base: Config | None = None) -> Config:
    """Defaults (or `base`), overridden by a nested mapping such as a parsed YAML file."""
    cfg = Config()
    if base is not None:  # copied field by field, so the caller's base is never modified
        _apply(cfg, base.to_dict(), "")
    if overrides:
        _apply(cfg, overrides, "")
    _check_consistency(cfg)
    return cfg


def describe() -> list[tuple[str, Any, str]]:
    """(dotted key, default, doc) for every leaf, for documentation and `config --dump`."""
    rows = []

    def walk(obj, prefix):
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                walk(value, f"{prefix}{f.name}.")
            else:
                rows.append((f"{prefix}{f.name}", value, f.metadata.get("doc", "")))

    walk(Config(), "")
    return rows
