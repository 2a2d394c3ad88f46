"""`stair-detector` and `python -m stair_detector`: one CLI, one module per sub-command.

Each sub-command module in this package has `add_parser(subparsers)` and `run(args) -> int`.
Errors the user can fix (`StairDetectorError`) become one line on stderr and exit 2.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

from stair_detector import __version__
from stair_detector.errors import StairDetectorError

COMMANDS = ("detect", "simulate", "analyze", "config", "demo")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="stair-detector", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging on stderr")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        module = importlib.import_module(f"stair_detector.cli.{name}_cmd")
        module.add_parser(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        return int(args.run(args) or 0)
    except StairDetectorError as exc:
        print(f"stair-detector: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("stair-detector: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:  # never a traceback at the user unless asked for
        if args.verbose:
            raise
        print(f"stair-detector: internal error: {type(exc).__name__}: {exc} (run with -v for the traceback)",
              file=sys.stderr)
        return 1
