"""``hil conform``: the ICD conformance suite, against a rig it starts or against real boards."""

from __future__ import annotations

import argparse
import sys

from protocols.errors import ConfigError, LinkError

from .cli import positive_int


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("conform", help="certify boards (emulated or real) against the ICD")
    p.add_argument("--com1", help="board I port or URL (default: start a rig)")
    p.add_argument("--com2", help="board II port or URL")
    p.add_argument("--baud", type=positive_int, default=9600)
    p.add_argument("--junit", metavar="FILE", help="also write a JUnit XML report")
    p.add_argument("--only", action="append", metavar="ID", help="run clauses with this prefix")
    p.add_argument("--list", action="store_true", help="list the clauses and exit")
    p.add_argument("--time-bound", type=float, default=180.0, help="whole-suite bound (s)")
    p.add_argument("--rig-arg", action="append", default=[], help=argparse.SUPPRESS)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from .conform import CLAUSES, junit_xml, report_line, run_suite

    if args.list:
        for c in CLAUSES:
            print(f"{c.id:32s} {c.title}" + (f"  [{c.needs}]" if c.needs else ""))
        return 0
    if bool(args.com1) != bool(args.com2):
        raise ConfigError("give both --com1 and --com2, or neither (to test a fresh rig)")

    def show(o) -> None:  # noqa: ANN001
        print(report_line(o), flush=True)

    try:
        if args.com1:
            print(f"hil conform: boards on {args.com1} and {args.com2}, {args.baud} baud",
                  file=sys.stderr)
            outcomes = run_suite(args.com1, args.com2, args.baud, simulator=False,
                                 only=args.only, time_bound_s=args.time_bound, progress=show)
        else:
            from .rigproc import RigChild
            with RigChild("--no-vision", "--baud", str(args.baud), *args.rig_arg) as rig:
                print(f"hil conform: a fresh rig on {rig.info['com1']} and {rig.info['com2']}, "
                      f"{args.baud} baud", file=sys.stderr)
                outcomes = run_suite(rig.info["com1"], rig.info["com2"], args.baud,
                                     simulator=True, only=args.only,
                                     time_bound_s=args.time_bound, progress=show)
    except LinkError as e:
        raise ConfigError(str(e)) from None
    if args.junit:
        junit_xml(outcomes, args.junit)
    n = {s: sum(o.status == s for o in outcomes) for s in ("pass", "fail", "skip")}
    print(f"{n['pass']} passed, {n['fail']} failed, {n['skip']} skipped")
    return 1 if n["fail"] else 0
