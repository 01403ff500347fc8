"""Drivers for board I (COM1) and board II (COM2) on any transport.

Each exchange writes a request and waits for its reply up to the deadline
(20 ms after the request, ICD section 4), hunting for the reply header; stray
bytes and bad checksums are counted, never fatal.  A frame is the answer to
the request only if all of these hold, and is counted by the first that fails:

- its kind answers the request (board I: the SEQ of the command; board II:
  the reply header for the request byte), else ``stale``;
- it completed no sooner after the request than the wire allows: (request
  bytes + reply bytes) * T_byte less one T_byte of tolerance (11.5 ms for
  board I, 9.4 ms for board II's 'A' at 9600 baud), else ``stale``: it was
  under way before the request, the late answer to an earlier one (seen over
  a link that delays, where every measurement was then one cycle old);
- its values are ones the robot can have produced since the last accepted
  reply (``master.plausibility``), else ``implausible``: a corrupt frame
  whose checksum passed.  The exchange ends there, with no reply.

Input left between exchanges is flushed (and counted as ``stale``) before
the next request.  Counters (encoders, position) are unwrapped as the
difference modulo 65536 read as int16; a rejected reply leaves them as they
were, so the next accepted one carries the distance.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any

from protocols import board1, board2, icd
from protocols.board2 import hdg_to_heading
from protocols.events import ChecksumFailed, FrameReceived, FrameTimedOut, StrayBytesDiscarded
from protocols.framing import Deframer
from protocols.icd import BAUD, LINK_DOWN_AFTER, M_PER_COUNT, REPLY_DEADLINE_S
from protocols.link import Clock
from protocols.link.transport import Transport
from protocols.numeric import quantile, unwrap16

from .plausibility import EncoderGate, Limits, SensorGate

#: a reply may complete this many byte times sooner than the wire's minimum and still be
#: taken as the answer (a UART's clock may be 2-3 % off; the master's request time is
#: taken just before its write): one whole byte time, far above both
EARLY_TOLERANCE_BYTES = 1.0


@dataclass
class PortStats:
    name: str
    frames: int = 0
    checksum_errors: int = 0
    timeouts: int = 0
    stray_bytes: int = 0
    stale: int = 0
    implausible: int = 0
    rebased: int = 0
    naks: int = 0
    consecutive_timeouts: int = 0
    link_down: bool = False
    down_events: int = 0
    exchange_ms: list[float] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"frames": self.frames, "checksum_errors": self.checksum_errors,
                "timeouts": self.timeouts, "stray_bytes": self.stray_bytes, "stale": self.stale,
                "implausible": self.implausible, "rebased": self.rebased, "naks": self.naks,
                "down_events": self.down_events,
                "exchange_ms_p50": round(quantile(self.exchange_ms, 0.5), 3),
                "exchange_ms_p99": round(quantile(self.exchange_ms, 0.99), 3),
                "exchange_ms_max": round(max(self.exchange_ms, default=float("nan")), 3),
                "exchange_ms_min": round(min(self.exchange_ms, default=float("nan")), 3)}


class _Driver:
    def __init__(self, name: str, transport: Transport, deframer: Deframer,
                 deadline_s: float = REPLY_DEADLINE_S, baud: int = BAUD,
                 limits: Limits | None = None) -> None:
        self.name = name
        self.tr = transport
        self.deframer = deframer
        self.deadline_s = deadline_s
        self.t_byte = icd.t_byte(baud)
        self.limits = limits or Limits()
        self.stats = PortStats(name)
        self.clock = Clock()
        self.recent = bytearray()  # the last bytes received, for diagnosis
        self.notes: list[str] = []  # what the master should log (a rebase, say)
        self.valid_frames = 0  # frames with a good checksum, answers or not (diagnosis)
        self._min_s = 0.0  # the earliest an answer to the current request can complete

    def min_exchange_s(self, request_len: int, reply_len: int) -> float:
        """The wire's minimum from a request's write to its reply's last byte, less the
        tolerance."""
        return (request_len + reply_len - EARLY_TOLERANCE_BYTES) * self.t_byte

    def _take(self, frame: object, t_req: float) -> bool:
        """Judge an answer's values by the plausibility gates and, if they pass, take them
        (counters, references); False: implausible, nothing taken."""
        return True

    def describe(self) -> str:
        """What the port has seen, for a diagnosis: line noise (good frames among bad ones)
        or the wrong line (no good frame at all: baud rate, swapped ports, nothing there)."""
        s = self.stats
        seen = f"{self.valid_frames} valid frames ({s.stale} not the answer), " \
               f"{s.checksum_errors} bad checksums, {s.stray_bytes} stray bytes, " \
               f"{s.timeouts} timeouts"
        if self.valid_frames:
            return f"{seen}: a noisy line (valid frames among bad ones)"
        if s.checksum_errors or s.stray_bytes:
            return f"{seen}: not one valid frame, so not noise: wrong baud rate, or the " \
                   f"ports swapped?"
        return f"{seen}: nothing received: nothing connected, board off, or the ports swapped?"

    def _count(self, events: list) -> list[FrameReceived]:
        frames = []
        for e in events:
            if isinstance(e, FrameReceived):
                self.valid_frames += 1
                frames.append(e)
            elif isinstance(e, ChecksumFailed):
                self.stats.checksum_errors += 1
            elif isinstance(e, StrayBytesDiscarded):
                self.stats.stray_bytes += len(e.raw)
        return frames

    def _flush_input(self) -> None:
        """Anything that arrived between exchanges is late or stray, a partial frame
        included: the answer to the next request cannot have begun before it."""
        chunks = self.tr.read_nowait()
        if not chunks and not self.deframer.holding:
            return  # the usual case
        events: list = []
        for data, t in chunks:
            events += self.deframer.feed(data, t)
        events += self.deframer.reset()
        for e in events:
            if isinstance(e, FrameTimedOut):
                self.stats.stray_bytes += len(e.raw)
        self.stats.stale += len(self._count(events))

    def _start(self, request: bytes, accept, min_s: float  # noqa: ANN001
               ) -> Coroutine[Any, Any, tuple[object | None, float]]:
        """Write ``request`` now; the returned coroutine waits for the reply: the first
        frame that answers it and the exchange time (ms), or (None, nan).  The master
        writes to both ports and then awaits both replies, with no task for either: a
        reply read while the other port was awaited is judged by its read time."""
        self._flush_input()
        t_req = asyncio.get_running_loop().time()
        self._min_s = min_s  # min_exchange_s for this request and its reply
        self.tr.write(request)
        return self._reply(t_req, accept)

    async def _reply(self, t_req: float, accept) -> tuple[object | None, float]:  # noqa: ANN001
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
                verdict = self._judge(fr.frame, t - t_req, t_req, accept)
                if verdict is not None:
                    return self._ok(fr.frame, (t - t_req) * 1000.0) if verdict \
                        else (None, float("nan"))
        loop = asyncio.get_running_loop()
        t = loop.time()
        for fr in self._count(self.deframer.reset()):
            verdict = self._judge(fr.frame, t - t_req, t_req, accept)
            if verdict is not None:
                return self._ok(fr.frame, (t - t_req) * 1000.0) if verdict \
                    else (None, float("nan"))
        self.stats.timeouts += 1
        self.stats.consecutive_timeouts += 1
        if self.stats.consecutive_timeouts >= LINK_DOWN_AFTER and not self.stats.link_down:
            self.stats.link_down = True
            self.stats.down_events += 1
        return None, float("nan")

    def _judge(self, frame: object, elapsed: float, t_req: float, accept  # noqa: ANN001
               ) -> bool | None:
        """True: the answer; False: the answer's frame, but corrupt (the exchange ends);
        None: not the answer (stale), keep waiting."""
        if not accept(frame) or elapsed < self._min_s:
            self.stats.stale += 1
            return None
        if not self._take(frame, t_req):
            self.stats.implausible += 1
            return False
        return True

    def _ok(self, frame: object, ms: float) -> tuple[object, float]:
        self.stats.frames += 1
        self.stats.exchange_ms.append(ms)
        self.stats.consecutive_timeouts = 0
        self.stats.link_down = False
        return frame, ms


class Board1Driver(_Driver):
    def __init__(self, transport: Transport, deadline_s: float = REPLY_DEADLINE_S,
                 baud: int = BAUD, limits: Limits | None = None) -> None:
        super().__init__("COM1", transport, board1.reply_deframer(), deadline_s, baud, limits)
        self.gate = EncoderGate(self.limits)
        self._min_reply_s = self.min_exchange_s(icd.COMMAND_LEN, icd.REPLY_LEN)
        self.left_counts = 0  # cumulative, robot-forward positive
        self.right_counts = 0

    async def exchange(self, cmd: board1.Command) -> tuple[board1.Reply | None, float]:
        return await self.start(cmd)

    def start(self, cmd: board1.Command) -> Coroutine[Any, Any, tuple[board1.Reply | None,
                                                                      float]]:
        """Write ``cmd`` now; await the result for the reply (see ``_start``)."""
        return self._start(cmd.encode(), lambda r: r.seq == cmd.seq,  # type: ignore[return-value]
                           self._min_reply_s)

    def _take(self, rep: board1.Reply, t_req: float) -> bool:  # type: ignore[override]
        last = self.gate.last
        verdict = self.gate.judge(rep.enc1, rep.enc2, t_req)
        if verdict == "implausible":
            return False
        if verdict == "rebase":
            self.stats.rebased += 1
            self.notes.append(f"{self.name}: the encoder counters jumped and stayed (three "
                              f"replies agree, none with the last accepted one: a board "
                              f"reset?); rebased on {rep.enc1:#06x}/{rep.enc2:#06x}, the "
                              f"distance since the last good reply is lost")
        elif last is not None:
            # ENC1 counts down when the left wheel drives the robot forward (mirrored motor)
            self.left_counts -= unwrap16(last[0], rep.enc1)
            self.right_counts += unwrap16(last[1], rep.enc2)
        return True

    def rebase(self) -> None:
        """Forget the last counters (after ZERO): the next reply is the new base."""
        self.gate.reset()


class Board2Driver(_Driver):
    def __init__(self, transport: Transport, deadline_s: float = REPLY_DEADLINE_S,
                 baud: int = BAUD, limits: Limits | None = None) -> None:
        super().__init__("COM2", transport, board2.reply_deframer(), deadline_s, baud, limits)
        self._accept: dict[int, Any] = {}  # accept(reply) per request byte
        self._request = {r: bytes([r]) for r in self.KINDS}
        self._last: tuple[int, int] | None = None  # raw X, Y of the last accepted reply
        self.gate = SensorGate(self.limits)
        self._min_reply_s = {r: self.min_exchange_s(1, board2.CODECS[h].length)
                             for r, h in board2.REPLY_HEADER_FOR.items()}
        self.x_counts = 0
        self.y_counts = 0
        self.heading: float | None = None  # of the last accepted reply (None: HDG_INVALID)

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
        return self._start(self._request[req], accept,  # type: ignore[return-value]
                           self._min_reply_s[req])

    def forget(self) -> None:
        """Forget the references (start-up, after two replies disagreed): the next reply
        is taken as it is, its X and Y as counted since the last 'Z'."""
        self._last = None
        self.gate.heading = self.gate.pos = None

    KINDS = {board2.REQ_ALL: "all", board2.REQ_HEADING: "heading",
             board2.REQ_POSITION: "position", board2.REQ_ZERO: "zeroed",
             board2.REQ_VERSION: "version"}

    def _take(self, rep: board2.Reply, t_req: float) -> bool:  # type: ignore[override]
        """Heading (unless HDG_INVALID: it holds the last good value) and position
        (frozen while POS_LOST) against the last accepted ones; a heading outside
        0-3599 is corrupt too.  Both or neither are taken."""
        gate = self.gate
        theta = None
        if rep.hdg is not None and not rep.hdg_invalid:
            if rep.hdg >= 3600:
                return False
            theta = hdg_to_heading(rep.hdg)
            if not gate.heading_ok(theta, t_req):
                return False
        xy = None
        if rep.x is not None and rep.y is not None:
            x, y = rep.x & 0xFFFF, rep.y & 0xFFFF
            if self._last is None:
                xc, yc = rep.x, rep.y
            else:
                xc = self.x_counts + unwrap16(self._last[0], x)
                yc = self.y_counts + unwrap16(self._last[1], y)
            if not gate.position_ok(xc * M_PER_COUNT, yc * M_PER_COUNT, t_req):
                return False
            xy = (x, y, xc, yc)
        if theta is not None:
            gate.take_heading(theta, t_req)
        self.heading = theta
        if xy is not None:
            self._last = xy[:2]
            self.x_counts, self.y_counts = xy[2], xy[3]
            gate.take_position(xy[2] * M_PER_COUNT, xy[3] * M_PER_COUNT, t_req)
        elif rep.kind == "zeroed":
            self._last, self.x_counts, self.y_counts = (0, 0), 0, 0
            gate.reset_position(0.0, 0.0, t_req)
        return True


async def probe(com1: Board1Driver, com2: Board2Driver, tries: int = 3,
                notes: list[str] | None = None, stop1: Callable[[], Awaitable] | None = None
                ) -> list[str]:
    """Check each port answers like its board: stop frames on COM1, 'V' on COM2, up to
    ``tries`` times each.  Returns problems, one line each (empty when both answer
    correctly), telling line noise (valid frames among bad ones) from the wrong line
    (none at all).  A board II of the same major contract version but another minor one
    is not a problem (minor versions only add): it is said in ``notes``.  ``stop1``
    sends one stop frame (the master's, so that SEQ rolls from the first frame on)."""
    problems = []
    for _ in range(tries):
        rep, _ = await (stop1() if stop1 else com1.exchange(board1.Command.stop(seq=0)))
        if rep is not None:
            break
    else:
        if _looks_like_board2(com1):
            problems.append("COM1 answers like board II (NAK frames to the stop frame): "
                            "are COM1 and COM2 swapped?")
        else:
            problems.append(f"no board I reply on COM1 ({com1.tr.name}) to {tries} stop "
                            f"frames, {com1.deadline_s * 1000:.0f} ms each: "
                            f"{com1.describe()}")
    for _ in range(tries):
        rep, _ = await com2.request(board2.REQ_VERSION)
        if rep is not None:
            theirs, ours = f"{rep.major}.{rep.minor}", "{}.{}".format(*icd.BOARD2_VERSION)
            if rep.major != icd.BOARD2_VERSION[0]:
                problems.append(f"COM2 board II speaks contract {theirs}, this master "
                                f"{ours}: another major version, refused")
            elif rep.minor != icd.BOARD2_VERSION[1] and notes is not None:
                notes.append(f"COM2 board II speaks contract {theirs}, this master {ours}: "
                             f"same major version, going on")
            break
    else:
        problems.append(f"no reply to 'V' on COM2 ({com2.tr.name}) in {tries} tries, "
                        f"{com2.deadline_s * 1000:.0f} ms each: {com2.describe()}")
    return problems


def _looks_like_board2(drv: _Driver) -> bool:
    """Board II NAKs every byte it gets: valid CF xx CHK frames on COM1 mean a swapped port."""
    ev = board2.reply_deframer().feed(bytes(drv.recent), 0.0)
    return sum(1 for e in ev if isinstance(e, FrameReceived) and e.frame.kind == "nak") >= 2
