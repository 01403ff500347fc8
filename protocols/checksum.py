"""The ICD section 1 check byte: the sum of all bytes of a frame, CHK included, is 0 mod 256."""

from __future__ import annotations

from collections.abc import Iterable


def chk(data: Iterable[int]) -> int:
    """Return the CHK byte for ``data`` (every byte of the frame except CHK)."""
    return (-sum(data)) & 0xFF


def frame_ok(frame: bytes | bytearray) -> bool:
    """True when ``frame`` (CHK included) sums to 0 modulo 256."""
    return (sum(frame) & 0xFF) == 0
