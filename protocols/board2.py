"""COM2, board II (sensors): 1-byte requests and their replies (ICD section 3).

Requests are single bytes; every byte received is a request and is answered::

    'A' 0x41 -> C1 HDG_H HDG_L X_H X_L Y_H Y_L STAT CHK   (9 bytes)
    'H' 0x48 -> C2 HDG_H HDG_L STAT CHK                   (5 bytes)
    'P' 0x50 -> C3 X_H X_L Y_H Y_L STAT CHK               (7 bytes)
    'Z' 0x5A -> C4 STAT CHK                               (3 bytes) zero X and Y
    'V' 0x56 -> C5 MAJOR MINOR CHK                        (4 bytes) version 1.0
    other    -> CF BYTE CHK                               (3 bytes) NAK, echoes the byte

    HDG  uint16 big-endian, tenths of a degree clockwise from north, 0..3599
    X, Y int16 big-endian, 400 counts per inch, world-aligned, free-running
    STAT bit0 HDG_INVALID | bit1 POS_LOST | other bits zero

The master's receiver hunts for any of the six reply headers, collects that
reply's length, and on a bad CHK drops only the first byte (the rule of ICD
section 2, applied here too).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from enum import StrEnum

import construct as cs

from .codec import FrameCodec
from .framing import Deframer
from .icd import BOARD2_REPLY_LEN
from .numeric import wrap_pi

REQ_ALL = 0x41
REQ_HEADING = 0x48
REQ_POSITION = 0x50
REQ_ZERO = 0x5A
REQ_VERSION = 0x56
REQUESTS = (REQ_ALL, REQ_HEADING, REQ_POSITION, REQ_ZERO, REQ_VERSION)

_stat = cs.BitStruct(
    "_reserved" / cs.Default(cs.BitsInteger(6), 0),
    "pos_lost" / cs.Flag,
    "hdg_invalid" / cs.Flag,
)


def _body(header: int, *fields: cs.Construct) -> cs.Construct:
    return cs.Struct("_hdr" / cs.Const(bytes([header])), *fields)


CODECS = {
    0xC1: FrameCodec(
        "board2_all",
        _body(0xC1, "hdg" / cs.Int16ub, "x" / cs.Int16sb, "y" / cs.Int16sb, "stat" / _stat),
        BOARD2_REPLY_LEN["all"],
    ),
    0xC2: FrameCodec("board2_heading", _body(0xC2, "hdg" / cs.Int16ub, "stat" / _stat),
                     BOARD2_REPLY_LEN["heading"]),
    0xC3: FrameCodec(
        "board2_position", _body(0xC3, "x" / cs.Int16sb, "y" / cs.Int16sb, "stat" / _stat),
        BOARD2_REPLY_LEN["position"]
    ),
    0xC4: FrameCodec("board2_zeroed", _body(0xC4, "stat" / _stat), BOARD2_REPLY_LEN["zeroed"]),
    0xC5: FrameCodec("board2_version", _body(0xC5, "major" / cs.Int8ub, "minor" / cs.Int8ub),
                     BOARD2_REPLY_LEN["version"]),
    0xCF: FrameCodec("board2_nak", _body(0xCF, "byte" / cs.Int8ub), BOARD2_REPLY_LEN["nak"]),
}
REPLY_LENGTHS = {h: c.length for h, c in CODECS.items()}


class ReplyKind(StrEnum):
    """What a board II reply is, by its header (a str: ``kind == "all"`` holds too)."""

    ALL = "all"
    HEADING = "heading"
    POSITION = "position"
    ZEROED = "zeroed"
    VERSION = "version"
    NAK = "nak"


_KIND = {h: ReplyKind(c.name.removeprefix("board2_")) for h, c in CODECS.items()}
REPLY_HEADER_FOR = {REQ_ALL: 0xC1, REQ_HEADING: 0xC2, REQ_POSITION: 0xC3, REQ_ZERO: 0xC4,
                    REQ_VERSION: 0xC5}


@dataclass(frozen=True, slots=True)
class Reply:
    """Any board II reply; fields not carried by ``kind`` are None."""

    kind: ReplyKind
    hdg: int | None = None
    x: int | None = None
    y: int | None = None
    hdg_invalid: int = 0
    pos_lost: int = 0
    major: int | None = None
    minor: int | None = None
    byte: int | None = None

    HEADERS = {"all": 0xC1, "heading": 0xC2, "position": 0xC3, "zeroed": 0xC4,
               "version": 0xC5, "nak": 0xCF}

    @property
    def header(self) -> int:
        return self.HEADERS[self.kind]

    def encode(self) -> bytes:
        codec = CODECS[self.header]
        f: dict[str, object] = {}
        for k in ("hdg", "x", "y", "major", "minor", "byte"):
            v = getattr(self, k)
            if v is not None:
                f[k] = v
        if self.kind in ("all", "heading", "position", "zeroed"):
            f["stat"] = {"pos_lost": bool(self.pos_lost), "hdg_invalid": bool(self.hdg_invalid)}
        return codec.build_fields(f)

    @classmethod
    def decode(cls, raw: bytes, verify: bool = True) -> Reply:
        """``verify=False``: the caller has checked CHK already (the deframer does)."""
        codec = CODECS[raw[0]]
        f = codec.parse_fields(raw, verify=verify)
        stat = f.pop("stat", None)
        kind = _KIND[raw[0]]
        return cls(kind, **f, **stat) if stat is not None else cls(kind, **f)

    def fields(self) -> dict[str, int]:
        d = {k: v for k, v in asdict(self).items() if v is not None and k != "kind"}
        if self.kind in ("version", "nak"):
            d.pop("hdg_invalid"), d.pop("pos_lost")
        return d


def reply_deframer(gap_timeout_s: float | None = None) -> Deframer:
    """The master's receiver on COM2."""
    return Deframer(REPLY_LENGTHS, lambda raw: Reply.decode(raw, verify=False), gap_timeout_s)


def heading_to_hdg(theta_rad: float) -> int:
    """World heading (CCW from +x, east) to compass HDG (tenths of a degree CW from north)."""
    deg = math.degrees(theta_rad)
    return round(10 * ((90.0 - deg) % 360.0)) % 3600


def hdg_to_heading(hdg: int) -> float:
    """Compass HDG to world heading in radians, wrapped to (-pi, pi]."""
    theta = math.radians(90.0 - hdg / 10.0)
    return wrap_pi(theta)
