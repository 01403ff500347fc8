"""Microseconds per frame to build and to parse every frame type, in each codec form."""

from __future__ import annotations

import argparse
import functools
import timeit
from typing import Any

from protocols import board1, board2
from protocols.codec import FrameCodec
from tools.bench import emit_bench
from tools.report import table


def samples() -> list[tuple[FrameCodec, dict[str, Any]]]:
    out: list[tuple[FrameCodec, dict[str, Any]]] = [
        (board1.COMMAND, {"ctrl": {"seq": 3, "zero": False, "brake": False, "dir2": False,
                                   "dir1": True}, "pwm1": 128, "pwm2": 128}),
        (board1.REPLY, {"stat": {"seq": 3, "cerr": False, "wdt": False}, "enc1": 65526,
                        "enc2": 10}),
    ]
    st = {"pos_lost": False, "hdg_invalid": False}
    fields: dict[int, dict[str, Any]] = {
        0xC1: {"hdg": 900, "x": 1000, "y": -2, "stat": st}, 0xC2: {"hdg": 3599, "stat": st},
        0xC3: {"x": -32768, "y": 32767, "stat": st}, 0xC4: {"stat": st},
        0xC5: {"major": 1, "minor": 0}, 0xCF: {"byte": 0x3F}}
    out += [(board2.CODECS[h], f) for h, f in fields.items()]
    return out


def measure(number: int) -> dict[str, dict[str, dict[str, float]]]:
    res: dict[str, dict[str, dict[str, float]]] = {
        form: {"build": {}, "parse": {}} for form in FrameCodec.FORMS}
    for codec, fields in samples():
        raw = codec.build_fields(fields)
        for form in FrameCodec.FORMS:
            b = min(timeit.repeat(functools.partial(codec.build_fields, fields, form),
                                  number=number, repeat=3)) / number * 1e6
            p = min(timeit.repeat(functools.partial(codec.parse_fields, raw, form),
                                  number=number, repeat=3)) / number * 1e6
            res[form]["build"][codec.name] = round(b, 2)
            res[form]["parse"][codec.name] = round(p, 2)
        # the decoders' form: CHK already checked by the deframer, the body only
        p = min(timeit.repeat(functools.partial(codec.parse_fields, raw, verify=False),
                              number=number, repeat=3)) / number * 1e6
        res.setdefault("decoder", {"parse": {}})["parse"][codec.name] = round(p, 2)
    return res


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--number", type=int, default=2000, help="calls per timing (default 2000)")


def run(args: argparse.Namespace) -> int:
    res = measure(args.number)
    if args.json:
        emit_bench({"form": "fast (struct plan; parse: the deframers' body-only parse)",
                   "build_us": res["fast"]["build"], "parse_us": res["decoder"]["parse"],
                   "fast_full_parse_us": res["fast"]["parse"],
                   "compiled_build_us": res["compiled"]["build"],
                   "compiled_parse_us": res["compiled"]["parse"],
                   "plain_build_us": res["plain"]["build"],
                   "plain_parse_us": res["plain"]["parse"]})
        return 0
    rows = [[name, res["plain"]["build"][name], res["compiled"]["build"][name],
             res["fast"]["build"][name], res["plain"]["parse"][name],
             res["compiled"]["parse"][name], res["fast"]["parse"][name],
             res["decoder"]["parse"][name]] for name in res["plain"]["build"]]
    print("codecs, microseconds per frame (best of 3): construct plain and compiled, and the "
          "struct plan derived from the declaration (fast)")
    table(["frame", "build plain", "build compiled", "build fast", "parse plain",
           "parse compiled", "parse fast", "parse, decoders"], rows)
    print("the code builds and parses with the fast form; its deframers, having checked CHK "
          "by the ICD rule, parse the body only; target < 20 us")
    return 0
