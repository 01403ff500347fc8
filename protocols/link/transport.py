"""Byte transports: a pty pair, any pyserial port or URL, an in-memory pair.

Each carries bytes and stamps each chunk read with the loop time at which it
was read.  ``paced`` tells the emulator whether it must make the wire timing
itself (pty, socket, memory: the bytes arrive at once) or whether a real UART
does it (a real serial device).  They hold no protocol logic.
"""

from __future__ import annotations

import asyncio
import os
import stat
import termios
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from typing import Any

import serial

from ..errors import LinkError, PortBusy
from ..icd import BAUD

Chunk = tuple[bytes, float]


class Transport:
    """Base: a queue of (bytes, read time) chunks and a write method."""

    name: str = "?"
    paced: bool = True

    def __init__(self) -> None:
        # a deque and the waiting readers' futures, not an asyncio.Queue: a read with data
        # queued returns without a future, and a deadline is one loop timer, not a Timeout
        self._chunks: deque[Chunk] = deque()
        self._waiters: list[asyncio.Future[None]] = []
        self._error: LinkError | None = None
        self.closed = False
        # when set, chunks go to it from the reader callback itself instead of the queue
        # (the tap forwards in the same loop iteration); read() then only reports failure
        self.listener: Callable[[bytes, float], None] | None = None

    def _deliver(self, data: bytes, t: float) -> None:
        if self.listener is not None:
            self.listener(data, t)
        else:
            self._put(data, t)

    def _put(self, data: bytes, t: float) -> None:
        self._chunks.append((data, t))
        self._wake()

    def _wake(self) -> None:
        for w in self._waiters:
            if not w.done():
                w.set_result(None)

    async def read(self) -> Chunk:
        """Next chunk of bytes with its read time; LinkError when the port went away."""
        chunk = await self.read_until(None)
        assert chunk is not None
        return chunk

    async def read_until(self, deadline: float | None) -> Chunk | None:
        """Like ``read``, or None once the loop's clock has reached ``deadline`` with no
        chunk queued that was read before it (a later one stays queued, for the next
        read): a chunk that came in time counts even if its reader was busy elsewhere."""
        chunks = self._chunks
        if chunks and (deadline is None or chunks[0][1] < deadline):
            return chunks.popleft()  # the usual case when the reply is already in
        loop = asyncio.get_running_loop()
        while True:
            if chunks and (deadline is None or chunks[0][1] < deadline):
                return chunks.popleft()
            if deadline is not None and loop.time() >= deadline:
                return None
            if self._error is not None:
                raise self._error
            fut = loop.create_future()
            self._waiters.append(fut)
            timer = None if deadline is None else loop.call_at(deadline, _expire, fut)
            try:
                await fut
            finally:
                self._waiters.remove(fut)
                if timer is not None:
                    timer.cancel()

    def read_nowait(self) -> list[Chunk]:
        out = list(self._chunks)
        self._chunks.clear()
        return out

    def write(self, data: bytes) -> None:
        raise NotImplementedError

    def line_baud(self) -> int | None:
        """The line rate the other side set, where a transport can tell (a pty)."""
        return None

    def close(self) -> None:
        self.closed = True

    def _fail(self, message: str) -> None:
        if self._error is None:
            self._error = LinkError(message, port=self.name)
            self._wake()


