"""The only board code that meets the event loop: feeds a core from a WirePort.

Each received byte is handed to the core with its wire-completion time; a
byte that completes a frame is handed over only once that time has come, so
the world is never asked about the future (bytes that only extend a partial
frame need no wait: one wake-up per frame, not per byte).  Timers fire at
the core's deadlines; replies go to the WirePort's absolute transmit schedule.
"""

from __future__ import annotations

import asyncio
from typing import Protocol

from protocols.errors import LinkError
from protocols.link import Clock
from protocols.link.clock import Waker
from protocols.link.wire import WirePort

from .faults import FaultInjector


class Core(Protocol):
    def receive(self, data: bytes, times: list[float]) -> list[tuple[bytes, float]]: ...
    def acts_on(self, b: int) -> bool: ...
    def next_deadline(self) -> float | None: ...
    def handle_timer(self, now: float) -> list[tuple[bytes, float]]: ...


class BoardRunner:
    def __init__(self, name: str, core: Core, wire: WirePort,
                 faults: FaultInjector | None = None, clock: Clock | None = None) -> None:
        self.name = name
        self.core = core
        self.wire = wire
        self.faults = faults
        self.clock = clock or Clock()
        self._waker = Waker()
        self.error: LinkError | None = None
        self.bytes_in = 0

    async def run(self) -> None:
        timer = asyncio.ensure_future(self._timers())
        try:
            while True:
                try:
                    data, times = await self.wire.receive()
                except LinkError as e:
                    self.error = e
                    return
                self.bytes_in += len(data)
                if self.faults is not None:
                    data, times = self.faults.rx(data, times)
                for b, t in zip(data, times, strict=True):
                    if self.clock.now() < t and self.core.acts_on(b):
                        await self.clock.sleep_until(t, precise=False)
                    if self.faults is not None and self.faults.frozen(t):
                        self.faults.log.add(t, self.faults.port, "freeze", ignored=b)
                        continue
                    self._emit(self.core.receive(bytes([b]), [t]))
                self._waker.wake()
        finally:
            timer.cancel()
            self.wire.stop()

    async def _timers(self) -> None:
        while True:
            dl = self.core.next_deadline()
            if not await self._waker.until(dl):
                continue  # new input: the deadline may have moved
            assert dl is not None
            if self.faults is not None and self.faults.frozen(dl):
                # a hung board runs no timers either; look again after the window
                await self.clock.sleep(0.001)
                continue
            self._emit(self.core.handle_timer(dl))

    def _emit(self, outputs: list[tuple[bytes, float]]) -> None:
        for frame, start in outputs:
            pieces = [(frame, start)] if self.faults is None else self.faults.tx(frame, start)
            end = start
            for data, s in pieces:
                if s < 0:  # a split's second part: a pause after the first part ends
                    s = end - s
                times = self.wire.send(data, s)
                end = times[-1] if times else end
