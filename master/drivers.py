"""Drivers for board I (COM1) and board II (COM2) on any transport.

Each exchange writes a request and waits for its reply up to the deadline
(20 ms after the request, ICD section 4), hunting for the reply header; stray
bytes and bad checksums are counted, never fatal.  Board I replies are
matched by SEQ: a late reply to an earlier command is discarded as stale.
Counters (encoders, position) are unwrapped as the difference modulo 65536
read as int16.
"""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from dataclasses import dataclass, field
from typing import Any

from protocols import board1, board2
from protocols.events import ChecksumFailed, FrameReceived, StrayBytesDiscarded
from protocols.framing import Deframer
from protocols.link import Clock
from protocols.link.transport import Transport

REPLY_DEADLINE_S = 0.020
LINK_DOWN_AFTER = 5


@dataclass
class PortStats:
    name: str
    frames: int = 0
    checksum_errors: int = 0
    timeouts: int = 0
    stray_bytes: int = 0
    stale: int = 0
    naks: int = 0
    consecutive_timeouts: int = 0
    link_down: bool = False
    down_events: int = 0
    exchange_ms: list[float] = field(default_factory=list)

    def as_dict(self) -> dict:
        from tools.report import quantile
        return {"frames": self.frames, "checksum_errors": self.checksum_errors,
                "timeouts": self.timeouts, "stray_bytes": self.stray_bytes, "stale": self.stale,
                "naks": self.naks, "down_events": self.down_events,
                "exchange_ms_p50": round(quantile(self.exchange_ms, 0.5), 3),
                "exchange_ms_p99": round(quantile(self.exchange_ms, 0.99), 3),
                "exchange_ms_max": round(max(self.exchange_ms, default=float("nan")), 3)}


class _Driver:
    def __init__(self, name: str, transport: Transport, deframer: Deframer,
                 deadline_s: float = REPLY_DEADLINE_S) -> None:
        self.name = name
        self.tr = transport
        self.deframer = deframer
        self.deadline_s = deadline_s
        self.stats = PortStats(name)
        self.clock = Clock()
        self.recent = bytearray()  # the last bytes received, for diagnosis

    def _count(self, events: list) -> list[FrameReceived]:
        frames = []
        for e in events:
            if isinstance(e, FrameReceived):
                frames.append(e)
            elif isinstance(e, ChecksumFailed):
                self.stats.checksum_errors += 1
            elif isinstance(e, StrayBytesDiscarded):
                self.stats.stray_bytes += len(e.raw)
        return frames

    def _flush_input(self) -> None:
        """Anything that arrived between exchanges is late or stray."""
        for data, t in self.tr.read_nowait():
            for fr in self._count(self.deframer.feed(data, t)):
                self.stats.stale += 1
                del fr

    async def _exchange(self, request: bytes, accept) -> tuple[object | None, float]:
        """Write ``request``; the first accepted frame and the exchange time (ms), or None."""
        return await self._start(request, accept)

    def _start(self, request: bytes, accept, taken=None  # noqa: ANN001
               ) -> Coroutine[Any, Any, tuple[object | None, float]]:
        """Write ``request`` now; the returned coroutine waits for the reply (and hands an
        accepted one to ``taken``).  The master writes to both ports and then awaits both
        replies, with no task for either: a reply read while the other port was awaited
        is judged by its read time."""
        self._flush_input()
        t_req = asyncio.get_running_loop().time()
        self.tr.write(request)
        return self._reply(t_req, accept, taken)

    async def _reply(self, t_req: float, accept, taken) -> tuple[object | None, float]:  # noqa: ANN001
        end = t_req + self.deadline_s
        while True:
            # read_until: one loop timer for the deadline (wait_for wrapped every read in a
            # task of its own, asyncio.timeout_at in a Timeout that reschedules itself)
            chunk = await self.tr.read_until(end)
            if chunk is None:
                break
            data, t = chunk
            recent = self.recent
            recent += data
            if len(recent) > 64:
                del recent[:-64]
            for fr in self._count(self.deframer.feed(data, t)):
                if accept(fr.frame):
                    return self._ok(fr.frame, (t - t_req) * 1000.0, taken)
                self.stats.stale += 1
        loop = asyncio.get_running_loop()
        for fr in self._count(self.deframer.reset()):
            if accept(fr.frame):
                return self._ok(fr.frame, (loop.time() - t_req) * 1000.0, taken)
            self.stats.stale += 1
        self.stats.timeouts += 1
        self.stats.consecutive_timeouts += 1
        if self.stats.consecutive_timeouts >= LINK_DOWN_AFTER and not self.stats.link_down:
            self.stats.link_down = True
            self.stats.down_events += 1
        return None, float("nan")

    def _ok(self, frame: object, ms: float, taken) -> tuple[object, float]:  # noqa: ANN001
        self.stats.frames += 1
        self.stats.exchange_ms.append(ms)
        self.stats.consecutive_timeouts = 0
        self.stats.link_down = False
        if taken is not None:
            taken(frame)
        return frame, ms


