"""CAN transports: an in-process bus (virtual time and tests) and any python-can bus.

A port carries (time, arbitration id, data) and holds no protocol logic.
``MemoryCanBus`` delivers a frame to every other port at the sender's loop
time; ``PythonCanPort`` bridges a python-can ``Bus`` (``virtual``,
``socketcan``, ``remote``, ...) into asyncio through a reader thread.  Either
can feed a python-can writer (``can.CanutilsLogWriter`` for candump,
``can.ASCWriter``) so that every frame on the bus is logged.
"""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Any

import can

Frame = tuple[float, int, bytes]


class CanPort:
    name = "?"

    def __init__(self) -> None:
        self._queue: asyncio.Queue[Frame] = asyncio.Queue()
        self.sent = 0

    async def recv(self) -> Frame:
        return await self._queue.get()

    def send(self, arbitration_id: int, data: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        return None


class MemoryCanBus:
    """Every frame sent on one port reaches every other port (and the loggers).

    The loggers get wall-clock stamps (time.time() when the bus was made, plus the loop
    time since: a log says when the run happened, also in virtual time) and ``channel``,
    the bus's interface name, as a candump log names its interface."""

    def __init__(self, channel: str = "hil") -> None:
        self.ports: list[MemoryCanPort] = []
        self.loggers: list[Any] = []
        self.taps: list[Any] = []  # f(src, t, fid, data) for every frame (a gateway)
        self.channel = channel
        try:
            loop_now = asyncio.get_running_loop().time()
        except RuntimeError:
            loop_now = time.monotonic()
        self.wall_offset = time.time() - loop_now

    def port(self, name: str) -> MemoryCanPort:
        p = MemoryCanPort(self, name)
        self.ports.append(p)
        return p

    def deliver(self, src: MemoryCanPort, fid: int, data: bytes, t: float | None = None) -> None:
        if t is None:
            t = asyncio.get_running_loop().time()
        for tap in self.taps:
            tap(src, t, fid, data)
        for p in self.ports:
            if p is not src and not p.closed:
                p._queue.put_nowait((t, fid, data))
        if self.loggers:
            msg = can.Message(timestamp=t + self.wall_offset, arbitration_id=fid, data=data,
                              is_extended_id=False, channel=self.channel)
            for lg in self.loggers:
                lg.on_message_received(msg)


class MemoryCanPort(CanPort):
    def __init__(self, bus: MemoryCanBus, name: str) -> None:
        super().__init__()
        self.bus = bus
        self.name = name
        self.closed = False

    def send(self, arbitration_id: int, data: bytes) -> None:
        self.sent += 1
        self.bus.deliver(self, arbitration_id, bytes(data))

    def close(self) -> None:
        self.closed = True


class CanGateway:
    """Joins an in-process bus to a python-can bus through ONE port (one reader thread):
    frames sent on the memory bus go out on python-can, frames from python-can are
    delivered on the memory bus with their bus time.  The rig's nodes share it, so a frame
    wakes one reader thread of the rig instead of one per node."""

    def __init__(self, memory: MemoryCanBus, external: PythonCanPort) -> None:
        self.memory = memory
        self.external = external
        self.port = memory.port(f"{external.name}-gateway")  # no spaces: a log channel name
        memory.taps.append(self._out)
        self._task = asyncio.ensure_future(self._in())

    def _out(self, src: MemoryCanPort, t: float, fid: int, data: bytes) -> None:
        if src is not self.port:
            self.external.send(fid, data)

    async def _in(self) -> None:
        while True:
            t, fid, data = await self.external.recv()
            self.port.sent += 1
            self.memory.deliver(self.port, fid, data, t)

    async def close(self) -> None:
        self._task.cancel()
        try:
            await self._task
        except (asyncio.CancelledError, Exception):  # noqa: BLE001
            pass
        self.external.close()


class PythonCanPort(CanPort):
    """A python-can bus as a port.  A frame is stamped with the time the bus gives it (its
    send time on the virtual interface, the driver's receive time on hardware) mapped onto
    time.monotonic(), or with the reader's own time when the bus gives none."""

    def __init__(self, bus: can.BusABC, name: str) -> None:
        super().__init__()
        self.bus = bus
        self.name = name
        self._loop = asyncio.get_running_loop()
        self._offset = time.monotonic() - time.time()  # bus stamps are time.time()
        self._stop = threading.Event()
        # frames reach the loop promptly when the GIL is handed over often: the command
        # line sets that (tools.process.prompt_gil), not a port
        self._thread = threading.Thread(target=self._reader, daemon=True, name=f"can {name}")
        self._thread.start()

    def _reader(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.05)
            except can.CanError:
                return
            if msg is None or msg.is_error_frame or msg.is_remote_frame:
                continue
            now = time.monotonic()
            t = msg.timestamp + self._offset if msg.timestamp else now
            frame = (min(t, now), msg.arbitration_id, bytes(msg.data))
            try:
                self._loop.call_soon_threadsafe(self._queue.put_nowait, frame)
            except RuntimeError:
                return

    def send(self, arbitration_id: int, data: bytes) -> None:
        self.sent += 1
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data,
                                  is_extended_id=False))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.bus.shutdown()
