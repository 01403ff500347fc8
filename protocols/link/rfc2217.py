"""RFC 2217 (telnet COM port control) servers for the emulated boards: pyserial's side.

Each server listens on ``host:port`` (127.0.0.1 unless told otherwise) and
bridges one client at a time to the board's pty with pyserial's
``rfc2217.PortManager`` doing the telnet and COM-port negotiation, as
pyserial's own ``examples/rfc2217_server.py`` does.  The board still paces its
bytes on the pty, so the wire timing model applies at the board; TCP adds its
own latency on top (measured on loopback: board I exchanges of 13.4-13.7 ms
against 13.3 ms on the pty).  A master elsewhere
opens ``rfc2217://host:port`` with no code change.
"""

from __future__ import annotations

import contextlib
import socket
import threading
from collections.abc import Callable

import serial
import serial.rfc2217

from ..errors import ConfigError
from ..icd import BAUD


class _PtySerial(serial.Serial):
    """A pty has no modem lines: report them as a null-modem cable would (CTS, DSR and CD
    up, no RI) and ignore RTS/DTR, instead of failing the ioctls."""

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    def _update_break_state(self) -> None:
        pass


class _Bridge:
    """One client: socket <-> pty through a PortManager (its ``write`` is our socket)."""

    def __init__(self, ser: serial.Serial, conn: socket.socket) -> None:
        self.ser = ser
        self.conn = conn
        self._lock = threading.Lock()
        self.alive = True
        self.pm = serial.rfc2217.PortManager(ser, self)

    def write(self, data: bytes) -> None:  # called by the PortManager and the reader
        with self._lock:
            self.conn.sendall(data)

    def _reader(self) -> None:
        while self.alive:
            try:
                data = self.ser.read(self.ser.in_waiting or 1)
                if data:
                    self.write(b"".join(self.pm.escape(data)))
            except (OSError, serial.SerialException):
                break
        self.alive = False

    def run(self) -> None:
        t = threading.Thread(target=self._reader, daemon=True, name="rfc2217-reader")
        t.start()
        try:
            while self.alive:
                try:
                    data = self.conn.recv(1024)
                except OSError:
                    break
                if not data:
                    break
                self.ser.write(b"".join(self.pm.filter(data)))
        finally:
            self.alive = False
            t.join(1.0)


class Rfc2217Server:
    def __init__(self, device: str, host: str, port: int, baud: int = BAUD,
                 log: Callable[[str], None] = lambda _m: None) -> None:
        self.device, self.host, self.port, self.baud, self.log = device, host, port, baud, log
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._bridge: _Bridge | None = None

    @property
    def url(self) -> str:
        host = self.host if ":" not in self.host else f"[{self.host}]"
        return f"rfc2217://{host}:{self.port}"

    def start(self) -> None:
        fam = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        s = socket.socket(fam, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((self.host, self.port))
        except OSError as e:
            s.close()
            raise ConfigError(f"--rfc2217: cannot listen on {self.host}:{self.port}: "
                              f"{e.strerror}") from None
        s.listen(1)
        s.settimeout(0.2)
        self.port = s.getsockname()[1]
        self._sock = s
        self._thread = threading.Thread(target=self._serve, daemon=True,
                                        name=f"rfc2217 {self.host}:{self.port}")
        self._thread.start()

    def _serve(self) -> None:
        assert self._sock is not None
        while not self._stop.is_set():
            try:
                conn, peer = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.settimeout(None)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.log(f"{self.url}: client {peer[0]}:{peer[1]} connected")
            try:
                ser = _PtySerial(self.device, self.baud, timeout=0.05)
            except (serial.SerialException, OSError) as e:
                self.log(f"{self.url}: cannot open {self.device}: {e}")
                conn.close()
                continue
            try:
                self._bridge = _Bridge(ser, conn)
                self._bridge.run()
            finally:
                self._bridge = None
                with contextlib.suppress(Exception):
                    ser.close()
                with contextlib.suppress(OSError):
                    conn.close()
            self.log(f"{self.url}: client {peer[0]}:{peer[1]} left")

    def stop(self) -> None:
        self._stop.set()
        if self._bridge is not None:
            self._bridge.alive = False
            with contextlib.suppress(OSError):
                self._bridge.conn.shutdown(socket.SHUT_RDWR)
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
        if self._thread is not None:
            self._thread.join(2.0)
