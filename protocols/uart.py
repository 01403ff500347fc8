"""The UART timing model of ICD section 1 (pure).

Receive::   a_j = max(r_j, a_(j-1)) + T_byte      (paced: a pty has no baud rate)
            a_j = r_j                            (hardware: the UART already did it)
Transmit::  byte k of a reply whose first start bit is at s completes at
            s + (k+1) * T_byte, on an absolute schedule; a reply never starts
            before the previous reply on the same port has ended.
"""

from __future__ import annotations

BITS_PER_BYTE = 10  # 8N1: start, 8 data, stop


def byte_time(baud: int) -> float:
    if not isinstance(baud, int) or isinstance(baud, bool) or baud <= 0:
        raise ValueError(f"baud rate must be a positive integer, got {baud!r}")
    return BITS_PER_BYTE / baud


class UartRx:
    """Completion times of received bytes."""

    def __init__(self, baud: int = 9600, paced: bool = True) -> None:
        self.t_byte = byte_time(baud)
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

    def __init__(self, baud: int = 9600, paced: bool = True) -> None:
        self.t_byte = byte_time(baud)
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
