"""Writing captures: a pcapng file per run, fed by the rig, the master or the tap.

``CaptureFile.record(port, direction, data, times)`` takes bytes with their
wire-completion times (the loop's clock: time.monotonic() in real time) and
writes one packet per frame (format: ``protocols.pcapng``, docs/capture.md), in
time order: packets wait in a heap for ``REORDER_S`` of loop time before they are
written, because they are cut in the order their frames complete, not in the order of
their stamps (a command written now is stamped with its wire completion 5 T_byte
later; a reply read late is stamped back to when its bytes were on the wire).
``CapturingTransport`` wraps any transport of the master's side: bytes written are
stamped with their estimated completion (write time + (k+1) T_byte), bytes read with
their read time.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from typing import IO

from ..errors import ConfigError
from ..icd import BAUD
from ..pcapng import (
    PORTS,
    TO_BOARD,
    TO_PC104,
    Packet,
    Segmenter,
    encode_epb,
    encode_idb,
    encode_shb,
)
from ..uart import UartTx
from .transport import Chunk, Transport

#: how long a packet waits before it is written: well above the longest frame at the
#: slowest baud rate in use (9 bytes at 1200 baud: 75 ms) and any read delay
REORDER_S = 0.5

DESCRIPTIONS = {"com1": "COM1: board I (PWM and encoders)",
                "com2": "COM2: board II (compass and position)"}


class CaptureFile:
    def __init__(self, path: str, ports: tuple[str, ...] = ("com1", "com2"),
                 app: str = "pc104-hil") -> None:
        try:
            self._f: IO[bytes] | None = open(path, "wb")  # noqa: SIM115
        except OSError as e:
            raise ConfigError(f"capture file {path}: {e.strerror}") from None
        self.path = path
        loop_now = _loop_time()
        self.offset_ns = time.time_ns() - int(round(loop_now * 1e9))
        self.ports = list(ports)
        self._iface = {p: i for i, p in enumerate(self.ports)}
        self._seg = {(p, d): Segmenter(PORTS[p], d) for p in self.ports
                     for d in (TO_BOARD, TO_PC104)}
        self._f.write(encode_shb(self.offset_ns, app))
        for p in self.ports:
            self._f.write(encode_idb(p, DESCRIPTIONS.get(p, p)))
        self.packets = 0
        self._unflushed = 0
        self._heap: list[tuple[float, int, str, Packet]] = []
        self._order = itertools.count()

    def record(self, port: str, direction: int, data: bytes, times: list[float]) -> None:
        if self._f is None or not data:
            return
        for pkt in self._seg[(port, direction)].feed(data, times):
            self.write(port, pkt)

    def write(self, port: str, pkt: Packet) -> None:
        """One packet, already cut (the tap segments for its own display); it goes to the
        file once every packet stamped before it can have come in."""
        if self._f is None:
            return
        heapq.heappush(self._heap, (pkt.t, next(self._order), port, pkt))
        self._release(_loop_time() - REORDER_S)

    def _release(self, before: float) -> None:
        heap, f = self._heap, self._f
        assert f is not None
        while heap and heap[0][0] <= before:
            _, _, port, pkt = heapq.heappop(heap)
            f.write(encode_epb(self._iface[port], pkt, self.offset_ns))
            self.packets += 1
            self._unflushed += 1
        if self._unflushed >= 64:
            f.flush()
            self._unflushed = 0

    def close(self) -> None:
        if self._f is None:
            return
        for (port, _d), seg in self._seg.items():
            for pkt in seg.flush():
                self.write(port, pkt)
        self._release(float("inf"))
        self._f.close()
        self._f = None


def _loop_time() -> float:
    try:
        return asyncio.get_running_loop().time()
    except RuntimeError:
        return time.monotonic()


def read_times(n: int, t: float, t_byte: float) -> list[float]:
    """Wire-completion estimates for ``n`` bytes read together at ``t``: they cannot have
    completed closer than T_byte apart, so a late reader's chunk is spread back from ``t``
    (stamping all at ``t`` made a reader's stall look like a gap inside a frame)."""
    return [t - (n - 1 - k) * t_byte for k in range(n)]


class CapturingTransport(Transport):
    """The master's side of a port, every byte recorded on its way."""

    def __init__(self, inner: Transport, capture: CaptureFile, port: str,
                 baud: int = BAUD) -> None:
        super().__init__()
        self.inner = inner
        self.capture = capture
        self.port = port
        self.name = inner.name
        self.paced = inner.paced
        self._tx = UartTx(baud, True)

    async def read_until(self, deadline: float | None) -> Chunk | None:
        chunk = await self.inner.read_until(deadline)
        if chunk is not None:
            data, t = chunk
            self.capture.record(self.port, TO_PC104, data,
                                read_times(len(data), t, self._tx.t_byte))
        return chunk

    def read_nowait(self) -> list[Chunk]:
        chunks = self.inner.read_nowait()
        for data, t in chunks:
            self.capture.record(self.port, TO_PC104, data,
                                read_times(len(data), t, self._tx.t_byte))
        return chunks

    def write(self, data: bytes) -> None:
        self.inner.write(data)
        now = _loop_time()
        self.capture.record(self.port, TO_BOARD, data, self._tx.schedule(len(data), now))

    def close(self) -> None:
        self.inner.close()
        self.closed = True
