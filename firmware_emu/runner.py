"""The only board code that meets the event loop: feeds a core from a WirePort.

Each received byte is handed to the core with its wire-completion time; a
byte that completes a frame is handed over only once that time has come, so
the world is never asked about the future (bytes that only extend a partial
frame need no wait: one wake-up per frame, not per byte).  Timers fire at
the core's deadlines; replies go to the WirePort's absolute transmit schedule.

The runner is callbacks, not coroutines: bytes come from the transport's reader
callback (``WirePort.listen``), waits and deadlines are loop timers.  Per request
that is one timer for the frame's completion, and none for the core's deadlines
unless one falls due.  A task woken by a queue, a sleep and a deadline waiter cost
more: with both boards polled at 50 Hz the rig went from 23.4 to 18.5 event-loop
wake-ups per cycle, 16 of them the reply bytes, and from 3.0 to 2.1-2.4 ms of CPU.
"""

from __future__ import annotations

import asyncio
from collections import deque
from typing import Protocol

from protocols.errors import LinkError
from protocols.link import Clock
from protocols.link.wire import WirePort

from .faults import BoardFaults


class Core(Protocol):
    def receive(self, data: bytes, times: list[float]) -> list[tuple[bytes, float]]: ...
    def acts_on(self, b: int) -> bool: ...
    def quiet(self, data: bytes) -> int: ...
    def next_deadline(self) -> float | None: ...
    def handle_timer(self, now: float) -> list[tuple[bytes, float]]: ...


FROZEN_POLL_S = 0.001  # a frozen board looks again for its timers this often


class BoardRunner:
    def __init__(self, name: str, core: Core, wire: WirePort,
                 faults: BoardFaults | None = None, clock: Clock | None = None) -> None:
        self.name = name
        self.core = core
        self.wire = wire
        self.faults = faults
        self.clock = clock or Clock()
        self.error: LinkError | None = None
        self.bytes_in = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._pending: deque[tuple[int, float]] = deque()  # bytes not yet given to the core
        self._wait: asyncio.TimerHandle | None = None  # until a frame's completion time
        self._wait_t = 0.0
        self._timer: asyncio.TimerHandle | None = None  # the core's next deadline
        self._timer_at: float | None = None

    async def run(self) -> None:
        """Serve until cancelled or until the port goes away (then ``error`` says why)."""
        self._loop = asyncio.get_running_loop()
        self.wire.listen(self._on_data)
        self._arm()
        try:
            while True:
                try:
                    # with a listener set, read() returns only chunks queued before it was
                    # set, and raises when the port fails
                    data, r = await self.wire.transport.read()
                except LinkError as e:
                    self.error = e
                    return
                self._on_data(*self.wire.arrive(data, r))
        finally:
            self.wire.listen(None)
            for h in (self._wait, self._timer):
                if h is not None:
                    h.cancel()
            self._wait = self._timer = None
            self.wire.stop()

    # -- bytes in -------------------------------------------------------------------
    def _on_data(self, data: bytes, times: list[float]) -> None:
        self.bytes_in += len(data)
        if self.faults is not None:
            data, times = self.faults.rx(data, times)
        self._pending.extend(zip(data, times, strict=True))
        if self._wait is None:
            self._drain()

    def _drain(self) -> None:
        loop = self._loop
        assert loop is not None
        now = loop.time()
        pending, core, faults = self._pending, self.core, self.faults
        while pending:
            b, t = pending[0]
            if now < t:
                if faults is None and len(pending) > 1:
                    # the bytes that only extend a frame go in together (one call, not
                    # one per byte); the faults' freeze windows are judged byte by byte
                    data = bytes([p[0] for p in pending])
                    k = core.quiet(data)
                    if k > 1:
                        batch = [pending.popleft()[1] for _ in range(k)]
                        self._emit(core.receive(data[:k], batch))
                        continue
                if core.acts_on(b):
                    self._wait = loop.call_at(t, self._waited)
                    self._wait_t = t
                    break
            pending.popleft()
            if faults is not None and faults.frozen(t):
                faults.log.add(t, faults.port, "freeze", ignored=b)
                continue
            self._emit(core.receive(bytes([b]), [t]))
        self._arm()

    def _waited(self) -> None:
        self._wait = None
        self._drain()

    # -- the core's deadlines ---------------------------------------------------------
    def _arm(self) -> None:
        dl = self.core.next_deadline()
        if dl == self._timer_at and self._timer is not None:
            return
        if self._wait is not None and dl is not None and self._wait_t <= dl:
            # the wait for a frame's completion comes first, and _drain arms the timer
            # afresh then (a command's partial-frame deadline is never armed: its fifth
            # byte completes it before)
            return
        if self._timer is not None:
            self._timer.cancel()
        self._timer_at = dl
        self._timer = None if dl is None else self._loop.call_at(dl, self._on_timer)  # type: ignore[union-attr]

    def _on_timer(self) -> None:
        self._timer = None
        self._timer_at = None
        loop = self._loop
        assert loop is not None
        dl = self.core.next_deadline()
        if dl is None:
            return
        if loop.time() < dl:  # it moved later since the timer was set
            self._arm()
            return
        if self.faults is not None and self.faults.frozen(dl):
            # a hung board runs no timers either; look again after a while
            self._timer_at = dl
            self._timer = loop.call_at(loop.time() + FROZEN_POLL_S, self._on_timer)
            return
        self._emit(self.core.handle_timer(dl))
        self._arm()

    # -- bytes out ----------------------------------------------------------------------
    def _emit(self, outputs: list[tuple[bytes, float]]) -> None:
        for frame, start in outputs:
            pieces = [(frame, start)] if self.faults is None else self.faults.tx(frame, start)
            end = start
            for data, s in pieces:
                if s < 0:  # a split's second part: a pause after the first part ends
                    s = end - s
                times = self.wire.send(data, s)
                end = times[-1] if times else end
