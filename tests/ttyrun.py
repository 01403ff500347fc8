"""A command under a pseudo-terminal of its own, as a user's terminal runs it: the child is
the session leader and the foreground process group, so a ^C written to the terminal is
the SIGINT the line discipline sends the whole group, as a keypress would."""

from __future__ import annotations

import os
import pty
import select
import signal
import time
from collections.abc import Callable, Sequence

from protocols.link.spawn import child_env


class TtyRun:
    def __init__(self, argv: Sequence[str], cwd: str | None = None) -> None:
        env = child_env({"TERM": "xterm", "COLUMNS": "120", "LINES": "40"})
        pid, fd = pty.fork()
        if pid == 0:  # the child: its stdin, stdout and stderr are the terminal
            try:
                # a foreground job, as a shell starts one: SIGINT as the default, even where
                # this test runs in the background (which ignores it, and a Python started
                # with SIGINT ignored keeps ignoring it)
                signal.signal(signal.SIGINT, signal.SIG_DFL)
                if cwd:
                    os.chdir(cwd)
                os.execvpe(argv[0], list(argv), env)
            finally:
                os._exit(127)
        self.pid, self.fd = pid, fd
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
            pid, st = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.status = os.waitstatus_to_exitcode(st)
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
            os.kill(self.pid, 9)
            os.waitpid(self.pid, 0)
        os.close(self.fd)
