"""Helpers to declare a checksummed frame once with construct, for parse and build."""

from __future__ import annotations

import struct
from typing import Any

import construct as cs

from .checksum import chk
from .errors import LocalProtocolError, RemoteProtocolError
from .plan import plan


def framed(body: cs.Construct) -> cs.Construct:
    """``body`` followed by its CHK byte; the checksum is part of the declaration."""
    return cs.Struct(
        "body" / cs.RawCopy(body),
        "chk" / cs.Checksum(cs.Int8ub, lambda data: chk(data), cs.this.body.data),
    )


class FrameCodec:
    """One frame type: its construct declaration (plain and compiled) and its struct plan.

    Three forms give the same bytes and fields (property-tested): ``"fast"``, the struct
    plan derived from the declaration (``protocols.plan``; construct's compiled form where
    the body has no plan), ``"compiled"``, construct's compiled body followed by its CHK,
    and ``"plain"``, the full declaration with its RawCopy and Checksum.
    """

    FORMS = ("fast", "compiled", "plain")

    def __init__(self, name: str, body: cs.Construct, length: int) -> None:
        self.name = name
        self.plain = framed(body)
        self.compiled = self.plain.compile()
        self.body = body.compile()
        self.fast = plan(body)
        self.length = length
        assert self.plain.sizeof() == length, (name, self.plain.sizeof(), length)
        assert self.fast is None or self.fast.size == length - 1, name

    def build_fields(self, fields: dict[str, Any], form: str = "fast") -> bytes:
        """The frame's bytes.  ``fast`` and ``compiled`` append the CHK computed here:
        construct's compiler does not compile the RawCopy and Checksum wrappers, which
        then cost more than the body itself.  Measured per frame (``hil bench codec``):
        plain 29 us, compiled 11-12 us, fast about 1 us."""
        try:
            if form == "plain":
                return bytes(self.plain.build({"body": {"value": fields}}))
            if form == "fast" and self.fast is not None:
                body = self.fast.build(fields)
            elif form in self.FORMS:
                body = self.body.build(fields)
            else:
                raise ValueError(f"unknown form {form!r}; known: {', '.join(self.FORMS)}")
            return body + bytes((chk(body),))
        except (cs.ConstructError, TypeError, ValueError, KeyError, struct.error) as e:
            raise LocalProtocolError(f"cannot build {self.name} from {fields!r}: {e}") from e

    def parse_fields(self, raw: bytes, form: str = "fast",
                     verify: bool = True) -> dict[str, Any]:
        """Fields of a whole frame; ``verify=False`` parses the body and ignores CHK."""
        if form == "fast" and self.fast is not None:
            try:
                # the body is the frame less its last byte (CHK or not), as for construct
                if len(raw) < self.length:
                    raise ValueError(f"{len(raw)} bytes, a frame has {self.length}")
                if verify and chk(raw[:self.length - 1]) != raw[self.length - 1]:
                    raise ValueError("wrong checksum")
                return self.fast.parse(raw)
            except (ValueError, struct.error) as e:
                raise RemoteProtocolError(f"bad {self.name} frame: {e}",
                                          data=bytes(raw)) from e
        if form not in self.FORMS:
            raise ValueError(f"unknown form {form!r}; known: {', '.join(self.FORMS)}")
        s = self.plain if form == "plain" else self.compiled
        try:
            v = s.parse(raw).body.value if verify else self.body.parse(raw[:-1])
        except (cs.ConstructError, struct.error) as e:  # compiled: struct.error when short
            raise RemoteProtocolError(f"bad {self.name} frame: {e}", data=bytes(raw)) from e
        return {k: _plain(val) for k, val in v.items() if not k.startswith("_")}


def _plain(v: Any) -> Any:
    if isinstance(v, cs.Container):
        return {k: _plain(x) for k, x in v.items() if not k.startswith("_")}
    if isinstance(v, bool):
        return int(v)
    return v
