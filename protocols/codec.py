"""Helpers to declare a checksummed frame once with construct, for parse and build."""

from __future__ import annotations

import struct
from typing import Any

import construct as cs

from .checksum import chk
from .errors import LocalProtocolError, RemoteProtocolError


def framed(body: cs.Construct) -> cs.Construct:
    """``body`` followed by its CHK byte; the checksum is part of the declaration."""
    return cs.Struct(
        "body" / cs.RawCopy(body),
        "chk" / cs.Checksum(cs.Int8ub, lambda data: chk(data), cs.this.body.data),
    )


class FrameCodec:
    """One frame type: the plain and the compiled construct forms and field mapping."""

    def __init__(self, name: str, body: cs.Construct, length: int) -> None:
        self.name = name
        self.plain = framed(body)
        self.compiled = self.plain.compile()
        self.body = body.compile()
        self.length = length
        assert self.plain.sizeof() == length, (name, self.plain.sizeof(), length)

    def build_fields(self, fields: dict[str, Any], compiled: bool = True) -> bytes:
        """The frame's bytes.  ``compiled``: the compiled body followed by its CHK, the
        declaration's checksum computed here (construct's compiler does not compile the
        RawCopy and Checksum wrappers, which then cost more than the body itself: measured
        11-12 us against 29); otherwise the plain full declaration.  Both give the same
        bytes (property-tested over the field values)."""
        try:
            if compiled:
                body = self.body.build(fields)
                return body + bytes((chk(body),))
            return self.plain.build({"body": {"value": fields}})
        except (cs.ConstructError, TypeError, ValueError, KeyError, struct.error) as e:
            raise LocalProtocolError(f"cannot build {self.name} from {fields!r}: {e}") from e

    def parse_fields(self, raw: bytes, compiled: bool = True,
                     verify: bool = True) -> dict[str, Any]:
        """Fields of a whole frame; ``verify=False`` parses the body and ignores CHK."""
        s = self.compiled if compiled else self.plain
        try:
            v = s.parse(raw).body.value if verify else self.body.parse(raw[:-1])
        except cs.ConstructError as e:
            raise RemoteProtocolError(f"bad {self.name} frame: {e}", data=bytes(raw)) from e
        return {k: _plain(val) for k, val in v.items() if not k.startswith("_")}


def _plain(v: Any) -> Any:
    if isinstance(v, cs.Container):
        return {k: _plain(x) for k, x in v.items() if not k.startswith("_")}
    if isinstance(v, bool):
        return int(v)
    return v
