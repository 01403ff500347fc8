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
from collections.abc import Callable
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


class DeadlineTimer:
    """One loop timer at a core's next deadline (``next_deadline()``), re-armed when the
    deadline moves; ``fire(deadline)`` runs once it has come.  ``deferred(deadline)``: do
    not arm now (something before it re-arms later); ``frozen(deadline)``: a hung core
    runs no timers, so it looks again every ``FROZEN_POLL_S``.  The boards' runner and
    the CAN nodes' share it."""

    def __init__(self, next_deadline: Callable[[], float | None],
                 fire: Callable[[float], None],
                 deferred: Callable[[float], bool] | None = None,
                 frozen: Callable[[float], bool] | None = None) -> None:
        self._next, self._fire = next_deadline, fire
        self._deferred, self._frozen = deferred, frozen
        self._loop: asyncio.AbstractEventLoop | None = None
        self._handle: asyncio.TimerHandle | None = None
        self.at: float | None = None

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self.arm()

    def arm(self) -> None:
        dl = self._next()
        if dl == self.at and self._handle is not None:
            return
        if dl is not None and self._deferred is not None and self._deferred(dl):
            return
        if self._handle is not None:
            self._handle.cancel()
        self.at = dl
        assert self._loop is not None
        self._handle = None if dl is None else self._loop.call_at(dl, self._on_timer)

    def cancel(self) -> None:
        if self._handle is not None:
            self._handle.cancel()
        self._handle = None

    def _on_timer(self) -> None:
        self._handle = None
        self.at = None
        loop = self._loop
        assert loop is not None
        dl = self._next()
        if dl is None:
            return
        if loop.time() < dl:  # it moved later since the timer was set
            self.arm()
            return
        if self._frozen is not None and self._frozen(dl):
            self.at = dl
            self._handle = loop.call_at(loop.time() + FROZEN_POLL_S, self._on_timer)
            return
        self._fire(dl)
        self.arm()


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
        # the core's next deadline; the wait for a frame's completion, when it comes first,
        # arms it afresh then (a command's partial-frame deadline is never armed: its fifth
        # byte completes it before)
        self._deadline = DeadlineTimer(
            core.next_deadline, lambda dl: self._emit(core.handle_timer(dl)),
            deferred=lambda dl: self._wait is not None and self._wait_t <= dl,
            frozen=faults.frozen if faults is not None else None)

    async def run(self) -> None:
        """Serve until cancelled or until the port goes away (then ``error`` says why)."""
        self._loop = asyncio.get_running_loop()
        self.wire.listen(self._on_data)
        self._deadline.start(self._loop)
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
            if self._wait is not None:
                self._wait.cancel()
            self._wait = None
            self._deadline.cancel()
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
        self._deadline.arm()

    def _waited(self) -> None:
        self._wait = None
        self._drain()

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
