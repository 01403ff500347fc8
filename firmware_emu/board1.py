"""Board I firmware: PWM bridges and wheel encoders (ICD section 2), sans-I/O.

State machine::

    receiver   Deframer(0xA5, 5 bytes, 5 ms partial timeout); bad CHK or timeout -> CERR
    good cmd   at its completion time t:
                 ZERO  -> both counters zeroed first
                 bridges <- DIR1 DIR2 BRAKE PWM1 PWM2 (in effect at t)
                 latch ENC1 ENC2 at t, reply at t + t_fw with SEQ, WDT, CERR
                 WDT and CERR cleared once reported; watchdog re-armed to t + 100 ms
    watchdog   fires 100 ms after the last good command if the bridges are driving
               (a PWM above 0 without BRAKE): both PWM to 0 (coast), WDT set

ENC1 counts up when motor 1 turns in its DIR1 = 0 sense: the left motor is
mirrored, so ENC1 = -(left wheel counts, robot-forward positive).  ENC2 counts
the right wheel, robot-forward positive.  Both are free-running uint16.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from protocols import board1, icd
from protocols.events import ChecksumFailed, FrameReceived, FrameTimedOut

from .backend import DriveBackend

Output = tuple[bytes, float]


@dataclass
class Board1Stats:
    good: int = 0
    bad_checksum: int = 0
    timed_out: int = 0
    stray_bytes: int = 0
    watchdog_trips: int = 0
    events: list[tuple[float, str]] = field(default_factory=list)


class Board1Core:
    def __init__(self, drive: DriveBackend, t_fw_s: float = icd.FW_LATENCY_BOARD1_S,
                 watchdog_s: float = icd.WATCHDOG_S, watchdog_enabled: bool = True,
                 accept_bad_checksum: bool = False) -> None:
        self.drive = drive
        self.t_fw = t_fw_s
        self.watchdog_s = watchdog_s
        self.watchdog_enabled = watchdog_enabled
        # accept_bad_checksum: a deliberately broken receiver, for the conformance suite's
        # negative controls only
        self.deframer = (board1.command_deframer(check=lambda _raw: True)
                         if accept_bad_checksum else board1.command_deframer())
        self.cerr = False
        self.wdt = False
        self.driving = False
        self.watchdog_at: float | None = None
        self.offset = (0, 0)  # raw counter values at the last ZERO
        self.stats = Board1Stats()
        self.last_command: board1.Command | None = None
        self.last_command_t = float("-inf")

    # -- the sans-I/O interface ---------------------------------------------------------
    def receive(self, data: bytes, times: list[float]) -> list[Output]:
        out: list[Output] = []
        dl, gap = self.next_deadline(), self.deframer.gap_timeout_s
        if (len(data) > 1 and (dl is None or dl > times[-1])
                and (gap is None or times[-1] - times[0] < gap)):
            # nothing falls due while these bytes come in (no watchdog, no partial-frame
            # timeout: they span less than one): one feed, the same events as byte by byte
            for ev in self.deframer.feed(data, times):
                self._event(ev, out)
            return out
        for b, t in zip(data, times, strict=True):
            self._expire(t, out)
            for ev in self.deframer.feed_byte(b, t):
                self._event(ev, out)
        return out

    def acts_on(self, b: int) -> bool:
        """Does byte ``b`` complete something that touches the world?"""
        return self.deframer.completes(b)

    def quiet(self, data: bytes) -> int:
        """How many leading bytes of ``data`` touch nothing (they only extend a frame)."""
        return self.deframer.quiet(data)

    def next_deadline(self) -> float | None:
        a, b = self.deframer.next_deadline(), self.watchdog_at
        if a is None or b is None:
            return b if a is None else a
        return a if a < b else b

    def handle_timer(self, now: float) -> list[Output]:
        out: list[Output] = []
        self._expire(now, out)
        return out

    # -- internals --------------------------------------------------------------------
    def _expire(self, now: float, out: list[Output]) -> None:
        dl = self.next_deadline()
        if dl is None or now < dl:  # nothing due (every byte asks: the usual answer)
            return
        for ev in self.deframer.handle_timer(now):
            self._event(ev, out)
        if self.watchdog_at is not None and now >= self.watchdog_at:
            t = self.watchdog_at
            self.watchdog_at = None
            if self.driving:
                self.drive.set_bridges(t, 0, 0, 0, 0, 0)
                self.driving = False
                self.wdt = True
                self.stats.watchdog_trips += 1
                self.stats.events.append((t, "watchdog"))

    def _raw(self, t: float) -> tuple[int, int]:
        left, right = self.drive.wheel_counts(t)
        return -left, right

    def _event(self, ev: object, out: list[Output]) -> None:
        if isinstance(ev, FrameReceived):
            self._command(ev.frame, ev.t, out)
        elif isinstance(ev, ChecksumFailed):
            self.cerr = True
            self.stats.bad_checksum += 1
        elif isinstance(ev, FrameTimedOut):
            self.cerr = True
            self.stats.timed_out += 1
        else:
            self.stats.stray_bytes += len(ev.raw)  # type: ignore[attr-defined]

    def _command(self, cmd: board1.Command, t: float, out: list[Output]) -> None:
        self.stats.good += 1
        self.last_command = cmd
        self.last_command_t = t
        if cmd.zero:
            self.offset = self._raw(t)
        self.drive.set_bridges(t, cmd.dir1, cmd.dir2, cmd.brake, cmd.pwm1, cmd.pwm2)
        self.driving = not cmd.brake and (cmd.pwm1 > 0 or cmd.pwm2 > 0)
        raw1, raw2 = self._raw(t)
        reply = board1.Reply(seq=cmd.seq, wdt=int(self.wdt), cerr=int(self.cerr),
                             enc1=(raw1 - self.offset[0]) & 0xFFFF,
                             enc2=(raw2 - self.offset[1]) & 0xFFFF)
        self.wdt = False
        self.cerr = False
        if self.watchdog_enabled:
            self.watchdog_at = t + self.watchdog_s
        out.append((reply.encode(), t + self.t_fw))
