"""Fault injection on a board's port: seeded, off by default, every fault logged with its time.

Per port (``--fault com1:KEY=VALUE``, repeatable):

=============  ============================================================
drop=P         drop each byte (received and sent) with probability P
flip=P         flip one random bit of each byte with probability P
garbage=P      before a reply, with probability P, send 1-3 random bytes
split=P[@MS]   split a reply in two with a pause of MS ms (default 3) inside
delay=P[@MS]   delay a reply by MS ms (default 5) with probability P
freeze=S+D     from S to S+D seconds after start the board is hung: it
               ignores input and sends nothing, its outputs hold
hdg_invalid=S+D  the compass reports HDG_INVALID for the window (COM2)
pos_lost=S+D     the position sensor reports POS_LOST for the window (COM2)
=============  ============================================================
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np

from protocols import board1
from protocols.errors import ConfigError

PORTS = ("com1", "com2")
PROB_KEYS = ("drop", "flip", "garbage", "split", "delay")
WINDOW_KEYS = ("freeze", "hdg_invalid", "pos_lost")


@dataclass
class PortFaults:
    drop: float = 0.0
    flip: float = 0.0
    garbage: float = 0.0
    split: float = 0.0
    split_pause_s: float = 0.003
    delay: float = 0.0
    delay_s: float = 0.005
    freeze: list[tuple[float, float]] = field(default_factory=list)
    hdg_invalid: list[tuple[float, float]] = field(default_factory=list)
    pos_lost: list[tuple[float, float]] = field(default_factory=list)

    @property
    def any(self) -> bool:
        return bool(any(getattr(self, k) for k in PROB_KEYS + WINDOW_KEYS))


def parse_fault_specs(specs: list[str]) -> dict[str, PortFaults]:
    """``["com1:flip=0.01", "com2:freeze=5+2"]`` into faults per port; ConfigError if bad."""
    out = {p: PortFaults() for p in PORTS}
    for spec in specs:
        port, sep, rest = spec.partition(":")
        if not sep or port not in PORTS:
            raise ConfigError(f"--fault {spec!r}: expected com1:KEY=VALUE or com2:KEY=VALUE")
        key, sep, value = rest.partition("=")
        if not sep:
            raise ConfigError(f"--fault {spec!r}: expected KEY=VALUE after the port")
        pf = out[port]
        try:
            if key in PROB_KEYS:
                p, _, ms = value.partition("@")
                prob = float(p)
                if not 0.0 <= prob <= 1.0:
                    raise ConfigError(f"--fault {spec!r}: a probability is between 0 and 1, "
                                      f"got {p}")
                setattr(pf, key, prob)
                if ms:
                    pause = float(ms) / 1000.0
                    if not pause > 0:
                        raise ConfigError(f"--fault {spec!r}: the pause must be positive")
                    if key == "split":
                        pf.split_pause_s = pause
                    elif key == "delay":
                        pf.delay_s = pause
                    else:
                        raise ConfigError(f"--fault {spec!r}: @MS applies to split and delay")
            elif key in WINDOW_KEYS:
                a, _, d = value.partition("+")
                start, dur = float(a), float(d)
                if start < 0 or not dur > 0:
                    raise ConfigError(f"--fault {spec!r}: a window is START+DURATION seconds, "
                                      f"START >= 0 and DURATION > 0")
                if key != "freeze" and port != "com2":
                    raise ConfigError(f"--fault {spec!r}: {key} is a sensor fault of board II "
                                      f"(com2)")
                getattr(pf, key).append((start, dur))
            else:
                raise ConfigError(f"--fault {spec!r}: unknown fault {key!r}; known: "
                                  + ", ".join(PROB_KEYS + WINDOW_KEYS))
        except ValueError as e:
            if isinstance(e, ConfigError):
                raise
            raise ConfigError(f"--fault {spec!r}: not a number in {value!r}") from None
    return out


class FaultLog:
    """Every injected fault with its time (loop time, seconds); optionally as JSON lines."""

    def __init__(self, stream: IO[str] | None = None) -> None:
        self.entries: list[dict[str, Any]] = []
        self.stream = stream

    def add(self, t: float, port: str, fault: str, **detail: Any) -> None:
        e = {"t": round(t, 6), "port": port, "fault": fault, **detail}
        self.entries.append(e)
        if self.stream is not None:
            self.stream.write(json.dumps(e) + "\n")
            self.stream.flush()


class FaultInjector:
    def __init__(self, port: str, faults: PortFaults, rng: np.random.Generator, log: FaultLog,
                 t0: float) -> None:
        self.port = port
        self.f = faults
        self.rng = rng
        self.log = log
        self.t0 = t0

    def frozen(self, t: float) -> bool:
        rel = t - self.t0
        return any(a <= rel < a + d for a, d in self.f.freeze)

    def _bytes(self, data: bytes, times: list[float], direction: str
               ) -> tuple[bytes, list[float]]:
        if not (self.f.drop or self.f.flip):
            return data, times
        out, ts = bytearray(), []
        for b, t in zip(data, times, strict=True):
            if self.f.drop and self.rng.random() < self.f.drop:
                self.log.add(t, self.port, "drop", direction=direction, byte=b)
                continue
            if self.f.flip and self.rng.random() < self.f.flip:
                bit = int(self.rng.integers(8))
                self.log.add(t, self.port, "flip", direction=direction, byte=b, bit=bit)
                b ^= 1 << bit
            out.append(b)
            ts.append(t)
        return bytes(out), ts

    def rx(self, data: bytes, times: list[float]) -> tuple[bytes, list[float]]:
        return self._bytes(data, times, "rx")

    def tx(self, frame: bytes, start: float) -> list[tuple[bytes, float]]:
        if self.frozen(start):
            self.log.add(start, self.port, "freeze", suppressed=frame.hex())
            return []
        if self.f.delay and self.rng.random() < self.f.delay:
            self.log.add(start, self.port, "delay", ms=self.f.delay_s * 1000)
            start += self.f.delay_s
        data, _ = self._bytes(frame, [start] * len(frame), "tx")
        pieces: list[tuple[bytes, float]] = []
        if self.f.garbage and self.rng.random() < self.f.garbage:
            junk = bytes(self.rng.integers(0, 256, int(self.rng.integers(1, 4))).tolist())
            self.log.add(start, self.port, "garbage", data=junk.hex())
            pieces.append((junk, start))
        if self.f.split and len(data) > 1 and self.rng.random() < self.f.split:
            cut = int(self.rng.integers(1, len(data)))
            self.log.add(start, self.port, "split", at=cut, pause_ms=self.f.split_pause_s * 1000)
            pieces.append((data[:cut], start))
            pieces.append((data[cut:], -self.f.split_pause_s))  # relative: after the first part
        elif data:
            pieces.append((data, start))
        return pieces


class ScriptedFaults:
    """Faults set from outside at chosen moments (the master conformance suite, the pytest
    plugin): the same place in the board's runner as ``FaultInjector``, no randomness.

    The state applies to every reply until changed; ``flag_replies`` marks the next N
    replies of board I with the STAT bits in ``flags`` (``board1.STAT_WDT``/``STAT_CERR``),
    the checksum made good again, as a board that did trip would send them.  Every reply
    a fault touched is logged.
    """

    def __init__(self, port: str, log: FaultLog) -> None:
        self.port = port
        self.log = log
        self.silent = False  # no replies at all (the board hears but does not answer)
        self.delay_s = 0.0  # each reply starts this much later than the firmware would
        self.stray = b""  # bytes sent just before each reply
        self.flags = 0
        self.flag_replies = 0

    def frozen(self, t: float) -> bool:
        return False

    def rx(self, data: bytes, times: list[float]) -> tuple[bytes, list[float]]:
        return data, times

    def tx(self, frame: bytes, start: float) -> list[tuple[bytes, float]]:
        if self.silent:
            self.log.add(start, self.port, "silent", suppressed=frame.hex())
            return []
        if self.flag_replies and self.flags and frame[0] == board1.REPLY_SYNC:
            self.flag_replies -= 1
            b = bytearray(frame)
            b[1] |= self.flags
            b[-1] = (-sum(b[:-1])) & 0xFF
            frame = bytes(b)
            self.log.add(start, self.port, "flags", stat=b[1], frame=frame.hex())
        if self.delay_s:
            self.log.add(start, self.port, "delay", ms=round(self.delay_s * 1000, 3))
            start += self.delay_s
        if self.stray:
            self.log.add(start, self.port, "stray", data=self.stray.hex())
            return [(self.stray, start), (frame, -1e-9)]  # the reply right after them
        return [(frame, start)]


#: what a board's runner takes: seeded faults or scripted ones
BoardFaults = FaultInjector | ScriptedFaults
