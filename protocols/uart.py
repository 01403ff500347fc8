"""The UART timing model of ICD section 1 (pure).

Receive::   a_j = max(r_j, a_(j-1)) + T_byte      (paced: a pty has no baud rate)
            a_j = r_j                            (hardware: the UART already did it)
Transmit::  byte k of a reply whose first start bit is at s completes at
            s + (k+1) * T_byte, on an absolute schedule; a reply never starts
            before the previous reply on the same port has ended.
"""

from __future__ import annotations

import math

from .errors import ConfigError
from .icd import BAUD, BITS_PER_BYTE, t_byte


class UartRx:
    """Completion times of received bytes."""

    def __init__(self, baud: int = BAUD, paced: bool = True) -> None:
        self.t_byte = t_byte(baud)
        self.paced = paced
        self._last = float("-inf")

    def arrive(self, n: int, r: float) -> list[float]:
        """``n`` bytes read at time ``r``: their completion times a_j."""
        if not self.paced:
            return [r] * n
        if n <= 0:
            return []
        t = self.t_byte
        a = (r if r > self._last else self._last) + t  # after the first byte, a_j > r
        out = [a]
        for _ in range(n - 1):
            a += t
            out.append(a)
        self._last = a
        return out


class UartTx:
    """Absolute transmit schedule of replies on one port."""

    def __init__(self, baud: int = BAUD, paced: bool = True) -> None:
        self.t_byte = t_byte(baud)
        self.paced = paced
        self.busy_until = float("-inf")

    def schedule(self, n: int, s: float) -> list[float]:
        """Completion times of the ``n`` bytes of a reply wanted to start at ``s``.

        The start is pushed back to the end of the previous reply if that is
        still going out.
        """
        s = max(s, self.busy_until)
        if self.paced:
            times = [s + (k + 1) * self.t_byte for k in range(n)]
        else:
            times = [s] * n
        if n:
            self.busy_until = s + n * self.t_byte
        return times


def resample(data: bytes, tx_baud: int, rx_baud: int) -> tuple[bytes, list[float], int]:
    """What a UART at ``rx_baud`` makes of ``data`` sent back to back at ``tx_baud`` (8N1).

    The line is high when idle; each byte is a start bit (low), 8 data bits LSB first and
    a stop bit (high), 1/tx_baud each.  The receiver waits for a falling edge, takes the
    start bit there, samples the middle of each of its own bit times (start, 8 data,
    stop) and delivers the byte if the stop bit reads high; a low stop bit is a framing
    error: the byte is dropped and counted, and the receiver waits for the line to go
    high before it hunts again.  Exact (rational) sample times: a sample on a bit boundary
    reads the bit that begins there.  Returns the bytes, each one's completion time (its
    stop-bit sample, seconds from the first start bit) and the number of framing errors.
    With equal rates the bytes come out unchanged."""
    from fractions import Fraction

    if tx_baud == rx_baud:
        return bytes(data), [(k + 1) * BITS_PER_BYTE / rx_baud for k in range(len(data))], 0
    n_bits = len(data) * BITS_PER_BYTE

    def level(j: int) -> int:  # the line during transmitter bit j
        if j < 0 or j >= n_bits:
            return 1
        k, b = divmod(j, BITS_PER_BYTE)
        if b == 0:
            return 0
        if b == 9:
            return 1
        return (data[k] >> (b - 1)) & 1

    ratio = Fraction(tx_baud, rx_baud)  # transmitter bits per receiver bit
    out, times, errors = bytearray(), [], 0
    j = 0  # hunt for a falling edge from transmitter bit j
    while j < n_bits:
        if not (level(j) == 0 and level(j - 1) == 1):
            j += 1
            continue

        def sample(k: int, edge: int = j) -> int:  # receiver bit k of the frame at ``edge``
            return level(int(edge + (Fraction(2 * k + 1, 2) * ratio)))
        if sample(0) != 0:  # a glitch, not a start bit
            j += 1
            continue
        value = sum(sample(1 + i) << i for i in range(8))
        stop_at = Fraction(j) + Fraction(19, 2) * ratio  # in transmitter bits
        j = int(stop_at) + 1  # hunt again after the stop-bit sample
        if sample(9):
            out.append(value)
            times.append(float(stop_at / tx_baud))
        else:
            errors += 1
            while j < n_bits and level(j) == 0:  # a low stop bit: wait for the line high
                j += 1
    return bytes(out), times, errors


