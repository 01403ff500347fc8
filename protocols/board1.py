"""COM1, board I (drive): the 5-byte command and the 7-byte reply (ICD section 2).

Command, master to board I::

    +------+------+------+------+-----+
    | 0xA5 | CTRL | PWM1 | PWM2 | CHK |
    +------+------+------+------+-----+
    CTRL: bit7..4 SEQ | bit3 ZERO | bit2 BRAKE | bit1 DIR2 | bit0 DIR1

Reply, board I to master::

    +------+------+--------+--------+-----+
    | 0x5A | STAT | ENC1   | ENC2   | CHK |   ENC1/ENC2: uint16 big-endian
    +------+------+--------+--------+-----+
    STAT: bit7..4 SEQ answered | bit3..2 zero | bit1 CERR | bit0 WDT

CHK makes the sum of all bytes 0 mod 256.  Recovery (both directions): hunt
for the sync byte, collect the frame length, a bad CHK drops only the first
byte and the hunt resumes at the next one; on the board's receiver a partial
frame with no new byte for 5 ms is dropped.  Motor 1 is the left wheel and is
mounted mirrored: robot forward is DIR1 = 1, DIR2 = 0, and ENC1 counts down
while the robot drives forward.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import construct as cs

from .checksum import frame_ok
from .codec import FrameCodec
from .framing import Deframer
from .icd import COMMAND_LEN as COMMAND_LEN
from .icd import PARTIAL_TIMEOUT_S as PARTIAL_TIMEOUT_S
from .icd import REPLY_LEN as REPLY_LEN
from .numeric import unwrap16  # noqa: F401 - the codec's users unwrap its counters

COMMAND_SYNC = 0xA5
REPLY_SYNC = 0x5A
STAT_WDT = 0x01  # reply STAT bit 0: the watchdog stopped the motors since the last reply
STAT_CERR = 0x02  # bit 1: a frame was dropped (bad CHK or timeout) since the last reply

_command_body = cs.Struct(
    "_sync" / cs.Const(bytes([COMMAND_SYNC])),
    "ctrl" / cs.BitStruct(
        "seq" / cs.BitsInteger(4),
        "zero" / cs.Flag,
        "brake" / cs.Flag,
        "dir2" / cs.Flag,
        "dir1" / cs.Flag,
    ),
    "pwm1" / cs.Int8ub,
    "pwm2" / cs.Int8ub,
)
_reply_body = cs.Struct(
    "_sync" / cs.Const(bytes([REPLY_SYNC])),
    "stat" / cs.BitStruct(
        "seq" / cs.BitsInteger(4),
        "_reserved" / cs.Default(cs.BitsInteger(2), 0),
        "cerr" / cs.Flag,
        "wdt" / cs.Flag,
    ),
    "enc1" / cs.Int16ub,
    "enc2" / cs.Int16ub,
)

COMMAND = FrameCodec("board1_command", _command_body, COMMAND_LEN)
REPLY = FrameCodec("board1_reply", _reply_body, REPLY_LEN)


@dataclass(frozen=True, slots=True)
class Command:
    seq: int
    dir1: int = 0
    dir2: int = 0
    brake: int = 0
    zero: int = 0
    pwm1: int = 0
    pwm2: int = 0

    def encode(self) -> bytes:
        return COMMAND.build_fields(
            {
                "ctrl": {
                    "seq": self.seq,
                    "zero": bool(self.zero),
                    "brake": bool(self.brake),
                    "dir2": bool(self.dir2),
                    "dir1": bool(self.dir1),
                },
                "pwm1": self.pwm1,
                "pwm2": self.pwm2,
            }
        )

    @classmethod
    def decode(cls, raw: bytes, verify: bool = True) -> Command:
        """``verify=False``: the caller has checked CHK already (the deframers do)."""
        f = COMMAND.parse_fields(raw, verify=verify)
        return cls(pwm1=f["pwm1"], pwm2=f["pwm2"], **f["ctrl"])

    @classmethod
    def stop(cls, seq: int = 0) -> Command:
        return cls(seq=seq)

    def fields(self) -> dict[str, int]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class Reply:
    seq: int
    wdt: int = 0
    cerr: int = 0
    enc1: int = 0
    enc2: int = 0

    def encode(self) -> bytes:
        return REPLY.build_fields(
            {
                "stat": {"seq": self.seq, "cerr": bool(self.cerr), "wdt": bool(self.wdt)},
                "enc1": self.enc1,
                "enc2": self.enc2,
            }
        )

    @classmethod
    def decode(cls, raw: bytes, verify: bool = True) -> Reply:
        f = REPLY.parse_fields(raw, verify=verify)
        return cls(enc1=f["enc1"], enc2=f["enc2"], **f["stat"])

    def fields(self) -> dict[str, int]:
        return asdict(self)


def command_deframer(gap_timeout_s: float | None = PARTIAL_TIMEOUT_S,
                     check: Callable[[bytes], bool] = frame_ok) -> Deframer:
    """Board I's receiver: commands from the master (5 ms partial-frame rule).  A ``check``
    other than the ICD's exists only for the conformance suite's negative controls."""
    # the deframer has applied ``check`` already: decode the body without verifying again
    return Deframer({COMMAND_SYNC: COMMAND_LEN}, _decode_checked(Command), gap_timeout_s, check)


def reply_deframer(gap_timeout_s: float | None = None) -> Deframer:
    """The master's receiver on COM1: replies from board I."""
    return Deframer({REPLY_SYNC: REPLY_LEN}, _decode_checked(Reply), gap_timeout_s)


def _decode_checked(cls: type[Command] | type[Reply]) -> Callable[[bytes], Command | Reply]:
    return lambda raw: cls.decode(raw, verify=False)
