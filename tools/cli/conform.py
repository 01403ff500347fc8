"""``hil conform``: the ICD conformance suite, against a rig it starts or against real boards."""

from __future__ import annotations

import argparse
import sys

from protocols.errors import ConfigError, LinkError
from tools.args import positive_int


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
    p.add_argument("--can", action="store_true",
                   help="ICD section 6 against CAN nodes instead (default: our rig, in this "
                        "process, on python-can's virtual bus)")
    p.add_argument("--interface", default=None,
                   help="with --can: python-can interface of real nodes (socketcan, remote)")
    p.add_argument("--channel", default=None, help="with --can: python-can channel (can0, ...)")
    p.add_argument("--no-watchdog-rig", action="store_true", help=argparse.SUPPRESS)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from tools.conform.can import CAN_CLAUSES
    from tools.conform.serial import CLAUSES, report_line, run_suite
    if args.list:
        for c in CLAUSES:
            print(f"{c.id:32s} {c.title}" + (f"  [{c.needs}]" if c.needs else ""))
        for cid, title, _fn, needs in CAN_CLAUSES:
            print(f"{cid:32s} {title}  [--can]" + (f"  [{needs}]" if needs else ""))
        return 0
    if args.can:
        return can_main(args)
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
            from tools.harness.rigproc import RigChild
            with RigChild("--no-vision", "--baud", str(args.baud), *args.rig_arg) as rig:
                print(f"hil conform: a fresh rig on {rig.info['com1']} and {rig.info['com2']}, "
                      f"{args.baud} baud", file=sys.stderr)
                outcomes = run_suite(rig.info["com1"], rig.info["com2"], args.baud,
                                     simulator=True, only=args.only,
                                     time_bound_s=args.time_bound, progress=show)
    except LinkError as e:
        raise ConfigError(str(e)) from None
    return finish(outcomes, args)


def finish(outcomes, args: argparse.Namespace) -> int:  # noqa: ANN001
    from tools.conform.serial import junit_xml
    if args.junit:
        junit_xml(outcomes, args.junit)
    n = {s: sum(o.status == s for o in outcomes) for s in ("pass", "fail", "skip")}
    print(f"{n['pass']} passed, {n['fail']} failed, {n['skip']} skipped")
    return 1 if n["fail"] else 0


def can_main(args: argparse.Namespace) -> int:
    import os

    from tools.conform.can import InProcessRig, run_can_suite
    from tools.process import prompt_gil

    prompt_gil()
    from tools.conform.serial import report_line

    def show(o) -> None:  # noqa: ANN001
        print(report_line(o), flush=True)

    if args.interface or args.channel:
        iface, chan = args.interface or "socketcan", args.channel or "can0"
        print(f"hil conform --can: nodes on {iface}:{chan}", file=sys.stderr)
        try:
            outcomes = run_can_suite(iface, chan, simulator=False, only=args.only,
                                     progress=show)
        except Exception as e:  # noqa: BLE001 - python-can raises many kinds at open
            raise ConfigError(f"--interface {iface} --channel {chan}: {e}") from None
    else:
        chan = f"hil-conform-{os.getpid()}"
        with InProcessRig(chan, watchdog=not args.no_watchdog_rig):
            print(f"hil conform --can: our rig on python-can's virtual bus ({chan})",
                  file=sys.stderr)
            outcomes = run_can_suite("virtual", chan, simulator=True, only=args.only,
                                     progress=show)
    return finish(outcomes, args)