class Board1Driver(_Driver):
    def __init__(self, transport: Transport, deadline_s: float = REPLY_DEADLINE_S) -> None:
        super().__init__("COM1", transport, board1.reply_deframer(), deadline_s)
        self._last: tuple[int, int] | None = None
        self.left_counts = 0  # cumulative, robot-forward positive
        self.right_counts = 0

    async def exchange(self, cmd: board1.Command) -> tuple[board1.Reply | None, float]:
        return await self.start(cmd)

    def start(self, cmd: board1.Command) -> Coroutine[Any, Any, tuple[board1.Reply | None,
                                                                      float]]:
        """Write ``cmd`` now; await the result for the reply (see ``_start``)."""
        return self._start(cmd.encode(), lambda r: r.seq == cmd.seq,  # type: ignore[return-value]
                           self._counts)

    def _counts(self, rep: board1.Reply) -> None:
        if self._last is not None:
            # ENC1 counts down when the left wheel drives the robot forward (mirrored motor)
            self.left_counts -= board1.unwrap16(self._last[0], rep.enc1)
            self.right_counts += board1.unwrap16(self._last[1], rep.enc2)
        self._last = (rep.enc1, rep.enc2)

    def rebase(self) -> None:
        """Forget the last counters (after ZERO)."""
        self._last = None


class Board2Driver(_Driver):
    def __init__(self, transport: Transport, deadline_s: float = REPLY_DEADLINE_S) -> None:
        super().__init__("COM2", transport, board2.reply_deframer(), deadline_s)
        self._accept: dict[int, Any] = {}  # accept(reply) per request byte
        self._request = {r: bytes([r]) for r in self.KINDS}
        self._last: tuple[int, int] | None = None
        self.x_counts = 0
        self.y_counts = 0

    async def request(self, req: int) -> tuple[board2.Reply | None, float]:
        return await self.start(req)

    def start(self, req: int) -> Coroutine[Any, Any, tuple[board2.Reply | None, float]]:
        """Send request byte ``req`` now; await the result for the reply (see ``_start``)."""
        accept = self._accept.get(req)
        if accept is None:
            kind = self.KINDS[req]

            def accept(r: board2.Reply) -> bool:
                if r.kind == "nak":
                    self.stats.naks += 1
                return r.kind == kind

            self._accept[req] = accept
        return self._start(self._request[req], accept, self._taken)  # type: ignore[return-value]

    KINDS = {board2.REQ_ALL: "all", board2.REQ_HEADING: "heading",
             board2.REQ_POSITION: "position", board2.REQ_ZERO: "zeroed",
             board2.REQ_VERSION: "version"}

    def _taken(self, rep: board2.Reply) -> None:
        if rep.kind in ("all", "position"):
            self._positions(rep)
        elif rep.kind == "zeroed":
            self._last, self.x_counts, self.y_counts = (0, 0), 0, 0

    def _positions(self, rep: board2.Reply) -> None:
        assert rep.x is not None and rep.y is not None
        x, y = rep.x & 0xFFFF, rep.y & 0xFFFF
        if self._last is None:
            self.x_counts, self.y_counts = rep.x, rep.y
        else:
            self.x_counts += board1.unwrap16(self._last[0], x)
            self.y_counts += board1.unwrap16(self._last[1], y)
        self._last = (x, y)


async def probe(com1: Board1Driver, com2: Board2Driver, tries: int = 3,
                notes: list[str] | None = None) -> list[str]:
    """Check each port answers like its board: a stop frame on COM1, 'V' on COM2.
    Returns problems, one line each (empty when both answer correctly).  A board II of
    the same major contract version but another minor one is not a problem (minor
    versions only add): it is said in ``notes``."""
    problems = []
    for _ in range(tries):
        rep, _ = await com1.exchange(board1.Command.stop(seq=0))
        if rep is not None:
            break
    else:
        s = com1.stats
        if _looks_like_board2(com1):
            problems.append("COM1 answers like board II (NAK frames to the stop frame): "
                            "are COM1 and COM2 swapped?")
        elif s.stray_bytes or s.checksum_errors:
            problems.append(f"COM1 sends bytes that are not board I replies ({s.stray_bytes} "
                            f"stray, {s.checksum_errors} bad checksums): wrong baud rate?")
        else:
            problems.append(f"no reply on COM1 ({com1.tr.name}) within "
                            f"{com1.deadline_s * 1000:.0f} ms to {tries} stop frames: nothing "
                            f"connected, board off, or wrong baud rate")
    for _ in range(tries):
        rep, _ = await com2.request(board2.REQ_VERSION)
        if rep is not None:
            theirs, ours = f"{rep.major}.{rep.minor}", "{}.{}".format(*board2.VERSION)
            if rep.major != board2.VERSION[0]:
                problems.append(f"COM2 board II speaks contract {theirs}, this master "
                                f"{ours}: another major version, refused")
            elif rep.minor != board2.VERSION[1] and notes is not None:
                notes.append(f"COM2 board II speaks contract {theirs}, this master {ours}: "
                             f"same major version, going on")
            break
    else:
        s = com2.stats
        if s.stray_bytes or s.checksum_errors:
            problems.append(f"COM2 sends bytes that are not board II replies ({s.stray_bytes} "
                            f"stray, {s.checksum_errors} bad checksums): wrong baud rate, or "
                            f"COM1 and COM2 swapped?")
        else:
            problems.append(f"no reply to 'V' on COM2 ({com2.tr.name}) within "
                            f"{com2.deadline_s * 1000:.0f} ms: nothing connected, board off, "
                            f"wrong baud rate, or board I there (COM1 and COM2 swapped?)")
    return problems


def _looks_like_board2(drv: _Driver) -> bool:
    """Board II NAKs every byte it gets: valid CF xx CHK frames on COM1 mean a swapped port."""
    ev = board2.reply_deframer().feed(bytes(drv.recent), 0.0)
    return sum(1 for e in ev if isinstance(e, FrameReceived) and e.frame.kind == "nak") >= 2
