"""Argument helpers shared by the sub-commands."""
from __future__ import annotations

import argparse

import numpy as np


def parse_vector(text: str) -> np.ndarray:
    """'X,Y,Z' -> unit vector; argparse turns the ValueError into a usage error."""
    try:
        values = np.array([float(v) for v in text.split(",")], dtype=float)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z numbers, got {text!r}") from None
    if values.shape != (3,) or not np.all(np.isfinite(values)) or np.linalg.norm(values) < 1e-9:
        raise argparse.ArgumentTypeError(f"expected a non-zero X,Y,Z vector, got {text!r}")
    return values / np.linalg.norm(values)


def add_config_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="YAML", help="YAML file overriding the defaults")
    parser.add_argument("--method", choices=("default", "thesis"), help="override the config's method")
    parser.add_argument("--sensor-height", type=float, metavar="METRES",
                        help="override floor.sensor_height_m: the cloud frame's height above the floor the robot "
                             "stands on, when known (0: unknown)")


def config_from_args(args: argparse.Namespace):
    """The Config of --config, then --method and --sensor-height; ConfigError naming the key."""
    from stair_detector.io.config_file import load_config

    overrides = None if args.sensor_height is None else {"floor": {"sensor_height_m": args.sensor_height}}
    return load_config(args.config, overrides=overrides, method=args.method)
