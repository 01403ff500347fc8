"""A transport with the ICD section 1 wire model applied: the emulator's side of a port.

``receive()`` gives bytes with their wire-completion times a_j (paced ports)
or their read times (a real UART).  ``send(data, start)`` schedules a reply
whose first start bit is at ``start``: byte k is written at
start + (k+1)*T_byte on an absolute schedule (paced), or the whole frame at
``start`` (a real UART paces itself).  No byte is ever written early.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from collections.abc import Callable

from ..uart import UartRx, UartTx
from .clock import Clock
from .transport import Transport


class WirePort:
    def __init__(self, transport: Transport, baud: int = 9600, paced: bool | None = None,
                 clock: Clock | None = None) -> None:
        self.transport = transport
        self.paced = transport.paced if paced is None else paced
        self.rx = UartRx(baud, self.paced)
        self.tx = UartTx(baud, self.paced)
        self.t_byte = self.rx.t_byte
        self.clock = clock or Clock()
        self._heap: list[tuple[float, int, bytes]] = []
        self._seq = itertools.count()
        self._wake_fut: asyncio.Future[None] | None = None
        self._writer: asyncio.Task[None] | None = None
        self.bytes_sent = 0
        # capture hooks: (data, wire-completion times), received and scheduled to send
        self.on_rx: Callable[[bytes, list[float]], None] | None = None
        self.on_tx: Callable[[bytes, list[float]], None] | None = None

    async def receive(self) -> tuple[bytes, list[float]]:
        data, r = await self.transport.read()
        times = self.rx.arrive(len(data), r)
        if self.on_rx is not None:
            self.on_rx(data, times)
        return data, times

    def send(self, data: bytes, start: float) -> list[float]:
        """Schedule ``data`` to start at ``start``; returns each byte's completion time."""
        times = self.tx.schedule(len(data), start)
        if not self.paced and data:
            times = [max(start, self.tx.busy_until - len(data) * self.t_byte)] * len(data)
        if self.on_tx is not None:
            self.on_tx(data, times)
        for b, t in zip(data, times, strict=True):
            heapq.heappush(self._heap, (t, next(self._seq), bytes([b])))
        self._kick()
        return times

    def _kick(self) -> None:
        if self._writer is None or self._writer.done():
            self._writer = asyncio.get_running_loop().create_task(self._write_loop())
        if self._wake_fut is not None:
            _resolve(self._wake_fut)

    async def _write_loop(self) -> None:
        loop = asyncio.get_running_loop()
        virtual = getattr(loop, "virtual", False)
        spin = 0.0 if virtual else self.clock.spin_s
        while True:
            if not self._heap:
                self._wake_fut = loop.create_future()
                await self._wake_fut
                continue
            t = self._heap[0][0]
            if loop.time() < t - spin:
                # one future, resolved by the timer or by send() (an earlier byte)
                fut = self._wake_fut = loop.create_future()
                handle = loop.call_at(t - spin, _resolve, fut)
                try:
                    await fut
                finally:
                    handle.cancel()
                continue
            if not virtual:
                while time.monotonic() < t:
                    pass
            now = loop.time()
            chunk = bytearray()
            while self._heap and self._heap[0][0] <= now:
                chunk += heapq.heappop(self._heap)[2]
            try:
                self.transport.write(bytes(chunk))
                self.bytes_sent += len(chunk)
            except ConnectionError:
                self._heap.clear()
                return

    def stop(self) -> None:
        """Stop the transmit task (pending bytes are dropped); the transport stays open."""
        if self._writer is not None:
            self._writer.cancel()
            self._writer = None

    def close(self) -> None:
        self.stop()
        self.transport.close()


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)
