"""``hil ports``: list the serial ports, or check the ones a run will use."""

from __future__ import annotations

import argparse
import json
import sys

from protocols.errors import ConfigError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ports", help="list serial ports, or check the ones named before a run")
    p.add_argument("port", nargs="*", metavar="PORT",
                   help="check these (existence, permission, holder, driver, adapter, latency)")
    p.add_argument("--json", action="store_true", help="one JSON object per port, a line each")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from tools.portcheck import check, list_ports
    from tools.report import table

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