# -- the adapter between the boards' wire and the master's program --------------------------
USB_FRAME_S = 0.001  # USB full speed: bulk transfers go on 1 ms frames
FTDI_PACKET_DATA = 62  # a 64-byte bulk packet less FTDI's 2 modem-status bytes
CHAR_TIMEOUT_CHARS = 4  # a 16550's receive FIFO: the timeout interrupt after 4 idle chars


class Adapter:
    """When the master's program gets each byte a board sent, and when a byte it wrote
    reaches the board's wire, through what sits between (docs/protocol.md, "Adapters"):

    ``none`` (``trigger=N``, default 1): a motherboard 16550A.  Its receive FIFO raises an
        interrupt when ``N`` bytes are in it, or 4 character times after the last byte
        with fewer; trigger 1 hands every byte over as it completes.  Linux's 8250 driver
        sets 8 (``rx_trig_bytes``): a 7-byte reply then reaches the program 4 T_byte late.
    ``ftdi`` (``latency=MS``, default 16): an FT232-style bridge.  Received bytes wait in
        its buffer until 62 of them fill a USB packet or its latency timer (free running,
        every ``latency`` ms) expires; both directions ride 1 ms USB frames.
    """

    def __init__(self, name: str = "none", *, latency_s: float = 0.016, trigger: int = 1
                 ) -> None:
        if name not in ADAPTERS:
            raise ConfigError(f"unknown adapter {name!r}; known: {', '.join(ADAPTERS)}")
        self.name = name
        self.latency_s = latency_s
        self.trigger = trigger

    @property
    def changes_timing(self) -> bool:
        return not (self.name == "none" and self.trigger <= 1)

    def describe(self) -> str:
        if self.name == "ftdi":
            return f"ftdi (latency timer {self.latency_s * 1000:g} ms)"
        return f"none (16550A, receive FIFO trigger {self.trigger})"

    def to_host(self, times: list[float], t_byte: float) -> list[float]:
        """For a reply's bytes complete on the wire at ``times``: when the program has each."""
        if not times:
            return []
        if self.name == "none":
            n, out = self.trigger, []
            if n <= 1:
                return list(times)
            full = len(times) - len(times) % n  # bytes that reach the trigger level
            for k in range(len(times)):
                if k < full:
                    out.append(times[(k // n) * n + n - 1])
                else:  # the rest: the character timeout after the last byte
                    out.append(times[-1] + CHAR_TIMEOUT_CHARS * t_byte)
            return out
        out, count, tick = [], 0, None
        lat = self.latency_s
        for t in times:
            nxt = math.ceil(t / lat - 1e-9) * lat  # the latency timer's next expiry
            if tick is None or t > tick:
                tick, count = nxt, 0
            count += 1
            out.append(t if count >= FTDI_PACKET_DATA else tick)
            if count >= FTDI_PACKET_DATA:
                tick = None
        return [math.ceil(t / USB_FRAME_S - 1e-9) * USB_FRAME_S for t in out]

    def to_device(self, t: float) -> float:
        """A byte the program wrote at ``t``: when the adapter's UART can start it."""
        if self.name == "none":
            return t
        return math.ceil(t / USB_FRAME_S - 1e-9) * USB_FRAME_S


ADAPTERS = ("none", "ftdi")


def parse_adapter(spec: str) -> Adapter:
    """``none``, ``none:trigger=8``, ``ftdi``, ``ftdi:latency=1``; ConfigError if bad."""
    name, _, opts = spec.partition(":")
    kw: dict[str, float | int] = {}
    for opt in filter(None, opts.split(",")):
        key, sep, value = opt.partition("=")
        try:
            if name == "ftdi" and key == "latency" and sep:
                ms = float(value)
                if not 1 <= ms <= 255:
                    raise ValueError
                kw["latency_s"] = ms / 1000
            elif name == "none" and key == "trigger" and sep:
                n = int(value)
                if n not in (1, 4, 8, 14):
                    raise ValueError
                kw["trigger"] = n
            else:
                raise KeyError(key)
        except KeyError:
            raise ConfigError(f"--adapter {spec!r}: {name} has no option {key!r} "
                              f"(ftdi:latency=MS, none:trigger=N)") from None
        except ValueError:
            raise ConfigError(f"--adapter {spec!r}: ftdi's latency timer is 1-255 ms, a 16550's "
                              f"trigger level 1, 4, 8 or 14") from None
    return Adapter(name, **kw)  # type: ignore[arg-type]
