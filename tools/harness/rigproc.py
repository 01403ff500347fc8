"""Start ``hil rig`` as a child process and read its ready line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from protocols.errors import HilError

ROOT = Path(__file__).resolve().parents[1]


class RigError(HilError):
    """The rig could not be started (its own one-line error is the message)."""


class RigChild:
    """``hil rig ARGS`` in a child process of this same code, in the caller's folder (paths
    in ARGS mean what they mean to the caller); ``info`` is its ready line, and
    ``stderr_text`` what it said, once it has ended."""

    def __init__(self, *args: str) -> None:
        self.args = list(args)
        self.proc: subprocess.Popen | None = None
        self.info: dict = {}
        self.stderr_text = ""

    def __enter__(self) -> RigChild:
        path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
        self.proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "rig", *self.args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env={**os.environ, "PYTHONPATH": path})
        line = self.proc.stdout.readline() if self.proc.stdout else ""
        if not line:
            err = self.proc.stderr.read().strip() if self.proc.stderr else ""
            raise RigError(f"the rig did not start: {err.splitlines()[-1] if err else '?'}")
        self.info = json.loads(line)
        return self

    def cpu_seconds(self) -> float:
        assert self.proc is not None
        with open(f"/proc/{self.proc.pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def __exit__(self, *exc: object) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        if self.proc.stderr:
            self.stderr_text = self.proc.stderr.read()
        for s in (self.proc.stdout, self.proc.stderr):
            if s:
                s.close()
