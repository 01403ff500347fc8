"""The tap: a man in the middle between a master and a board, decoding every frame.

For each port, the master opens the tap's fresh pty and the tap opens the board's
port (a rig's pty, a real /dev/ttyS*, any pyserial URL).  Every chunk read on one
side is written to the other at once, in the same loop iteration: the board's
byte timing passes through, plus the tap's own latency (measured: well under
0.5 ms per frame).  Both directions are cut into frames (``protocols.pcapng``),
printed, counted, and optionally written to a pcapng capture.
"""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Callable
from dataclasses import dataclass, field

from protocols.errors import HilError, LinkError
from protocols.icd import REPLY_DEADLINE_S
from protocols.link.capture import CaptureFile, read_times
from protocols.link.transport import Transport
from protocols.pcapng import (
    FRAME_BAD,
    FRAME_OK,
    PARTIAL,
    PORTS,
    REQUEST,
    STRAY,
    TO_BOARD,
    TO_PC104,
    Packet,
    Segmenter,
)
from protocols.uart import UartTx
from tools.report import quantile


class TapError(HilError):
    """One side of a tapped port went away."""


@dataclass
class TapStats:
    frames: int = 0
    errors: int = 0  # bad checksums, partial frames, stray bytes (packets of them)
    timeouts: int = 0
    exchange_ms: list[float] = field(default_factory=list)

    def line(self, name: str) -> str:
        p50 = quantile(self.exchange_ms, 0.5)
        p99 = quantile(self.exchange_ms, 0.99)
        ex = f"exchange p50 {p50:.2f} p99 {p99:.2f} ms" if self.exchange_ms else "no exchange"
        return (f"{name.upper()}: {self.frames} frames, {self.errors} errors, "
                f"{self.timeouts} timeouts, {ex}")


class TapPort:
    def __init__(self, name: str, board: Transport, master: Transport, baud: int,
                 show: Callable[[Packet, float | None], None],
                 capture: CaptureFile | None = None) -> None:
        self.name = name
        self.board, self.master = board, master
        self.show = show
        self.capture = capture
        self.stats = TapStats()
        self._seg = {d: Segmenter(PORTS[name], d) for d in (TO_BOARD, TO_PC104)}
        self._tx = UartTx(baud, True)
        self._pending: float | None = None  # completion time of the unanswered request
        self.failed: asyncio.Future[None] = asyncio.get_running_loop().create_future()

    def _packets(self, direction: int, data: bytes, times: list[float]) -> None:
        for p in self._seg[direction].feed(data, times):
            self._account(p)

    def _account(self, p: Packet) -> None:
        if self.capture is not None:
            self.capture.write(self.name, p)
        if p.kind in (FRAME_BAD, PARTIAL, STRAY):
            self.stats.errors += 1
        ex_ms = None
        if p.direction == TO_BOARD and p.kind in (FRAME_OK, FRAME_BAD, REQUEST):
            if self._pending is not None:
                self.stats.timeouts += 1
            # from when the master wrote it, as the master times its exchanges
            self._pending = p.t - len(p.data) * self._tx.t_byte
        elif p.direction == TO_PC104 and p.kind == FRAME_OK:
            self.stats.frames += 1
            if self._pending is not None and p.t - self._pending <= REPLY_DEADLINE_S:
                ex_ms = (p.t - self._pending) * 1000
                self.stats.exchange_ms.append(ex_ms)
            self._pending = None
        self.show(p, ex_ms)

    def start(self) -> None:
        """Forward from the reader callbacks themselves: no queue, no extra loop pass."""
        self.master.listener = self._from_master
        self.board.listener = self._from_board

    def _from_master(self, data: bytes, t: float) -> None:
        try:
            self.board.write(data)
        except LinkError as e:
            self._fail(TapError(f"{self.name}: the board side ({self.board.name}) went away: "
                                f"{e}"))
            return
        # the master's UART would serialise what it wrote at once
        self._packets(TO_BOARD, data, self._tx.schedule(len(data), t))

    def _from_board(self, data: bytes, t: float) -> None:
        try:
            self.master.write(data)
        except LinkError as e:
            self._fail(TapError(f"{self.name}: the master side ({self.master.name}) went "
                                f"away: {e}"))
            return
        self._packets(TO_PC104, data, read_times(len(data), t, self._tx.t_byte))

    def _fail(self, e: TapError) -> None:
        if not self.failed.done():
            self.failed.set_exception(e)

    async def watch(self) -> None:
        """Until a side fails: its read() raises (data never queues while forwarding)."""
        async def side(tr: Transport, which: str) -> None:
            try:
                await tr.read()
            except LinkError as e:
                self._fail(TapError(f"{self.name}: the {which} side ({tr.name}) went away: {e}"))
        watchers = [asyncio.ensure_future(side(self.board, "board")),
                    asyncio.ensure_future(side(self.master, "master"))]
        try:
            await self.failed
        finally:
            for w in watchers:
                w.cancel()

    def finish(self) -> None:
        for d in (TO_BOARD, TO_PC104):
            for p in self._seg[d].flush():
                self._account(p)
        if self._pending is not None:
            self.stats.timeouts += 1
            self._pending = None


class StatusLine:
    """The live status of every port on stderr: rewritten in place on a terminal, a line
    every ``interval`` otherwise."""

    def __init__(self, ports: list[TapPort], interval: float) -> None:
        self.ports, self.interval = ports, interval
        self.tty = sys.stderr.isatty()

    def text(self) -> str:
        return " | ".join(p.stats.line(p.name) for p in self.ports)

    async def run(self) -> None:
        while True:
            await asyncio.sleep(self.interval)
            if self.tty:
                sys.stderr.write("\r\x1b[K" + self.text())
            else:
                sys.stderr.write("hil tap: " + self.text() + "\n")
            sys.stderr.flush()

    def final(self) -> None:
        if self.tty:
            sys.stderr.write("\r\x1b[K")
        sys.stderr.write("hil tap: " + self.text() + "\n")
        sys.stderr.flush()
