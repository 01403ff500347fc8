"""Events emitted by the deframers: past participles, each with its time.

``t`` is the completion time of the last byte involved, in seconds on the
clock of whoever fed the bytes (wire-completion times on the board side,
read times on the master side).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Generic, TypeVar

F = TypeVar("F")


@dataclass(frozen=True, slots=True)
class FrameReceived(Generic[F]):
    """A frame with a good CHK, decoded: ``frame`` is the codec's value (``board1.Command``,
    ``board1.Reply``, ``board2.Reply``)."""

    frame: F
    raw: bytes
    t: float


@dataclass(frozen=True, slots=True)
class ChecksumFailed:
    """A full-length candidate frame whose bytes do not sum to 0 mod 256.

    Only its first byte is dropped; the hunt resumes at the next byte.
    """

    raw: bytes
    t: float


@dataclass(frozen=True, slots=True)
class FrameTimedOut:
    """A partial frame dropped because no new byte came within the gap timeout."""

    raw: bytes
    t: float


@dataclass(frozen=True, slots=True)
class StrayBytesDiscarded:
    """Bytes skipped while hunting for a frame header."""

    raw: bytes
    t: float


Event = FrameReceived[Any] | ChecksumFailed | FrameTimedOut | StrayBytesDiscarded
