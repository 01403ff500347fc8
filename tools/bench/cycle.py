"""The master's 20 ms cycle against the rig on ptys: exchanges, period, compute and CPU.

``compute`` is the wall time of the estimate and control steps (EKF, controller, command);
``cpu`` is the CPU time (the master thread's) of everything a cycle does between its
wake-up and its next sleep, the reads and the judging of the replies and the telemetry row
included, and its share of the 20 ms period is what the master leaves to spare.  The
period is the spacing of the master's own command writes (loop time).
"""

from __future__ import annotations

import argparse
import sys
import time

from master.program import MasterConfig
from protocols.icd import BAUD, PERIOD_S
from protocols.link import run as run_loop
from protocols.link.clock import try_realtime_priority
from tools.harness.rigproc import RigChild
from tools.harness.serial_master import run_master
from tools.report import quantile, table


def cycles(n: int, sequential: bool) -> dict:
    with RigChild("--no-vision") as rig:
        cfg = MasterConfig(goal=(1000.0, 0.0), time_limit_s=n * PERIOD_S,
                           sequential=sequential, give_up_s=5.0)
        from master.kernels import use_plain_kernels
        use_plain_kernels()  # as hil master runs
        cpu0, w0 = time.process_time(), time.monotonic()
        res = run_loop(lambda: run_master(cfg, rig.info["com1"], rig.info["com2"], None, BAUD))
        share = (time.process_time() - cpu0) / (time.monotonic() - w0)
    period = [(b - a) * 1000 for a, b in zip(res.sent_t, res.sent_t[1:], strict=False)]
    return {"com1": res.com1, "com2": res.com2, "missed": res.missed_periods,
            "compute_p99": quantile(res.compute_ms, 0.99),
            "compute_p50": quantile(res.compute_ms, 0.5),
            "cpu_p50": quantile(res.cpu_ms, 0.5), "cpu_p99": quantile(res.cpu_ms, 0.99),
            "period_p50": quantile(period, 0.5), "period_p95": quantile(period, 0.95),
            "period_p99": quantile(period, 0.99), "process_cpu_share": share,
            "cycle_p50": quantile(res.cycle_ms, 0.5), "cycles": res.cycles}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cycles", type=int, default=3000, help="cycles (default 3000 = 60 s)")
    p.add_argument("--sequential-cycles", type=int, default=250,
                   help="cycles of the one-port-after-the-other run (default 250)")


def run(args: argparse.Namespace) -> int:
    from tools.bench import emit_bench
    fifo = try_realtime_priority()
    if not args.json:
        print(f"running {args.cycles} concurrent cycles ({args.cycles * PERIOD_S:.0f} s) ...",
              file=sys.stderr)
    conc = cycles(args.cycles, False)
    seq: dict = {"cycle_p50": float("nan"), "missed": None}
    if args.sequential_cycles > 0:
        if not args.json:
            print(f"running {args.sequential_cycles} sequential cycles ...", file=sys.stderr)
        seq = cycles(args.sequential_cycles, True)
    period_ms = PERIOD_S * 1000
    out = {"exchange_ms_p50": conc["com1"]["exchange_ms_p50"],
           "exchange_ms_p99": conc["com1"]["exchange_ms_p99"],
           "exchange_ms_max": conc["com1"]["exchange_ms_max"],
           "com2_exchange_ms_p50": conc["com2"]["exchange_ms_p50"],
           "com2_exchange_ms_p99": conc["com2"]["exchange_ms_p99"],
           "missed_periods": conc["missed"], "compute_ms_p99": round(conc["compute_p99"], 4),
           "compute_ms_p50": round(conc["compute_p50"], 4),
           "cpu_ms_p50": round(conc["cpu_p50"], 4), "cpu_ms_p99": round(conc["cpu_p99"], 4),
           "cpu_share_of_period_p99": round(conc["cpu_p99"] / period_ms, 4),
           "process_cpu_share": round(conc["process_cpu_share"], 4),
           "period_ms_p50": round(conc["period_p50"], 3),
           "period_ms_p95": round(conc["period_p95"], 3),
           "period_ms_p99": round(conc["period_p99"], 3),
           "cycle_ms_p50": round(conc["cycle_p50"], 3),
           "sequential_exchange_ms_p50": (round(seq["cycle_p50"], 3)
                                          if seq["missed"] is not None else None),
           "sequential_missed_periods": seq["missed"], "cycles": conc["cycles"]}
    if args.json:
        emit_bench(out, fifo)
        return 0
    table(["figure", "concurrent", "sequential", "target"], [
        ["COM1 exchange p50 / p99 / max",
         f"{out['exchange_ms_p50']:.2f} / {out['exchange_ms_p99']:.2f} / "
         f"{out['exchange_ms_max']:.2f} ms", "", "p99 <= 14.0 ms"],
        ["COM2 exchange p50 / p99", f"{out['com2_exchange_ms_p50']:.2f} / "
         f"{out['com2_exchange_ms_p99']:.2f} ms", "", ""],
        ["command period p50 / p95 / p99", f"{out['period_ms_p50']:.2f} / "
         f"{out['period_ms_p95']:.2f} / {out['period_ms_p99']:.2f} ms", "",
         "p95 within 0.5 ms of 20"],
        ["both ports serviced, p50", f"{out['cycle_ms_p50']:.2f} ms",
         f"{out['sequential_exchange_ms_p50']:.2f} ms", "< 20 ms"],
        ["missed periods", out["missed_periods"], out["sequential_missed_periods"], "0"],
        ["compute per cycle p50 / p99 (EKF + FLC)",
         f"{out['compute_ms_p50']:.3f} / {out['compute_ms_p99']:.3f} ms", "", "p99 < 2 ms"],
        ["CPU per cycle p50 / p99 (all of it)",
         f"{out['cpu_ms_p50']:.3f} / {out['cpu_ms_p99']:.3f} ms "
         f"({out['cpu_share_of_period_p99']:.1%} of the period)", "", ""],
        ["master process CPU, share of a core", f"{out['process_cpu_share']:.1%}", "", ""],
    ])
    return 0
