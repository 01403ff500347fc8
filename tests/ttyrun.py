"""A command under a pseudo-terminal of its own, as a user's terminal runs it: the child is
the session leader and the foreground process group, so a ^C written to the terminal is
the SIGINT the line discipline sends the whole group, as a keypress would."""

from __future__ import annotations

import os
import select
import subprocess
import sys
import time
from collections.abc import Callable, Sequence

from protocols.link.spawn import child_env

#: run in the child, a session leader of its own: take the terminal on stdin as the
#: controlling one (its group is then the foreground group), SIGINT as the default (a
#: foreground job, as a shell starts one, even where this test runs in the background,
#: which ignores it), then become the command.  A launcher instead of pty.fork(): a
#: fork in a process with threads may deadlock the child (Python 3.12 warns of it)
LAUNCH = ("import fcntl, os, signal, sys, termios\n"
          "fcntl.ioctl(0, termios.TIOCSCTTY, 0)\n"
          "signal.signal(signal.SIGINT, signal.SIG_DFL)\n"
          "os.execvp(sys.argv[1], sys.argv[1:])\n")


class TtyRun:
    def __init__(self, argv: Sequence[str], cwd: str | None = None) -> None:
        env = child_env({"TERM": "xterm", "COLUMNS": "120", "LINES": "40"})
        fd, tty = os.openpty()
        try:
            self.proc = subprocess.Popen([sys.executable, "-c", LAUNCH, *argv], cwd=cwd,
                                         env=env, stdin=tty, stdout=tty, stderr=tty,
                                         start_new_session=True, close_fds=True)
        finally:
            os.close(tty)
        self.pid, self.fd = self.proc.pid, fd
        self.output = bytearray()
        self.status: int | None = None

    def pump(self, timeout: float = 0.05) -> None:
        """Read whatever the terminal shows (a child whose terminal fills up would block)."""
        r, _, _ = select.select([self.fd], [], [], timeout)
        if r:
            try:
                data = os.read(self.fd, 65536)
            except OSError:  # EIO: the child closed its side
                data = b""
            self.output += data

    def wait_for(self, cond: Callable[[], bool], timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return
            self.pump()
            if self.poll() is not None:
                raise AssertionError(f"the command ended ({self.status}) before {what}:\n"
                                     f"{self.text()}")
        raise AssertionError(f"no {what} within {timeout:g} s:\n{self.text()}")

    def type(self, data: bytes) -> float:
        """Type ``data``; the time.monotonic() of the keypress."""
        t = time.monotonic()
        os.write(self.fd, data)
        return t

    def poll(self) -> int | None:
        if self.status is None:
            self.status = self.proc.poll()
        return self.status

    def wait(self, timeout: float) -> int:
        end = time.monotonic() + timeout
        while self.poll() is None:
            if time.monotonic() > end:
                os.kill(self.pid, 9)
                raise AssertionError(f"still running {timeout:g} s on:\n{self.text()}")
            self.pump()
        for _ in range(20):
            self.pump(0.01)
        return self.status  # type: ignore[return-value]

    def text(self) -> str:
        return self.output.decode(errors="replace")

    def close(self) -> None:
        if self.poll() is None:
            self.proc.kill()
            self.proc.wait()
        os.close(self.fd)
