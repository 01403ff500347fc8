"""Struct plans: a construct frame body turned into one ``struct`` pack/unpack.

The frames are declared once, with construct (``protocols.board1``,
``protocols.board2``); construct stays the reference.  The ICD's bodies are
all fixed layouts of a small vocabulary: a constant header byte, big-endian
integers, and bit fields packed MSB first into whole bytes.  For such a body,
:func:`plan` reads the declaration and returns a :class:`Plan`, whose
``build``/``parse`` are a single precompiled ``struct.Struct`` call plus the
bit arithmetic; anything outside the vocabulary gives None and the caller
keeps construct.  Measured: 1-2 us a frame, against 8-12 us for construct's
compiled form (the hot path of the virtual-time runs builds and parses six
frames a control cycle).

The plan keeps construct's observable behaviour, property-tested frame by
frame (tests/test_codecs.py): the same bytes, the same fields (``_`` names
dropped, flags as 0/1), a refusal wherever construct refuses (a value out of
range or not an integer, a missing field, a wrong constant, too few bytes),
and trailing bytes ignored on parse, as construct does.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

import construct as cs
from construct.lib import bytes2bits

_INT = {1: "B", 2: "H", 4: "I"}  # whole bytes of bit fields, MSB first = big-endian


class Unsupported(Exception):
    """The declaration uses something a plan does not model: keep construct."""


class Plan:
    """``build(fields) -> bytes`` and ``parse(raw) -> fields`` for one fixed body."""

    def __init__(self, fmt: str, builders: list[Callable[[dict[str, Any]], Any]],
                 parsers: list[Callable[[Any, dict[str, Any]], None]]) -> None:
        self.struct = struct.Struct(fmt)
        self.size = self.struct.size
        self._builders = builders
        self._parsers = parsers

    def build(self, fields: dict[str, Any]) -> bytes:
        """Raises KeyError, TypeError, ValueError or struct.error where construct refuses."""
        return self.struct.pack(*[b(fields) for b in self._builders])

    def parse(self, raw: bytes | bytearray) -> dict[str, Any]:
        """Raises struct.error for too few bytes, ValueError for a wrong constant."""
        vals = self.struct.unpack_from(raw)
        out: dict[str, Any] = {}
        for p, v in zip(self._parsers, vals, strict=True):
            p(v, out)
        return out


def plan(body: cs.Construct) -> Plan | None:
    """The plan of ``body``, or None when it is not a fixed layout of the vocabulary."""
    try:
        return _plan(body)
    except Unsupported:
        return None


def _plan(body: cs.Construct) -> Plan:
    if type(body) is not cs.Struct:
        raise Unsupported(type(body).__name__)
    fmt = ">"
    builders: list[Callable[[dict[str, Any]], Any]] = []
    parsers: list[Callable[[Any, dict[str, Any]], None]] = []
    for sub in body.subcons:
        name, con = _named(sub)
        default, con = _default(con)
        if type(con) is cs.Const and type(con.subcon) is cs.Bytes and default is _NONE:
            f, b, p = _const(name, con.value)
        elif type(con) is cs.FormatField:
            f, b, p = _integer(name, con.fmtstr, default)
        elif (type(con) is cs.Transformed and con.decodefunc is bytes2bits
              and type(con.subcon) is cs.Struct and default is _NONE):
            f, b, p = _bits(name, con.subcon, con.decodeamount)
        else:
            raise Unsupported(type(con).__name__)
        fmt += f
        builders.append(b)
        parsers.append(p)
    return Plan(fmt, builders, parsers)


_NONE = object()


def _named(sub: cs.Construct) -> tuple[str, cs.Construct]:
    if type(sub) is not cs.Renamed or not sub.name:
        raise Unsupported("every field of a plan has a name")
    return sub.name, sub.subcon


def _default(con: cs.Construct) -> tuple[Any, cs.Construct]:
    if type(con) is cs.Default:
        if callable(con.value):
            raise Unsupported("a computed default")
        return con.value, con.subcon
    return _NONE, con


def _const(name: str, value: bytes) -> tuple[str, Callable, Callable]:
    def build(_fields: dict[str, Any]) -> bytes:
        return value

    def parse(v: bytes, out: dict[str, Any]) -> None:
        if v != value:
            raise ValueError(f"{name}: expected {value!r}, found {v!r}")
        if not name.startswith("_"):
            out[name] = value

    return f"{len(value)}s", build, parse


def _integer(name: str, fmtstr: str, default: Any) -> tuple[str, Callable, Callable]:
    if len(fmtstr) != 2 or fmtstr[0] != ">" or fmtstr[1] not in "bBhHiIqQ":
        raise Unsupported(f"format {fmtstr!r}")
    if default is _NONE:
        def build(fields: dict[str, Any]) -> Any:
            return fields[name]
    else:
        def build(fields: dict[str, Any]) -> Any:
            v = fields.get(name)
            return default if v is None else v
    keep = not name.startswith("_")

    def parse(v: int, out: dict[str, Any]) -> None:
        if keep:
            out[name] = v

    return fmtstr[1], build, parse


def _bits(name: str, inner: cs.Struct, nbytes: int) -> tuple[str, Callable, Callable]:
    if nbytes not in _INT:
        raise Unsupported(f"{nbytes}-byte bit field")
    fields: list[tuple[str, int, int, bool, Any]] = []  # name, width, shift, flag, default
    shift = 8 * nbytes
    for sub in inner.subcons:
        key, con = _named(sub)
        default, con = _default(con)
        if con is cs.Flag:
            width, flag = 1, True
        elif type(con) is cs.BitsInteger and not con.signed and not con.swapped:
            width, flag = con.length, False
        else:
            raise Unsupported(f"bit field {type(con).__name__}")
        shift -= width
        fields.append((key, width, shift, flag, default))
    if shift != 0:
        raise Unsupported("bit fields that do not fill whole bytes")

    def build(values: dict[str, Any]) -> int:
        sub = values[name]
        acc = 0
        for key, width, sh, flag, default in fields:
            v = sub[key] if default is _NONE else sub.get(key)
            if v is None and default is not _NONE:
                v = default
            if flag:
                v = 1 if v else 0
            elif not isinstance(v, int) or not 0 <= v < 1 << width:
                raise ValueError(f"{name}.{key}: {v!r} is not a {width}-bit unsigned integer")
            acc |= v << sh
        return acc

    kept = [(key, (1 << width) - 1, sh) for key, width, sh, _, _ in fields
            if not key.startswith("_")]

    def parse(v: int, out: dict[str, Any]) -> None:
        out[name] = {key: (v >> sh) & mask for key, mask, sh in kept}

    return _INT[nbytes], build, parse
