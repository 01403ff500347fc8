"""Incremental, sans-I/O deframer shared by every serial stream of the ICD.

Recovery rules (ICD section 2, applied to every framed stream)::

    HUNT     byte is a known header  -> COLLECT(len = table[header])
             any other byte          -> discarded (StrayBytesDiscarded)
    COLLECT  byte appended; when len bytes are held:
               sum == 0 mod 256      -> FrameReceived, back to HUNT
               otherwise             -> ChecksumFailed, drop ONLY the first
                                        byte, re-hunt through the rest
             no byte for gap_timeout -> FrameTimedOut (partial dropped)

When a partial frame is dropped (gap timeout, or the caller's ``reset`` at a
reply deadline), any complete, valid shorter frame inside it is still
delivered: with board II's variable lengths a stray header (C1 wants nine
bytes) can swallow a whole short reply (a 3-byte NAK).  What is left is
dropped; nothing of it starts a new partial frame.

The buffer never holds more than one frame's length, so memory is bounded
whatever the input.  ``feed`` never raises on line noise: any byte sequence
gives events.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from .checksum import frame_ok
from .errors import RemoteProtocolError
from .events import ChecksumFailed, Event, FrameReceived, FrameTimedOut, StrayBytesDiscarded


class Deframer:
    """Turns bytes with completion times into frame and error events."""

    def __init__(
        self,
        lengths: Mapping[int, int],
        decode: Callable[[bytes], Any],
        gap_timeout_s: float | None = None,
        check: Callable[[bytes], bool] = frame_ok,
    ) -> None:
        if not lengths or any(n < 2 for n in lengths.values()):
            raise ValueError("every frame needs a header and a check byte")
        self._lengths = dict(lengths)
        self._decode = decode
        self._gap = gap_timeout_s
        self._check = check
        self._buf = bytearray()
        self._need = 0
        self._last_t = 0.0
        self._stray = bytearray()
        self._stray_t = 0.0

    @property
    def gap_timeout_s(self) -> float | None:
        return self._gap

    @property
    def holding(self) -> bool:
        """A partial frame is held."""
        return bool(self._buf)

    @property
    def pending(self) -> bytes:
        """Bytes of the partial frame held now (at most one frame length)."""
        return bytes(self._buf)

    def completes(self, b: int) -> bool:
        """Would feeding byte ``b`` now complete a frame candidate (a checksum decision)?"""
        if self._buf:
            return len(self._buf) + 1 >= self._need
        return self._lengths.get(b) == 1

    def quiet(self, data: bytes | bytearray) -> int:
        """How many leading bytes of ``data`` would be taken without completing a frame
        candidate (no checksum decision, no event but stray bytes): a receiver may feed
        them at once, before their time.  Exact: only a completed candidate can fail."""
        held, need = len(self._buf), self._need
        for i, b in enumerate(data):
            if held == 0:
                n = self._lengths.get(b)
                if n is None:
                    continue  # a stray byte: discarded, nothing completes
                need = n
            held += 1
            if held >= need:
                return i
        return len(data)

    def next_deadline(self) -> float | None:
        """When ``handle_timer`` must be called to drop a partial frame, or None: the first
        instant (float) past the gap.  A gap of exactly ``gap_timeout_s`` is no timeout, in
        this path as in a byte's (``_byte``): both ask ``t > last + gap``."""
        if self._buf and self._gap is not None:
            return math.nextafter(self._last_t + self._gap, math.inf)
        return None

    def handle_timer(self, now: float) -> list[Event]:
        deadline = self.next_deadline()
        if deadline is None or now < deadline:
            return []
        out: list[Event] = []
        self._drop_partial(out, self._last_t + self._gap)  # type: ignore[operator]
        return out

    def reset(self) -> list[Event]:
        """Drop any partial frame now (the caller gave up waiting); report what was dropped."""
        out: list[Event] = []
        self._flush_stray(out)
        if self._buf:
            self._drop_partial(out, self._last_t)
        return out

    def feed(self, data: bytes | bytearray, times: float | Sequence[float]) -> list[Event]:
        """Feed bytes; ``times`` is one time for all, or one completion time per byte."""
        out: list[Event] = []
        if isinstance(times, (int, float)):
            t = float(times)
            start = self._whole_frames(data, t, out) if not self._buf else 0
            if start == len(data):
                return out
            data = data[start:]
            seq: Sequence[float] = [t] * len(data)
        else:
            seq = times
            if len(seq) != len(data):
                raise ValueError("one completion time per byte")
        for b, t in zip(data, seq, strict=True):
            self._byte(b, t, out)
        self._flush_stray(out)
        return out

    def _whole_frames(self, data: bytes | bytearray, t: float, out: list[Event]) -> int:
        """With no partial frame held and one time for all bytes (a reader's chunk): take
        the good frames at the start of ``data`` whole, as the byte-by-byte hunt would
        (every byte at ``t``: no gap inside them).  Returns how many bytes were taken;
        from the first byte that is not the start of a good frame, the hunt goes on."""
        i, n = 0, len(data)
        lengths, check = self._lengths, self._check
        while i < n:
            need = lengths.get(data[i])
            if need is None or i + need > n:
                break
            raw = data if (i == 0 and need == n and type(data) is bytes) else bytes(
                data[i:i + need])
            if not check(raw):
                break
            frame = self._try_decode(raw)
            if frame is None:
                break
            self._flush_stray(out)
            out.append(FrameReceived(frame, raw, t))
            i += need
        return i

    def feed_byte(self, b: int, t: float) -> list[Event]:
        """``feed(bytes([b]), t)`` without building the sequences (a board's receiver)."""
        out: list[Event] = []
        self._byte(b, t, out)
        if self._stray:
            self._flush_stray(out)
        return out

    # -- internals ---------------------------------------------------------
    def _byte(self, b: int, t: float, out: list[Event]) -> None:
        if self._buf and self._gap is not None and t > self._last_t + self._gap:
            self._flush_stray(out)
            self._drop_partial(out, self._last_t + self._gap)
        buf = self._buf
        if buf:
            n = len(buf) + 1
            if n < self._need:  # a byte inside a frame: most bytes
                buf.append(b)
                self._last_t = t
                return
            if n == self._need:  # the last byte of a candidate: a good frame, usually
                raw = bytes(buf) + bytes((b,))
                frame = self._try_decode(raw) if self._check(raw) else None
                if frame is not None:
                    buf.clear()
                    self._last_t = t
                    out.append(FrameReceived(frame, raw, t))
                    return
        self._push(b, t, out)

    def _push(self, b: int, t: float, out: list[Event]) -> None:
        work = [b]
        while work:
            byte = work.pop(0)
            if not self._buf:
                need = self._lengths.get(byte)
                if need is None:
                    if not self._stray:
                        self._stray_t = t
                    self._stray.append(byte)
                    continue
                self._flush_stray(out)
                self._need = need
            self._buf.append(byte)
            self._last_t = t
            if len(self._buf) < self._need:
                continue
            raw = bytes(self._buf)
            self._buf.clear()
            frame = self._try_decode(raw) if self._check(raw) else None
            if frame is not None:
                out.append(FrameReceived(frame, raw, t))
            else:
                out.append(ChecksumFailed(raw, t))
                work[:0] = raw[1:]

    def _drop_partial(self, out: list[Event], t: float) -> None:
        raw = bytes(self._buf)
        self._buf.clear()
        out.append(FrameTimedOut(raw, t))
        i = 1
        while i < len(raw):
            n = self._lengths.get(raw[i])
            cand = raw[i:i + n] if n is not None else b""
            frame = (self._try_decode(cand) if n is not None and i + n <= len(raw)
                     and self._check(cand) else None)
            if frame is not None:
                out.append(FrameReceived(frame, cand, t))
                i += n  # type: ignore[operator]
            else:
                i += 1

    def _try_decode(self, raw: bytes) -> Any:
        """The decoded frame, or None when the codec refuses it (counted as a bad frame):
        whatever the check rule, the deframer never raises."""
        try:
            return self._decode(raw)
        except RemoteProtocolError:
            return None

    def _flush_stray(self, out: list[Event]) -> None:
        if self._stray:
            out.append(StrayBytesDiscarded(bytes(self._stray), self._stray_t))
            self._stray.clear()
