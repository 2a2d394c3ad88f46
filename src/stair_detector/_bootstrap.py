"""Make `scripts/*` run under an interpreter that has rospy, numpy and open3d.

`#!/usr/bin/env python3` picks whatever `python3` is first on PATH - often a pyenv or system
Python without rospy (Debian's rospy lives in /usr/lib/python3/dist-packages; open3d lives in the
project's venv). `ensure_runtime()` tries the imports and, when one fails, re-executes the script
with the first interpreter that exists among

1. ``$VIRTUAL_ENV/bin/python``   (an activated venv)
2. ``<repo>/.venv/bin/python``   (repo: the `repo` argument, else two levels above the script's
   real path, as for <repo>/scripts/NAME)
3. ``/usr/bin/python3``          (Debian's Python: rospy, maybe not open3d)

skipping the current interpreter and those already tried. The interpreters tried are carried in
the environment variable ``STAIR_DETECTOR_BOOTSTRAP_TRIED`` (removed again once the imports work),
so a chain of re-execs always ends; when none works it prints one line naming the missing module
and exits 1.

Usage, in a script (stdlib only until `ensure_runtime` returns)::

    import os, sys
    _src = os.path.join(os.path.dirname(os.path.dirname(os.path.realpath(__file__))), "src")
    if os.path.isdir(_src):
        sys.path.insert(0, _src)
    from stair_detector._bootstrap import ensure_runtime
    ensure_runtime()                       # or ensure_runtime(("rospy", "numpy"))
    from stair_detector.ros.detector_node import main
    sys.exit(main())

This module imports only the standard library: it must load under any Python 3.
"""
from __future__ import annotations

import importlib
import os
import sys
from typing import Iterable, List, Optional, Sequence

__all__ = ["ensure_runtime", "candidate_interpreters", "missing_modules", "TRIED_ENV"]

TRIED_ENV = "STAIR_DETECTOR_BOOTSTRAP_TRIED"


def missing_modules(modules: Iterable[str]) -> List[str]:
    """The names among `modules` that cannot be imported here, each as 'name (reason)'."""
    missing = []
    for name in modules:
        try:
            importlib.import_module(name)
        except Exception as exc:  # ImportError, but also a broken extension module (OSError...)
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            missing.append(f"{name} ({reason})")
    return missing


def candidate_interpreters(script: Optional[str] = None, repo: Optional[str] = None) -> List[str]:
    """Existing interpreters to try, best first: $VIRTUAL_ENV, <repo>/.venv, /usr/bin/python3.

    `repo` defaults to two levels above the real path of `script` (default sys.argv[0]).
    """
    script = script or (sys.argv[0] if sys.argv and sys.argv[0] else "")
    found = []
    venv = os.environ.get("VIRTUAL_ENV")
    if venv:
        found.append(os.path.join(venv, "bin", "python"))
    if repo is None and script:
        repo = os.path.dirname(os.path.dirname(os.path.realpath(script)))
    if repo:
        found.append(os.path.join(repo, ".venv", "bin", "python"))
    found.append("/usr/bin/python3")
    result = []
    for path in found:
        # abspath, not realpath: a venv's python is a symlink to the system one, yet a different
        # environment (its pyvenv.cfg decides the site-packages).
        path = os.path.abspath(path)
        if path not in result and os.path.isfile(path) and os.access(path, os.X_OK):
            result.append(path)
    return result


def ensure_runtime(modules: Sequence[str] = ("rospy", "numpy", "open3d"), script: Optional[str] = None,
                   repo: Optional[str] = None) -> None:
    """Return when every module in `modules` imports; else re-exec the script or exit 1.

    `script` (default sys.argv[0]) is what is re-executed; `repo` (default: two levels above the
    script's real path, right for <repo>/scripts/NAME) is where `.venv` is looked for. Re-exec keeps
    sys.argv[1:] (so ROS remappings such as `__name:=x` survive) and the environment, plus the
    list of interpreters already tried.
    """
    missing = missing_modules(modules)
    if not missing:
        # Children of this process (roslaunch, other scripts) start their own search afresh.
        os.environ.pop(TRIED_ENV, None)
        return
    script = os.path.abspath(script or sys.argv[0])
    here = os.path.abspath(sys.executable) if sys.executable else ""
    tried = [p for p in os.environ.get(TRIED_ENV, "").split(os.pathsep) if p]
    if here and here not in tried:
        tried.append(here)
    for python in candidate_interpreters(script, repo):
        if python in tried:
            continue
        env = dict(os.environ)
        env[TRIED_ENV] = os.pathsep.join(tried + [python])
        try:
            sys.stdout.flush()
            sys.stderr.flush()
            os.execve(python, [python, script] + sys.argv[1:], env)
        except OSError:  # not executable after all: try the next one
            tried.append(python)
    name = os.path.basename(script) or "stair_detector"
    print(f"{name}: cannot import {', '.join(missing)} with {here or 'this Python'} "
          f"(also tried: {', '.join(t for t in tried if t != here) or 'nothing else'}); "
          f"activate the project's venv (source <repo>/.venv/bin/activate) or run `make setup`",
          file=sys.stderr)
    sys.exit(1)
