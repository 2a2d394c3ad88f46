"""YAML (and rosparam dicts) -> `Config`. The defaults stay in `stair_detector.config`."""
from __future__ import annotations

import os
from typing import Any, Mapping, Optional

import yaml

from stair_detector.config import Config, ConfigError, config_from_dict, describe


def load_config(path: Optional[str] = None, overrides: Optional[Mapping[str, Any]] = None,
                method: Optional[str] = None) -> Config:
    """Defaults, then the YAML file at `path`, then `overrides` (e.g. a rosparam dict), then `method`."""
    cfg = Config()
    if path:
        if not os.path.isfile(path):
            raise ConfigError(f"{path}: no such config file")
        try:
            with open(path, encoding="utf-8") as fh:
                data = yaml.safe_load(fh)
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
        if data is not None:
            try:
                cfg = config_from_dict(data, base=cfg)
            except ConfigError as exc:
                raise ConfigError(f"{path}: {exc}") from None
    if overrides:
        cfg = config_from_dict(overrides, base=cfg)
    if method:
        cfg = config_from_dict({"method": method}, base=cfg)
    return cfg


def dump_config(cfg: Config) -> str:
    """The configuration as commented YAML that `load_config` reads back."""
    docs = {key: doc for key, _, doc in describe()}
    lines = ["# stair_detector effective configuration (metres, degrees)"]

    def walk(data: Mapping[str, Any], prefix: str, indent: str) -> None:
        for key, value in data.items():
            dotted = f"{prefix}{key}"
            if isinstance(value, dict):
                lines.append(f"{indent}{key}:")
                walk(value, dotted + ".", indent + "  ")
            else:
                text = yaml.safe_dump(value, default_flow_style=True).strip()
                if text.endswith("\n...") or text.endswith("..."):
                    text = text.split("\n")[0]
                doc = docs.get(dotted, "")
                lines.append(f"{indent}{key}: {text}" + (f"  # {doc}" if doc else ""))

    walk(cfg.to_dict(), "", "")
    return "\n".join(lines) + "\n"
