"""A master-side client written from ../shared/ICD.md alone: it imports nothing of ours.

Frames are built and checked by hand from the ICD's tables, so these tests
certify the boards against the contract, not against our own codecs.
"""

from __future__ import annotations

import asyncio
import os
import termios
import time
import tty


def chk(data: bytes) -> int:
    return (-sum(data)) & 0xFF


def command(seq: int, dir1=0, dir2=0, brake=0, zero=0, pwm1=0, pwm2=0) -> bytes:
    ctrl = (seq << 4) | (zero << 3) | (brake << 2) | (dir2 << 1) | dir1
    body = bytes([0xA5, ctrl, pwm1, pwm2])
    return body + bytes([chk(body)])


def forward(seq: int, pwm: int = 200) -> bytes:
    return command(seq, dir1=1, dir2=0, pwm1=pwm, pwm2=pwm)


def parse_reply1(b: bytes) -> dict:
    assert len(b) == 7 and b[0] == 0x5A and sum(b) % 256 == 0, b.hex()
    assert b[1] & 0x0C == 0
    return {"seq": b[1] >> 4, "wdt": b[1] & 1, "cerr": (b[1] >> 1) & 1,
            "enc1": (b[2] << 8) | b[3], "enc2": (b[4] << 8) | b[5]}


def s16(hi: int, lo: int) -> int:
    v = (hi << 8) | lo
    return v - 65536 if v >= 32768 else v


REPLY2_LEN = {0x41: 9, 0x48: 5, 0x50: 7, 0x5A: 3, 0x56: 4}


def parse_reply2(b: bytes) -> dict:
    assert sum(b) % 256 == 0, b.hex()
    h = b[0]
    if h == 0xC1:
        return {"kind": "A", "hdg": (b[1] << 8) | b[2], "x": s16(b[3], b[4]), "y": s16(b[5], b[6]),
                "stat": b[7]}
    if h == 0xC2:
        return {"kind": "H", "hdg": (b[1] << 8) | b[2], "stat": b[3]}
    if h == 0xC3:
        return {"kind": "P", "x": s16(b[1], b[2]), "y": s16(b[3], b[4]), "stat": b[5]}
    if h == 0xC4:
        return {"kind": "Z", "stat": b[1]}
    if h == 0xC5:
        return {"kind": "V", "major": b[1], "minor": b[2]}
    if h == 0xCF:
        return {"kind": "NAK", "byte": b[1]}
    raise AssertionError(f"unknown header {b.hex()}")


def unwrap(prev: int, now: int) -> int:
    d = (now - prev) & 0xFFFF
    return d - 65536 if d >= 32768 else d


class Port:
    """A raw tty opened like a master would (8N1 raw, no echo)."""

    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd, termios.TCSANOW)
        self.buf = bytearray()

    def write(self, data: bytes) -> float:
        t = time.monotonic()
        os.write(self.fd, data)
        return t

    def drain(self) -> bytes:
        out = bytearray(self.buf)
        self.buf.clear()
        while True:
            try:
                chunk = os.read(self.fd, 256)
            except BlockingIOError:
                break
            if not chunk:
                break
            out += chunk
        return bytes(out)

    async def read_exactly(self, n: int, timeout: float = 0.1) -> bytes:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while len(self.buf) < n:
            left = deadline - loop.time()
            if left <= 0:
                break
            fut = loop.create_future()
            loop.add_reader(self.fd, lambda f=fut: f.done() or f.set_result(None))
            try:
                await asyncio.wait_for(fut, left)
            except TimeoutError:
                break
            finally:
                loop.remove_reader(self.fd)
            try:
                self.buf += os.read(self.fd, 256)
            except BlockingIOError:
                pass
        out = bytes(self.buf[:n])
        del self.buf[:n]
        return out

    async def exchange(self, req: bytes, n: int, timeout: float = 0.1) -> bytes:
        self.write(req)
        return await self.read_exactly(n, timeout)

    async def quiet(self, seconds: float) -> bytes:
        """Wait, then return (and drop) whatever arrived meanwhile."""
        await asyncio.sleep(seconds)
        return self.drain()

    def close(self) -> None:
        os.close(self.fd)
