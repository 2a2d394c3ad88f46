"""Subprocesses of the ROS tests: roslaunch and the probe scripts that publish and listen for them."""
from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
from pathlib import Path


class Proc:
    """A subprocess in its own session whose output goes to a log file (stopped with SIGINT)."""

    def __init__(self, args, log: Path, stdin=None):
        self.log_path = log
        self._log = open(log, "w")
        self.proc = subprocess.Popen(args, stdin=stdin, stdout=subprocess.PIPE if stdin else self._log,
                                     stderr=self._log, start_new_session=True, text=True, env=dict(os.environ))

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def descendants(self) -> list:
        """PIDs of every process below ours (roslaunch starts its nodes in their own sessions)."""
        children: dict = {}
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                try:
                    with open(f"/proc/{entry}/stat") as fh:
                        ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
                except (OSError, IndexError, ValueError):
                    continue
                children.setdefault(ppid, []).append(int(entry))
        found, todo = [], [self.proc.pid]
        while todo:
            for child in children.get(todo.pop(), []):
                found.append(child)
                todo.append(child)
        return found

    def stop(self, timeout_s: float = 25.0) -> None:
        """SIGINT (roslaunch then stops its nodes, escalating itself), then SIGKILL what is left."""
        if self.proc.poll() is None:
            below = self.descendants()
            try:
                os.killpg(self.proc.pid, signal.SIGINT)
                self.proc.wait(timeout=timeout_s)
            except (subprocess.TimeoutExpired, ProcessLookupError):
                try:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                self.proc.wait()
            for pid in below:  # e.g. a rosbag play still waiting for subscribers ignores SIGINT
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        self._log.close()


class Probe(Proc):
    """Client of a probe script: one JSON command per line, one 'PROBE {json}' answer per command."""

    def __init__(self, script: Path, args, log: Path):
        super().__init__([sys.executable, str(script), *args], log, stdin=subprocess.PIPE)
        self.answers: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        ready = self._next(60.0)
        assert ready.get("ready"), f"probe did not start: {ready}\n{self.output()}"

    def _read(self) -> None:
        for line in self.proc.stdout:
            if line.startswith("PROBE "):
                self.answers.put(json.loads(line[6:]))
        self.answers.put({"ok": False, "error": "probe exited"})

    def _next(self, timeout_s: float) -> dict:
        try:
            return self.answers.get(timeout=timeout_s)
        except queue.Empty:
            return {"ok": False, "error": f"no answer from the probe in {timeout_s} s"}

    def __call__(self, cmd: str, **kwargs) -> dict:
        timeout_s = float(kwargs.get("timeout", 30.0)) + 15.0
        self.proc.stdin.write(json.dumps(dict(cmd=cmd, **kwargs)) + "\n")
        self.proc.stdin.flush()
        return self._next(timeout_s)

    def stop(self, timeout_s: float = 10.0) -> None:
        if self.proc.poll() is None:
            try:
                self("quit", timeout=1.0)
                self.proc.wait(timeout=timeout_s)
            except (OSError, subprocess.TimeoutExpired):
                pass
        super().stop(timeout_s)