def _expire(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


class MemoryTransport(Transport):
    """One end of an in-process null modem; ``hook`` may drop, split or corrupt writes."""

    def __init__(self, name: str, hook: Callable[[bytes], bytes] | None = None) -> None:
        super().__init__()
        self.name = name
        self.peer: MemoryTransport | None = None
        self.hook = hook
        self._loop: asyncio.AbstractEventLoop | None = None

    def write(self, data: bytes) -> None:
        if self.closed:
            raise LinkError(f"{self.name}: closed", port=self.name)
        if self.hook is not None:
            data = self.hook(data)
        peer = self.peer
        if data and peer is not None and not peer.closed:
            loop = self._loop
            if loop is None or not loop.is_running():  # the first write, or a new loop
                loop = self._loop = asyncio.get_running_loop()
            peer._deliver(bytes(data), loop.time())

    def close(self) -> None:
        if self.closed:
            return
        super().close()
        if self.peer is not None:
            self.peer._fail(f"{self.peer.name}: the other end closed")


def memory_pair(name_a: str = "a", name_b: str = "b") -> tuple[MemoryTransport, MemoryTransport]:
    a, b = MemoryTransport(name_a), MemoryTransport(name_b)
    a.peer, b.peer = b, a
    return a, b


#: termios speed constants to baud rates (B9600 -> 9600, ...)
_SPEEDS = {getattr(termios, n): int(n[1:]) for n in dir(termios)
           if n.startswith("B") and n[1:].isdigit() and int(n[1:]) > 0}


class PtyTransport(Transport):
    """The emulator's side of a fresh pseudo-terminal; users open ``path``."""

    paced = True

    def __init__(self, baud: int = BAUD) -> None:
        """The line starts at ``baud`` (a new pty is at 38400): a program that opens it and
        sets no rate is at the board's, as on a serial port that was left at it."""
        super().__init__()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave, termios.TCSANOW)
        attrs = termios.tcgetattr(self._slave)
        attrs[3] &= ~(termios.ECHO | termios.ICANON)
        speed = getattr(termios, f"B{baud}", None)
        if speed is not None:
            attrs[4] = attrs[5] = speed
        termios.tcsetattr(self._slave, termios.TCSANOW, attrs)
        self.path = os.ttyname(self._slave)
        self.name = self.path
        os.set_blocking(self._master, False)
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self._master, self._on_readable)
        self._out = bytearray()

    def line_baud(self) -> int | None:
        """The rate the program on ``path`` set (tcgetattr reads the slave's settings from
        either side; a pty carries the number, not the timing).  None if unreadable."""
        try:
            return _SPEEDS.get(termios.tcgetattr(self._master)[5])
        except (termios.error, OSError):
            return None

    def _on_readable(self) -> None:
        try:
            data = os.read(self._master, 4096)
        except BlockingIOError:
            return
        except OSError as e:
            self._loop.remove_reader(self._master)
            self._fail(f"{self.path}: {e.strerror}")
            return
        if data:
            self._deliver(data, self._loop.time())

    def write(self, data: bytes) -> None:
        if self.closed:
            raise LinkError(f"{self.path}: closed", port=self.path)
        if self._out:
            self._out += data
            return
        try:
            n = os.write(self._master, data)
        except BlockingIOError:
            n = 0
        if n < len(data):
            self._out += data[n:]
            self._loop.add_writer(self._master, self._on_writable)

    def _on_writable(self) -> None:
        try:
            n = os.write(self._master, self._out)
        except BlockingIOError:
            return
        del self._out[:n]
        if not self._out:
            self._loop.remove_writer(self._master)

    def close(self) -> None:
        if self.closed:
            return
        super().close()
        self._loop.remove_reader(self._master)
        self._loop.remove_writer(self._master)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


_UART_MAJORS = {4, 166, 188, 204}  # ttyS, ttyACM, ttyUSB, ttyAMA and other SoC UARTs
_UART_NAMES = ("ttyS", "ttyUSB", "ttyACM", "ttyAMA", "ttymxc", "ttyO", "ttyTHS")


def _is_real_uart(path: str) -> bool:
    """A serial driver's character device: its UART paces bytes itself."""
    try:
        st = os.stat(path)
    except OSError:
        return False
    if not stat.S_ISCHR(st.st_mode):
        return False
    name = os.path.basename(os.path.realpath(path))
    return os.major(st.st_rdev) in _UART_MAJORS or name.startswith(_UART_NAMES)


