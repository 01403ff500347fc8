"""``hil ports``: list the serial ports, or check the ones a run will use."""

from __future__ import annotations

import argparse
import json
import sys

from protocols.errors import ConfigError
from protocols.icd import BAUD


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ports", help="list serial ports, or check the ones named before a run")
    p.add_argument("port", nargs="*", metavar="PORT",
                   help="check these (existence, permission, holder, driver, adapter, latency)")
    p.add_argument("--json", action="store_true", help="one JSON object per port, a line each")
    p.add_argument("--loopback", action="store_true",
                   help="with TX wired to RX: measure the round trip of 1 byte and of a "
                        "5-byte frame against the wire, and whether a 20 ms cycle fits")
    p.add_argument("--baud", type=int, default=BAUD, help="for --loopback (default 9600)")
    p.add_argument("--can", action="store_true", help="list CAN interfaces instead")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from tools.portcheck import check, list_ports
    from tools.report import table

    if args.can:
        return can_main(args)
    if args.loopback:
        return loopback_main(args)

    if not args.port:
        ports = list_ports()
        if args.json:
            for p in ports:
                print(json.dumps(p))
            return 0
        if not ports:
            print("hil ports: no serial ports found (a pty from hil rig is checked by name: "
                  "hil ports /dev/pts/N)")
            return 0
        table(["port", "description", "hardware"],
              [[p["port"], p["description"], p["hwid"]] for p in ports])
        return 0
    reports = [check(p) for p in args.port]
    missing = [r for r in reports if not r.exists]
    if missing and len(missing) == len(reports):
        raise ConfigError("; ".join(r.problems[0] for r in missing))
    if args.json:
        for r in reports:
            print(json.dumps(r.as_dict()))
    else:
        table(["port", "kind", "driver", "may open", "held by", "latency timer", "low latency"],
              [[r.port, r.kind or "-", r.driver or "-",
                {True: "yes", False: "no", None: "-"}[r.openable],
                ", ".join(r.holders) or "-",
                "-" if r.latency_timer_ms is None else f"{r.latency_timer_ms} ms",
                {True: "on", False: "off", None: "-"}[r.low_latency]] for r in reports])
        for r in reports:
            for prob, fix in zip(r.problems, r.fixes, strict=True):
                print(f"{r.port}: {prob}" + (f"\n    fix: {fix}" if fix else ""),
                      file=sys.stderr)
    return 1 if any(r.problems for r in reports) else 0


def can_main(args: argparse.Namespace) -> int:
    from tools.portcheck import can_interfaces, vcan_available
    from tools.report import table

    found = can_interfaces()
    if args.json:
        for c in found:
            print(json.dumps(c))
    elif found:
        table(["interface", "state", "bitrate", "virtual"],
              [[c["interface"], c["state"], c["bitrate"] or "-", "yes" if c["virtual"] else "no"]
               for c in found])
    if not found:
        how = ("sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && "
               "sudo ip link set up vcan0")
        print("hil ports --can: no CAN interface on this machine. "
              + (f"For a virtual one: {how}" if vcan_available() else
                 "This kernel has no vcan module either, so no virtual one can be made: the "
                 "CAN platform runs on python-can's virtual bus here (hil run --can)"),
              file=sys.stderr)
        return 1
    return 0


def loopback_main(args: argparse.Namespace) -> int:
    from tools.portcheck import loopback

    if not args.port:
        raise ConfigError("--loopback: name the port(s) wired TX to RX")
    failed = False
    for port in args.port:
        try:
            r = loopback(port, args.baud)
        except (OSError, ValueError) as e:  # pyserial's errors are OSErrors
            print(f"hil ports: {port}: {e}", file=sys.stderr)
            failed = True
            continue
        if args.json:
            print(json.dumps(r))
            continue
        for label in ("1 byte", "5-byte frame"):
            m = r[label]
            print(f"{port} {label}: round trip {m['rtt_ms_p50']} ms (max {m['rtt_ms_max']}), "
                  f"wire {m['wire_ms']} ms, overhead {m['overhead_ms']} ms")
        print(f"{port}: a 13.0 ms exchange would take about {r['exchange_ms_estimate']} ms: "
              + ("the 20 ms cycle fits" if r["cycle_fits"] else "the 20 ms cycle does NOT fit"))
        failed = failed or not r["cycle_fits"]
    return 1 if failed else 0
