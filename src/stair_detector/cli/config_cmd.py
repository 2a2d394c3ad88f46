"""`stair-detector config --dump`: the effective configuration as YAML."""
from __future__ import annotations

import sys

from stair_detector.cli.common import add_config_argument, config_from_args
from stair_detector.io.config_file import dump_config


def add_parser(sub) -> None:
    p = sub.add_parser("config", help="print the effective configuration")
    add_config_argument(p)
    p.add_argument("--dump", action="store_true", help="print the configuration as YAML (the default action)")
    p.set_defaults(run=run)


def run(args) -> int:
    cfg = config_from_args(args)
    sys.stdout.write(dump_config(cfg))
    return 0
