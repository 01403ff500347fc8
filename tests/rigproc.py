"""Start ``hil rig`` as a separate process and read its ready line (test helper)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class HilProcess:
    """``hil COMMAND ARGS`` in its own process; its first stdout line is a JSON object.
    ``out``: a file for the rest of stdout (the tap's frame lines), else a pipe."""

    def __init__(self, command: str, *args: str, out=None) -> None:  # noqa: ANN001
        self.command = command
        self.args = list(args)
        self.out = out
        self.proc: subprocess.Popen | None = None
        self.info: dict = {}

    def __enter__(self):  # noqa: ANN204
        self.proc = subprocess.Popen([sys.executable, "-m", "tools.cli", self.command,
                                      *self.args], cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        if not line:
            err = self.proc.stderr.read()
            raise RuntimeError(f"hil {self.command} did not start: {err}")
        self.info = json.loads(line)
        return self

    def stderr_text(self) -> str:
        assert self.proc is not None
        return self.proc.stderr.read()

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        assert self.proc is not None
        if self.proc.poll() is None:
            os.kill(self.proc.pid, sig)
        return self.proc.wait(timeout)

    def __exit__(self, *exc) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.stop()
        if self.proc is not None:
            self.proc.stdout.close()
            self.proc.stderr.close()


class RigProcess(HilProcess):
    def __init__(self, *args: str) -> None:
        super().__init__("rig", "--scenario", "default", *args)
