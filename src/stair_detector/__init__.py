"""stair_detector: find staircases in laser point clouds and measure them.

The core (`detect`, `config`, `simulate`, `assembler`) needs only numpy and open3d; adapters in
`stair_detector.io` read files, bags and messages; `stair_detector.ros` and `stair_detector.cli`
are the thin glue. Names are imported lazily so that `import stair_detector.<sub>` stays cheap.
"""
__version__ = "0.1.0"

_LAZY = {
    "detect": ("stair_detector.detect", "detect"),
    "DetectionResult": ("stair_detector.result", "DetectionResult"),
    "Staircase": ("stair_detector.result", "Staircase"),
    "Config": ("stair_detector.config", "Config"),
    "ConfigError": ("stair_detector.config", "ConfigError"),
    "config_from_dict": ("stair_detector.config", "config_from_dict"),
    "StairDetectorError": ("stair_detector.errors", "StairDetectorError"),
}

__all__ = sorted(_LAZY) + ["__version__"]


def __getattr__(name):
    if name in _LAZY:
        import importlib
        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'stair_detector' has no attribute {name!r}")
