"""What a master sent to the boards, frame by frame, with wire times; and waits on it.

A ``PortLog`` is fed by the rig (``Rig.listen``) with every byte a board receives and
every byte it sends, each with its wire-completion time on the rig's clock
(``time.monotonic()`` in real time, the virtual clock in memory).  It keeps:

- ``frames``: what the master sent, decoded: ``board1.Command`` on COM1, the request
  byte (``"A"``, ``"V"``...) on COM2, each a ``Seen`` with its first and last byte times;
- ``outside``: bytes that belong to no frame (COM1: stray, bad CHK, partial frames;
  COM2: a byte that is no request of ICD section 3);
- ``replies``: the boards' bytes as they went out (after any injected fault).

``expect`` is the HIL test's wait: the first frame after a moment that matches, within a
budget, judged on the wire times (not on when the waiting thread woke up).  On a miss it
raises ``ExpectTimeout`` with the frames it saw, e.g.::

    no COM1 command with both PWM 0 within 100 ms of 12.402 s; seen 5:
      +  1.2 ms  a5 71 c8 b4 1c  SEQ 7 DIR1 PWM 200/180
      ...
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from protocols import board1, board2, icd
from protocols.events import FrameReceived
from protocols.icd import BAUD

REQUESTS = {board2.REQ_ALL: "A", board2.REQ_HEADING: "H", board2.REQ_POSITION: "P",
            board2.REQ_ZERO: "Z", board2.REQ_VERSION: "V"}
#: how long a live wait goes on past its budget for the rig's reader to catch up (the
#: verdict is on wire times; this only bounds the wait)
LIVE_GRACE_S = 0.25


class ExpectTimeout(AssertionError):
    """A wait's budget ran out; the message lists what was seen instead."""


@dataclass(frozen=True, slots=True)
class Seen:
    """One frame from the master: ``value`` is a ``board1.Command`` (COM1) or the request's
    letter (COM2); ``t_first``/``t`` the wire-completion times of its first and last byte."""

    t_first: float
    t: float
    raw: bytes
    value: Any

    @property
    def command(self) -> board1.Command:
        assert isinstance(self.value, board1.Command)
        return self.value

    def describe(self, t_ref: float | None = None) -> str:
        at = f"{self.t:.3f} s" if t_ref is None else f"{(self.t - t_ref) * 1000:+7.1f} ms"
        v = self.value
        if isinstance(v, board1.Command):
            what = f"SEQ {v.seq}" + "".join(f" {n}" for n in ("DIR1", "DIR2", "BRAKE", "ZERO")
                                             if getattr(v, n.lower()))
            what += f" PWM {v.pwm1}/{v.pwm2}"
        else:
            what = f"'{v}'"
        return f"{at}  {self.raw.hex(' ')}  {what}"


def is_stop(cmd: board1.Command) -> bool:
    """A stop frame: both duties 0, or BRAKE (which ignores them)."""
    return bool(cmd.brake) or (cmd.pwm1 == 0 and cmd.pwm2 == 0)


def drives(cmd: board1.Command) -> bool:
    return not is_stop(cmd)


class PortLog:
    def __init__(self, name: str, now: Callable[[], float] = time.monotonic,
                 baud: int = BAUD) -> None:
        self.name = name  # "com1" | "com2"
        self.path = ""  # the port, once a rig serves it
        self.label = name.upper()
        self.now = now
        self.t_byte = icd.t_byte(baud)
        self.frames: list[Seen] = []
        self.outside: list[tuple[float, bytes, str]] = []
        self.replies: list[tuple[float, bytes]] = []
        self.bytes_in = 0
        self.complete = False  # nothing more will come (a finished virtual run)
        self._deframer = board1.command_deframer() if name == "com1" else None
        self._first: list[float] = []  # COM1: the times of the bytes of a frame in progress
        self._cond = threading.Condition()

    # -- fed by the rig --------------------------------------------------------------------
    def on_rx(self, data: bytes, times: list[float]) -> None:
        self.bytes_in += len(data)
        new: list[Seen] = []
        if self._deframer is None:
            for b, t in zip(data, times, strict=True):
                if b in REQUESTS:
                    new.append(Seen(t, t, bytes([b]), REQUESTS[b]))
                else:
                    self.outside.append((t, bytes([b]), "not a request of ICD 3"))
        else:
            for b, t in zip(data, times, strict=True):
                for ev in self._deframer.feed_byte(b, t):
                    if isinstance(ev, FrameReceived):
                        n = len(ev.raw)
                        new.append(Seen(ev.t - (n - 1) * self.t_byte, ev.t, ev.raw, ev.frame))
                    else:
                        self.outside.append((ev.t, ev.raw, type(ev).__name__))
        if new:
            with self._cond:
                self.frames.extend(new)
                self._cond.notify_all()

    def on_tx(self, data: bytes, times: list[float]) -> None:
        if data:
            self.replies.append((times[-1], bytes(data)))

    # -- read by tests -----------------------------------------------------------------
    def between(self, t0: float, t1: float = float("inf")) -> list[Seen]:
        """Frames whose first byte came in [t0, t1)."""
        return [s for s in list(self.frames) if t0 <= s.t_first < t1]

    def commands(self, t0: float = float("-inf"), t1: float = float("inf")) -> list[Seen]:
        return [s for s in self.between(t0, t1) if isinstance(s.value, board1.Command)]

    def expect(self, match: Callable[[Any], bool], *, within: float,
               after: float | None = None, what: str = "frame") -> Seen:
        """The first frame that starts after ``after`` (default: now) and whose value
        ``match``es, complete within ``within`` seconds of ``after``.  Waits for it on a
        live rig; raises ``ExpectTimeout`` with the frames seen if it is not there."""
        t_from = self.now() if after is None else after
        deadline = t_from + within
        while True:
            with self._cond:
                seen = [s for s in self.frames if s.t_first >= t_from]
                for s in seen:
                    if s.t > deadline:
                        break
                    if match(s.value):
                        return s
                late = bool(seen) and seen[-1].t > deadline
                if late or self.complete or self.now() > deadline + LIVE_GRACE_S:
                    raise ExpectTimeout(self._miss(what, within, t_from, seen))
                self._cond.wait(0.01)

    def _miss(self, what: str, within: float, t_from: float, seen: list[Seen]) -> str:
        upto = [s for s in seen if s.t <= t_from + within]
        head = (f"no {self.label} {what} within {within * 1000:.0f} ms of {t_from:.3f} s; "
                f"seen {len(upto)}")
        lines = [s.describe(t_from) for s in upto]
        if len(lines) > 12:  # the first 8 and the last 4
            lines = [*lines[:8], f"... {len(lines) - 12} more", *lines[-4:]]
        return head + (":\n  " + "\n  ".join(lines) if lines else " (the port was quiet)")
