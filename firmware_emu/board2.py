"""Board II firmware: vector compass and position sensor (ICD section 3), sans-I/O.

Every byte received is a request, handled at its completion time t; the
reply starts at t + t_fw (or when the previous reply has ended)::

    'A' -> C1 HDG X Y STAT     'H' -> C2 HDG STAT     'P' -> C3 X Y STAT
    'Z' -> zero X, Y at t; C4 STAT                     'V' -> C5 01 00
    any other byte -> CF BYTE (NAK)

HDG holds the last good value while HDG_INVALID is set (the simulator keeps
it); X and Y are free-running int16 counts from the last zero, frozen while
POS_LOST is set.
"""

from __future__ import annotations

from dataclasses import dataclass

from protocols import board2, icd
from protocols.board2 import ReplyKind
from protocols.numeric import int16

from .backend import SensorBackend

Output = tuple[bytes, float]


@dataclass
class Board2Stats:
    requests: int = 0
    naks: int = 0


class Board2Core:
    def __init__(self, sensors: SensorBackend, t_fw_s: float = icd.FW_LATENCY_BOARD2_S,
                 version: tuple[int, int] = icd.BOARD2_VERSION) -> None:
        self.sensors = sensors
        self.t_fw = t_fw_s
        self.version = version
        self.zero = (0, 0)
        self.stats = Board2Stats()

    def receive(self, data: bytes, times: list[float]) -> list[Output]:
        return [self._request(b, t) for b, t in zip(data, times, strict=True)]

    def acts_on(self, b: int) -> bool:
        return True

    def quiet(self, data: bytes) -> int:
        return 0  # every byte is a request

    def next_deadline(self) -> float | None:
        return None

    def handle_timer(self, now: float) -> list[Output]:
        return []

    def _xy(self, t: float) -> tuple[int, int, bool]:
        x, y, lost = self.sensors.position_counts(t)
        return int16(x - self.zero[0]), int16(y - self.zero[1]), lost

    def _request(self, b: int, t: float) -> Output:
        self.stats.requests += 1
        if b == board2.REQ_ALL:
            hdg, bad = self.sensors.compass(t)
            x, y, lost = self._xy(t)
            r = board2.Reply(ReplyKind.ALL, hdg=hdg, x=x, y=y, hdg_invalid=int(bad),
                             pos_lost=int(lost))
        elif b == board2.REQ_HEADING:
            hdg, bad = self.sensors.compass(t)
            _, _, lost = self._xy(t)
            r = board2.Reply(ReplyKind.HEADING, hdg=hdg, hdg_invalid=int(bad), pos_lost=int(lost))
        elif b == board2.REQ_POSITION:
            _, bad = self.sensors.compass(t)
            x, y, lost = self._xy(t)
            r = board2.Reply(ReplyKind.POSITION, x=x, y=y, hdg_invalid=int(bad), pos_lost=int(lost))
        elif b == board2.REQ_ZERO:
            x, y, lost = self.sensors.position_counts(t)
            _, bad = self.sensors.compass(t)
            self.zero = (x, y)
            r = board2.Reply(ReplyKind.ZEROED, hdg_invalid=int(bad), pos_lost=int(lost))
        elif b == board2.REQ_VERSION:
            r = board2.Reply(ReplyKind.VERSION, major=self.version[0], minor=self.version[1])
        else:
            self.stats.naks += 1
            r = board2.Reply(ReplyKind.NAK, byte=b)
        return r.encode(), t + self.t_fw
