"""The sonar platform's CAN contract (ICD section 6), through cantools and the shipped DBC.

CAN 2.0A, 11-bit identifiers, 500 kbit/s, signals little-endian (Intel).  This
module is pure: ``encode(name, fields) -> (arbitration_id, data)`` and
``decode(arbitration_id, data) -> (name, fields)`` with the ICD's checks (DLC,
known identifier) as errors the caller counts, never crashes on.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

import cantools

from ..errors import RemoteProtocolError

DBC_PATH = Path(__file__).with_name("sonar_platform.dbc")
HEARTBEAT_BASE = 0x700
NODES = {"PC104": 0x01, "DRIVE": 0x02, "NAV": 0x03, "SONAR": 0x04}
STATE_OPERATIONAL, STATE_PREOPERATIONAL, STATE_STOPPED = 0x05, 0x7F, 0x04


@lru_cache(maxsize=1)
def database() -> cantools.database.can.Database:
    db = cantools.database.load_file(str(DBC_PATH))
    assert isinstance(db, cantools.database.can.Database)
    return db


class UnknownId(RemoteProtocolError):
    pass


class WrongDlc(RemoteProtocolError):
    pass


def encode(name: str, fields: dict[str, Any]) -> tuple[int, bytes]:
    """Encode a message by name; every signal must be given (cantools checks ranges)."""
    msg = database().get_message_by_name(name)
    data = msg.encode(fields, scaling=True, padding=False, strict=True)  # unused bits 0
    return msg.frame_id, bytes(data)


def decode(arbitration_id: int, data: bytes) -> tuple[str, dict[str, Any]]:
    """Name and fields of a frame; UnknownId or WrongDlc for what the ICD does not allow."""
    try:
        msg = database().get_message_by_frame_id(arbitration_id)
    except KeyError:
        raise UnknownId(f"unknown CAN id 0x{arbitration_id:03x}", data=bytes(data)) from None
    if len(data) != msg.length:
        raise WrongDlc(f"{msg.name} (0x{arbitration_id:03x}) with DLC {len(data)}, expected "
                       f"{msg.length}", data=bytes(data))
    fields = msg.decode(bytes(data), decode_choices=False, scaling=True)
    assert isinstance(fields, dict)
    return msg.name, dict(fields)


def heartbeat_name(node: str) -> str:
    return f"HEARTBEAT_{node}"