class SerialTransport(Transport):
    """Any pyserial port: a device path (pty or /dev/ttyS*) or a URL (loop://, socket://, ...)."""

    def __init__(self, url: str, baud: int = BAUD, paced: bool | None = None) -> None:
        super().__init__()
        self.name = url
        try:
            try:
                self._ser = open_serial(url, baudrate=baud, timeout=0, write_timeout=2.0)
            except NotImplementedError:  # rfc2217:// has no write timeout
                self._ser = open_serial(url, baudrate=baud, timeout=0)
        except PortBusy:
            raise
        except (serial.SerialException, ValueError, OSError) as e:
            raise LinkError(f"cannot open {url}: {_reason(e)}", port=url) from e
        self.paced = (not _is_real_uart(url)) if paced is None else paced
        self._loop = asyncio.get_running_loop()
        self._thread: threading.Thread | None = None
        fd = None
        try:
            fd = self._ser.fileno()
        except (AttributeError, NotImplementedError, serial.SerialException, OSError):
            fd = None
        if fd is not None and not getattr(self._loop, "virtual", False):
            self._fd = fd
            self._loop.add_reader(fd, self._on_readable)
        else:
            self._fd = None
            self._ser.timeout = 0.005
            self._thread = threading.Thread(target=self._reader_thread, daemon=True,
                                            name=f"serial-reader {url}")
            self._thread.start()

    def _on_readable(self) -> None:
        # os.read on the (non-blocking) fd pyserial opened: one system call, where
        # pyserial's read adds an ioctl and a select (about 30 us a wake-up)
        try:
            data = os.read(self._fd, 4096)
            if not data:
                raise serial.SerialException("device reports readiness to read but returned "
                                             "no data (device disconnected?)")
        except BlockingIOError:
            return
        except (serial.SerialException, OSError) as e:
            self._loop.remove_reader(self._fd)
            self._fail(f"{self.name} went away: {_reason(e)}")
            return
        self._deliver(data, self._loop.time())

    def _reader_thread(self) -> None:
        while not self.closed:
            try:
                n = self._ser.in_waiting
                data = self._ser.read(max(1, n))
            except Exception as e:  # noqa: BLE001 - any backend failure ends the link
                if not self.closed:
                    self._loop.call_soon_threadsafe(self._fail,
                                                    f"{self.name} went away: {_reason(e)}")
                return
            if data:
                t = time.monotonic()
                try:
                    self._loop.call_soon_threadsafe(self._deliver, data, t)
                except RuntimeError:
                    return

    def write(self, data: bytes) -> None:
        if self.closed:
            raise LinkError(f"{self.name}: closed", port=self.name)
        try:
            self._ser.write(data)
        except (serial.SerialException, OSError) as e:
            self._fail(f"{self.name} went away: {_reason(e)}")
            raise self._error from e  # type: ignore[misc]

    def close(self) -> None:
        if self.closed:
            return
        super().close()
        if self._fd is not None:
            try:
                self._loop.remove_reader(self._fd)
            except (ValueError, OSError):
                pass
        try:
            self._ser.close()
        except Exception:  # noqa: BLE001
            pass


def open_serial(url: str, **kw: Any) -> serial.SerialBase:
    """``serial.serial_for_url``, a device opened exclusively (flock, as pyserial does it):
    a second master, or a rig and a master on the same real port, gets ``PortBusy`` naming
    who holds it.  A URL (socket://, rfc2217://...) has no lock to take."""
    try:
        return serial.serial_for_url(url, **kw, **({} if "://" in url else {"exclusive": True}))
    except (serial.SerialException, OSError) as e:
        if "exclusively lock" not in str(e):
            raise
        holders = lock_holders(url)
        who = ", ".join(f"PID {p} ({_cmdline(p)})" for p in holders) or "another process"
        raise PortBusy(f"{url} is in use by {who}", port=url, holders=tuple(holders)) from e


def lock_holders(path: str) -> list[int]:
    """PIDs holding a flock on ``path`` (from /proc/locks, matched by device and inode)."""
    try:
        st = os.stat(path)
        with open("/proc/locks") as f:
            lines = f.read().splitlines()
    except OSError:
        return []
    want = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    pids = []
    for ln in lines:
        parts = ln.split()
        # "1: FLOCK  ADVISORY  WRITE 9098 00:1b:3 0 EOF" (a "->" marks a blocked waiter)
        if len(parts) >= 6 and parts[1] == "FLOCK" and parts[5] == want and "->" not in ln:
            pids.append(int(parts[4]))
    return pids


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            words = f.read().split(b"\0")
    except OSError:
        return "?"
    parts = [" ".join(w.decode(errors="replace").split()) for w in words if w]
    if not parts:
        return "?"
    parts[0] = os.path.basename(parts[0])  # the interpreter's name, not its whole path
    out = ""
    for w in parts:  # whole words: a command line cut mid-word misleads
        if out and len(out) + 1 + len(w) > 160:
            return out + " ..."
        out = f"{out} {w}" if out else w
    return out


def _reason(e: BaseException) -> str:
    s = str(e)
    if isinstance(e, OSError) and e.strerror:
        s = e.strerror
    return s.split("\n")[0] or type(e).__name__
