"""Struct plans: a construct frame body turned into one ``struct`` pack/unpack.

The frames are declared once, with construct (``protocols.board1``,
``protocols.board2``); construct stays the reference.  The ICD's bodies are
all fixed layouts of a small vocabulary: a constant header byte, big-endian
integers, and bit fields packed MSB first into whole bytes.  For such a body,
:func:`plan` reads the declaration and returns a :class:`Plan`: the source of a
``build`` and a ``parse`` function written out for that layout (one precompiled
``struct.Struct`` call plus the bit arithmetic, as construct's own compiler writes
Python for a declaration), compiled once.  Anything outside the vocabulary gives
None and the caller keeps construct.  Measured: about 1 us a frame, against 8-12 us
for construct's compiled form (the hot path of the virtual-time runs builds and
parses six frames a control cycle).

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
    """``build(fields) -> bytes`` and ``parse(raw) -> fields`` for one fixed body.

    ``build`` raises KeyError, TypeError, ValueError or struct.error where construct
    refuses; ``parse`` raises struct.error for too few bytes, ValueError for a wrong
    constant.  ``source`` is the code of both."""

    def __init__(self, fmt: str, source: str, env: dict[str, Any]) -> None:
        self.struct = struct.Struct(fmt)
        self.size = self.struct.size
        self.source = source
        namespace = {"_pack": self.struct.pack, "_unpack": self.struct.unpack_from, **env}
        exec(compile(source, f"<plan {fmt}>", "exec"), namespace)  # noqa: S102
        self.build: Callable[[dict[str, Any]], bytes] = namespace["build"]
        self.parse: Callable[[bytes | bytearray], dict[str, Any]] = namespace["parse"]


def plan(body: cs.Construct) -> Plan | None:
    """The plan of ``body``, or None when it is not a fixed layout of the vocabulary."""
    try:
        return _plan(body)
    except Unsupported:
        return None


_NONE = object()


def _plan(body: cs.Construct) -> Plan:
    if type(body) is not cs.Struct:
        raise Unsupported(type(body).__name__)
    fmt = ">"
    env: dict[str, Any] = {}
    build: list[str] = []  # statements
    args: list[str] = []  # the pack arguments
    parse: list[str] = []  # statements after the unpack
    out: list[str] = []  # the parsed dict's items
    for i, sub in enumerate(body.subcons):
        name, con = _named(sub)
        default, con = _default(con)
        v = f"v{i}"
        if type(con) is cs.Const and type(con.subcon) is cs.Bytes and default is _NONE:
            env[f"_c{i}"] = con.value
            fmt += f"{len(con.value)}s"
            args.append(f"_c{i}")
            parse.append(f"    if {v} != _c{i}:\n"
                         f"        raise ValueError({name!r} ': expected %r, found %r' "
                         f"% (_c{i}, {v}))")
            if not name.startswith("_"):
                out.append(f"{name!r}: {v}")
        elif type(con) is cs.FormatField:
            if len(con.fmtstr) != 2 or con.fmtstr[0] != ">" or con.fmtstr[1] not in "bBhHiIqQ":
                raise Unsupported(f"format {con.fmtstr!r}")
            fmt += con.fmtstr[1]
            build.append(_fetch(v, "fields", name, default, env, f"_d{i}"))
            args.append(v)
            if not name.startswith("_"):
                out.append(f"{name!r}: {v}")
        elif (type(con) is cs.Transformed and con.decodefunc is bytes2bits
              and type(con.subcon) is cs.Struct and default is _NONE):
            if con.decodeamount not in _INT:
                raise Unsupported(f"{con.decodeamount}-byte bit field")
            fmt += _INT[con.decodeamount]
            b, p = _bits(name, con.subcon, 8 * con.decodeamount, v, env)
            build += b
            args.append(v)
            if not name.startswith("_"):
                out.append(f"{name!r}: {p}")
        else:
            raise Unsupported(type(con).__name__)
    n = len(body.subcons)
    names = ", ".join(f"v{i}" for i in range(n)) + ("," if n == 1 else "")
    source = ("def build(fields):\n" + "".join(s + "\n" for s in build)
              + f"    return _pack({', '.join(args)})\n\n"
              + f"def parse(raw):\n    {names} = _unpack(raw)\n"
              + "".join(s + "\n" for s in parse)
              + f"    return {{{', '.join(out)}}}\n")
    return Plan(fmt, source, env)


def _named(sub: cs.Construct) -> tuple[str, cs.Construct]:
    if type(sub) is not cs.Renamed or not sub.name:
        raise Unsupported("every field of a plan has a name")
    if not sub.name.isidentifier():
        raise Unsupported(f"field name {sub.name!r}")
    return sub.name, sub.subcon


def _default(con: cs.Construct) -> tuple[Any, cs.Construct]:
    if type(con) is cs.Default:
        if callable(con.value):
            raise Unsupported("a computed default")
        return con.value, con.subcon
    return _NONE, con


def _fetch(var: str, source: str, key: str, default: Any, env: dict[str, Any],
           slot: str) -> str:
    """The statement setting ``var`` to ``source[key]``; with a default (construct's
    Default), to ``default`` when the key is absent or None (kept in ``env`` as ``slot``)."""
    if default is _NONE:
        return f"    {var} = {source}[{key!r}]"
    env[slot] = default
    return f"    {var} = {source}.get({key!r})\n    if {var} is None:\n        {var} = {slot}"


def _bits(name: str, inner: cs.Struct, nbits: int, v: str,
          env: dict[str, Any]) -> tuple[list[str], str]:
    """Statements building the integer ``v`` from the bit fields of ``fields[name]``, and
    the expression of the parsed bit fields from ``v``."""
    build = [f"    s_{v} = fields[{name!r}]", f"    {v} = 0"]
    parsed = []
    shift = nbits
    for j, sub in enumerate(inner.subcons):
        key, con = _named(sub)
        default, con = _default(con)
        if con is cs.Flag:
            width, flag = 1, True
        elif type(con) is cs.BitsInteger and not con.signed and not con.swapped:
            width, flag = con.length, False
        else:
            raise Unsupported(f"bit field {type(con).__name__}")
        shift -= width
        if shift < 0:
            raise Unsupported("bit fields that overflow their bytes")
        x = f"{v}_{j}"
        build.append(_fetch(x, f"s_{v}", key, default, env, f"_d{v}_{j}"))
        if flag:
            build.append(f"    {v} |= (1 if {x} else 0) << {shift}")
        else:
            build.append(f"    if not isinstance({x}, int) or not 0 <= {x} < {1 << width}:\n"
                         f"        raise ValueError('{name}.{key}: %r is not a {width}-bit "
                         f"unsigned integer' % ({x},))\n"
                         f"    {v} |= {x} << {shift}")
        if not key.startswith("_"):
            parsed.append(f"{key!r}: ({v} >> {shift}) & {(1 << width) - 1}")
    if shift != 0:
        raise Unsupported("bit fields that do not fill whole bytes")
    return build, "{" + ", ".join(parsed) + "}"
