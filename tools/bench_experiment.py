"""Virtual-time speed-up of a whole closed-loop run, and experiment runs per minute.

One run is the real master against the real boards (byte-level wire model, simulator,
EKF, FLC) over in-memory links under the virtual clock: the default scenario to its
goal.  The speed-up is robot seconds per wall second; runs per minute are measured by
running ``--runs`` such runs spread over ``--workers`` local processes.
"""

from __future__ import annotations

import argparse
import time

from .experiment import Case, run_cases
from .report import emit_json, table


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="default", help="scenario to run (default: default)")
    p.add_argument("--workers", type=int, default=2, help="local processes (default 2)")
    p.add_argument("--runs", type=int, default=4, help="runs for the per-minute rate (default 4)")


def run(args: argparse.Namespace) -> int:
    one = run_cases([Case("bench", args.scenario, 1)])[0]
    if one.get("error"):
        raise RuntimeError(f"the closed-loop run failed: {one['error']}")
    speedup = one["sim_s"] / one["wall_s"]
    cases = [Case("bench", args.scenario, s) for s in range(1, args.runs + 1)]
    w0 = time.perf_counter()
    res = run_cases(cases, workers=args.workers)
    wall = time.perf_counter() - w0
    per_min = len(res) / wall * 60
    if args.json:
        emit_json({"virtual_speedup": round(speedup, 2), "runs_per_minute": round(per_min, 2),
                   "workers": args.workers, "run_robot_s": round(one["sim_s"], 2),
                   "run_wall_s": round(one["wall_s"], 2)})
        return 0
    print(f"closed-loop run of scenario {args.scenario!r} in virtual time "
          f"({one['sim_s']:.1f} s of robot time)")
    table(["figure", "result", "target"], [
        ["virtual-time speed-up, one run", f"{speedup:.1f}x real time", ">= 100x"],
        [f"runs per minute, {args.workers} workers", f"{per_min:.1f}", "-"],
    ])
    return 0
