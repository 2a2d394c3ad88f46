"""The stdin/stdout protocol of the test probes (node_probe.py, assembler_probe.py).

A probe reads one JSON command per line ({"cmd": name, ...}) and writes one answer per command,
a stdout line starting with "PROBE " (anything else on stdout is rospy chatter). processes.Probe
is the client side.
"""
from __future__ import annotations

import json
import sys
import threading
from typing import Callable

_out_lock = threading.Lock()


def answer(obj) -> None:
    with _out_lock:
        sys.stdout.write("PROBE " + json.dumps(obj) + "\n")
        sys.stdout.flush()


def serve(command: Callable[[str, dict], dict]) -> None:
    """Answer "ready", then command(name, arguments) for every line until "quit" or end of input."""
    answer({"ok": True, "ready": True})
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            cmd = json.loads(line)
            name = cmd.pop("cmd")
            if name == "quit":
                answer({"ok": True})
                break
            answer(command(name, cmd))
        except Exception as exc:  # a broken command must not hang the test: answer with the error
            answer({"ok": False, "error": f"{type(exc).__name__}: {exc}"})
