"""Replay: a capture's board side played back to a master, at the recorded timing.

Each port's capture is cut into exchanges: a request of the master (a board I
command, a board II request byte) and what the board sent after it, each packet
with its offset from the request's completion.  The replay answers the live
master's k-th request with the k-th exchange's packets at the same offsets,
through the wire model (never faster than the wire).  A recorded timeout
(nothing sent) is replayed as silence; garbage and corrupted frames are replayed
byte for byte.  A live request that differs from the recorded one is counted
and reported (the first few), and the recorded answer still goes out: the
point is to feed the master what the field saw.

CAN logs (.log candump, .asc) replay through python-can's own readers
(``replay_can``): every frame not sent by the PC104 goes onto the bus at its
recorded time.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from protocols.errors import LinkError
from protocols.link import Clock
from protocols.link.wire import WirePort
from protocols.pcapng import (
    FRAME_BAD,
    FRAME_OK,
    PORTS,
    REQUEST,
    TO_BOARD,
    TO_PC104,
    Capture,
    Packet,
    Segmenter,
)

REQUEST_KINDS = (FRAME_OK, FRAME_BAD, REQUEST)


@dataclass
class Exchange:
    request: bytes
    answers: list[tuple[float, bytes]]  # (offset of the last byte after the request, bytes)


def exchanges(capture: Capture, port: str) -> list[Exchange]:
    """The port's exchanges in order; board packets before the first request are dropped."""
    pn = PORTS[port]
    reqs = sorted((p for p in capture.packets if p.port == pn and p.direction == TO_BOARD
                   and p.kind in REQUEST_KINDS), key=lambda p: p.t)
    answers = sorted((p for p in capture.packets if p.port == pn and p.direction == TO_PC104),
                     key=lambda p: p.t)
    out = [Exchange(r.data, []) for r in reqs]
    k = -1
    for a in answers:
        while k + 1 < len(reqs) and reqs[k + 1].t <= a.t:
            k += 1
        if k >= 0:
            out[k].answers.append((a.t - reqs[k].t, a.data))
    return out


@dataclass
class ReplayStats:
    served: int = 0
    mismatched: int = 0
    beyond: int = 0  # requests after the capture ran out
    first_mismatches: list[str] = field(default_factory=list)


class ReplayRunner:
    """Plays one port's exchanges to whoever talks to ``wire``."""

    def __init__(self, name: str, recorded: list[Exchange], wire: WirePort,
                 clock: Clock | None = None, log: Callable[[str], None] = lambda _m: None
                 ) -> None:
        self.name = name
        self.recorded = recorded
        self.wire = wire
        self.clock = clock or Clock()
        self.log = log
        self.stats = ReplayStats()
        self.done = asyncio.Event()
        if not recorded:
            self.done.set()
        self._seg = Segmenter(PORTS[name], TO_BOARD)

    async def run(self) -> None:
        try:
            while True:
                try:
                    data, times = await self.wire.receive()
                except LinkError:
                    return
                for p in self._seg.feed(data, times):
                    if p.kind in REQUEST_KINDS:
                        self._answer(p)
        finally:
            self.wire.stop()

    def _answer(self, p: Packet) -> None:
        k = self.stats.served + self.stats.beyond
        if k >= len(self.recorded):
            self.stats.beyond += 1
            return
        ex = self.recorded[k]
        self.stats.served += 1
        if ex.request != p.data:
            self.stats.mismatched += 1
            if len(self.stats.first_mismatches) < 3:
                msg = (f"{self.name.upper()} request {k + 1}: the master sent {p.data.hex(' ')}, "
                       f"the capture has {ex.request.hex(' ')}")
                self.stats.first_mismatches.append(msg)
                self.log(msg)
        for offset, data in ex.answers:
            # the packet's last byte completed ``offset`` after the request did
            self.wire.send(data, p.t + offset - len(data) * self.wire.t_byte)
        if self.stats.served == len(self.recorded):
            self.done.set()


def replay_can(path: str, send: Callable[..., object], skip_ids: Iterable[int] = (),
               realtime: bool = True) -> int:
    """Send every frame of a python-can log (``can.LogReader``: .log, .asc, .blf, ...) whose
    id is not in ``skip_ids`` through ``send``, at the recorded timing
    (``can.MessageSync``); returns the number sent."""
    import can

    skip = set(skip_ids)
    reader = can.LogReader(path)
    msgs = can.MessageSync(reader, timestamps=realtime, skip=3600.0)
    n = 0
    try:
        for m in msgs:
            if m.arbitration_id in skip or m.is_error_frame:
                continue
            send(m)
            n += 1
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            stop()
    return n
