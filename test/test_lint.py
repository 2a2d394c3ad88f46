"""Static checks: no unused import or variable, no undefined name, no syntax error anywhere."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_pyflakes_clean():
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    if ruff is None:
        pytest.fail("ruff is missing: run `make setup` (it is in the test extras)")
    out = subprocess.run([ruff, "check", "--no-cache", "--select", "F,E9", "src", "test", "bench", "scripts"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
