"""The master's 20 ms cycle against the rig on ptys: exchange times, missed periods, compute."""

from __future__ import annotations

import argparse
import sys

from master.program import MasterConfig
from protocols.link import run as run_loop
from protocols.link.clock import try_realtime_priority
from tools.harness.ports import run_master
from tools.harness.rigproc import RigChild
from tools.report import emit_json, quantile, table


def cycles(n: int, sequential: bool) -> dict:
    with RigChild("--no-vision") as rig:
        cfg = MasterConfig(goal=(1000.0, 0.0), time_limit_s=n * 0.02, sequential=sequential,
                           give_up_s=5.0)
        res = run_loop(lambda: run_master(cfg, rig.info["com1"], rig.info["com2"], None, 9600))
    c1 = res.com1
    return {"com1": c1, "com2": res.com2, "missed": res.missed_periods,
            "compute_p99": quantile(res.compute_ms, 0.99),
            "compute_p50": quantile(res.compute_ms, 0.5),
            "cycle_p50": quantile(res.cycle_ms, 0.5), "cycles": res.cycles}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cycles", type=int, default=3000, help="cycles (default 3000 = 60 s)")
    p.add_argument("--sequential-cycles", type=int, default=250,
                   help="cycles of the one-port-after-the-other run (default 250)")


def run(args: argparse.Namespace) -> int:
    try_realtime_priority()
    if not args.json:
        print(f"running {args.cycles} concurrent cycles ({args.cycles * 0.02:.0f} s) ...",
              file=sys.stderr)
    conc = cycles(args.cycles, False)
    if not args.json:
        print(f"running {args.sequential_cycles} sequential cycles ...", file=sys.stderr)
    seq = cycles(args.sequential_cycles, True)
    out = {"exchange_ms_p50": conc["com1"]["exchange_ms_p50"],
           "exchange_ms_p99": conc["com1"]["exchange_ms_p99"],
           "exchange_ms_max": conc["com1"]["exchange_ms_max"],
           "com2_exchange_ms_p50": conc["com2"]["exchange_ms_p50"],
           "com2_exchange_ms_p99": conc["com2"]["exchange_ms_p99"],
           "missed_periods": conc["missed"], "compute_ms_p99": round(conc["compute_p99"], 4),
           "compute_ms_p50": round(conc["compute_p50"], 4),
           "cycle_ms_p50": round(conc["cycle_p50"], 3),
           "sequential_exchange_ms_p50": round(seq["cycle_p50"], 3),
           "sequential_missed_periods": seq["missed"], "cycles": conc["cycles"]}
    if args.json:
        emit_json(out)
        return 0
    table(["figure", "concurrent", "sequential", "target"], [
        ["COM1 exchange p50 / p99 / max",
         f"{out['exchange_ms_p50']:.2f} / {out['exchange_ms_p99']:.2f} / "
         f"{out['exchange_ms_max']:.2f} ms", "", "p99 <= 14.0 ms"],
        ["COM2 exchange p50 / p99", f"{out['com2_exchange_ms_p50']:.2f} / "
         f"{out['com2_exchange_ms_p99']:.2f} ms", "", ""],
        ["both ports serviced, p50", f"{out['cycle_ms_p50']:.2f} ms",
         f"{out['sequential_exchange_ms_p50']:.2f} ms", "< 20 ms"],
        ["missed periods", out["missed_periods"], out["sequential_missed_periods"], "0"],
        ["compute per cycle p50 / p99 (EKF + FLC)",
         f"{out['compute_ms_p50']:.3f} / {out['compute_ms_p99']:.3f} ms", "", "p99 < 1 ms"],
    ])
    return 0
