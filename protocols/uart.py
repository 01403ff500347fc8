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
