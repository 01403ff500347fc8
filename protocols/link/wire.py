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

from ..icd import BAUD
from ..uart import Adapter, UartRx, UartTx, resample
from .clock import Clock
from .transport import Transport


class WirePort:
    def __init__(self, transport: Transport, baud: int = BAUD, paced: bool | None = None,
                 clock: Clock | None = None, coalesce: bool = False,
                 adapter: Adapter | None = None) -> None:
        """``coalesce``: write each reply in one piece when its last byte completes, instead
        of byte by byte (for in-memory links under the virtual clock, where nobody sees the
        bytes in between: the frame still ends at its wire time, never earlier).
        ``adapter``: what sits between the wire and the master's program (``uart.Adapter``;
        None, or ``none`` at trigger 1: bytes handed over as they complete)."""
        self.adapter = adapter if adapter is not None and adapter.changes_timing else None
        self.transport = transport
        self.paced = transport.paced if paced is None else paced
        self.rx = UartRx(baud, self.paced)
        self.tx = UartTx(baud, self.paced)
        self.t_byte = self.rx.t_byte
        self.clock = clock or Clock()
        self._heap: list[tuple[float, int, bytes]] = []
        self._seq = itertools.count()
        self._timer: asyncio.TimerHandle | None = None
        self._timer_t = 0.0
        self._virtual: bool | None = None
        self._loop: asyncio.AbstractEventLoop | None = None  # the loop of the first send
        self.coalesce = coalesce
        self.bytes_sent = 0
        self.baud = baud
        #: the other side's line rate, where the transport can tell (a pty's termios); when
        #: it differs from ``baud``, each direction goes through ``uart.resample``
        self.line_baud: int | None = None
        self.framing_errors = 0  # bytes the receiving UART (either side) dropped
        self.on_baud: Callable[[int, int], None] | None = None  # (theirs, ours), on a change
        # only a transport that can tell is asked (a pty), once per chunk received
        self._reads_baud = type(transport).line_baud is not Transport.line_baud
        # capture hooks: (data, wire-completion times), received and scheduled to send
        self.on_rx: Callable[[bytes, list[float]], None] | None = None
        self.on_tx: Callable[[bytes, list[float]], None] | None = None
        #: the emitter's own stamps, when a list is put here: (due, written) per byte, the
        #: wire time it was scheduled for and the clock when the transport took it
        self.tx_stamps: list[tuple[float, float]] | None = None

    async def receive(self) -> tuple[bytes, list[float]]:
        data, r = await self.transport.read()
        return self.arrive(data, r)

    def arrive(self, data: bytes, r: float) -> tuple[bytes, list[float]]:
        """``data`` read at ``r`` as this side's UART receives it, with the bytes'
        wire-completion times (the receive model).  At another line rate than ours the
        bytes are what our UART makes of them (``uart.resample``)."""
        self._check_baud()
        if self.adapter is not None:
            r = self.adapter.to_device(r)
        if self.line_baud is not None and self.line_baud != self.baud:
            data, _t, fe = resample(data, self.line_baud, self.baud)
            self.framing_errors += fe
        times = self.rx.arrive(len(data), r)
        if self.on_rx is not None:
            self.on_rx(data, times)
        return data, times

    def _check_baud(self) -> None:
        if not self._reads_baud:
            return
        b = self.transport.line_baud()
        if b is not None and b != self.line_baud:
            self.line_baud = b
            if self.on_baud is not None:
                self.on_baud(b, self.baud)

    def listen(self, callback: Callable[[bytes, list[float]], None] | None) -> None:
        """Have ``callback(data, times)`` called from the transport's reader callback itself,
        instead of queueing chunks for ``receive()`` (``None``: back to the queue)."""
        if callback is None:
            self.transport.listener = None
            return
        self.transport.listener = lambda data, r: callback(*self.arrive(data, r))

    def send(self, data: bytes, start: float) -> list[float]:
        """Schedule ``data`` to start at ``start``; returns each byte's completion time."""
        times = self.tx.schedule(len(data), start)
        if not self.paced and data:
            times = [max(start, self.tx.busy_until - len(data) * self.t_byte)] * len(data)
        if self.on_tx is not None:
            self.on_tx(data, times)  # what the board put on its wire
        wire_times = times
        if self.line_baud is not None and self.line_baud != self.baud and data:
            # what the other side's UART makes of it, each byte when its stop bit is read
            s0 = times[0] - self.t_byte
            data, offsets, fe = resample(data, self.baud, self.line_baud)
            self.framing_errors += fe
            times = [s0 + o for o in offsets]
        if self.adapter is not None:
            times = self.adapter.to_host(times, self.t_byte)
        if self.coalesce and data:
            heapq.heappush(self._heap, (times[-1], next(self._seq), bytes(data)))
        else:
            for b, t in zip(data, times, strict=True):
                heapq.heappush(self._heap, (t, next(self._seq), bytes([b])))
        self._arm()
        return wire_times

    # The transmitter is a chain of timer callbacks, not a task: one TimerHandle per byte
    # time, no future or coroutine switch (per byte, that was most of the rig's CPU).
    def _arm(self) -> None:
        if not self._heap:
            return
        t = self._heap[0][0]
        if self._timer is not None:
            if self._timer_t <= t:
                return  # already due no later than the earliest byte
            self._timer.cancel()
        loop = self._loop
        if loop is None:
            loop = self._loop = asyncio.get_running_loop()
            self._virtual = bool(getattr(loop, "virtual", False))
        wake = t if self._virtual else t - self.clock.spin_s
        self._timer_t = t
        self._timer = loop.call_at(wake, self._fire)

    def _fire(self) -> None:
        self._timer = None
        if not self._heap:
            return
        loop = self._loop
        assert loop is not None
        if not self._virtual:
            t = self._heap[0][0]
            while time.monotonic() < t:  # the last spin_s: never early, and on time
                pass
        now = loop.time()
        chunk = bytearray()
        due: list[float] = []
        while self._heap and self._heap[0][0] <= now:
            t_due, _, b = heapq.heappop(self._heap)
            chunk += b
            due += [t_due] * len(b)
        if chunk:
            try:
                self.transport.write(bytes(chunk))
                self.bytes_sent += len(chunk)
            except ConnectionError:
                self._heap.clear()
                return
            if self.tx_stamps is not None:
                written = loop.time() if self._virtual else time.monotonic()
                self.tx_stamps.extend((t, written) for t in due)
        self._arm()

    def stop(self) -> None:
        """Drop the pending bytes and the timer; the transport stays open."""
        self._heap.clear()
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def close(self) -> None:
        self.stop()
        self.transport.close()
