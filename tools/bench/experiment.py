"""Virtual-time speed-up of a whole closed-loop run, and experiment runs per minute.

One run is the real master against the real boards (byte-level wire model, simulator,
EKF, FLC) over in-memory links under the virtual clock: the default scenario to its
goal, with its telemetry recorded, as ``hil experiment`` runs it.  The speed-up is
robot seconds per wall second of a run in a process that has run one before (the
median of ``--repeat``): the first run of a process also pays for importing scipy,
numba and matplotlib and loading the compiled kernels (about 1.5 s, once per worker,
whatever the number of runs), which is reported beside it.  Runs per minute are
measured by running ``--runs`` runs spread over ``--workers`` fresh local processes,
their start-up included.
"""

from __future__ import annotations

import argparse
import statistics
import time

from protocols.errors import HilError
from tools.bench import emit_bench
from tools.experiments.runner import Case, run_cases
from tools.report import table


def add_arguments(p: argparse.ArgumentParser) -> None:
    from tools.args import positive_int

    p.add_argument("--scenario", default="default", help="scenario to run (default: default)")
    p.add_argument("--workers", type=positive_int, default=2, help="local processes (default 2)")
    p.add_argument("--runs", type=positive_int, default=8,
                   help="runs for the per-minute rate (default 8)")
    p.add_argument("--repeat", type=positive_int, default=5,
                   help="timed runs after the first, for the speed-up (default 5)")


def _speedup(r: dict) -> float:
    if r.get("error"):
        raise HilError(f"the closed-loop run failed: {r['error']}")
    return r["sim_s"] / r["wall_s"]


def run(args: argparse.Namespace) -> int:
    first = run_cases([Case("bench", args.scenario, 1)])[0]
    cold = _speedup(first)
    warm = [_speedup(run_cases([Case("bench", args.scenario, 1)])[0])
            for _ in range(args.repeat)]
    speedup = statistics.median(warm)
    cases = [Case("bench", args.scenario, s) for s in range(1, args.runs + 1)]
    w0 = time.perf_counter()
    res = run_cases(cases, workers=args.workers)
    wall = time.perf_counter() - w0
    failed = [r for r in res if r.get("error")]
    if failed:
        raise HilError(f"{len(failed)} of {len(res)} runs failed: {failed[0]['error']}")
    per_min = len(res) / wall * 60
    if args.json:
        emit_bench({"virtual_speedup": round(speedup, 2), "runs_per_minute": round(per_min, 2),
                   "workers": args.workers, "runs": args.runs,
                   "virtual_speedup_runs": [round(s, 2) for s in warm],
                   "first_run_speedup": round(cold, 2),
                   "run_robot_s": round(first["sim_s"], 2),
                   "run_wall_s": round(first["sim_s"] / speedup, 3)})
        return 0
    print(f"closed-loop run of scenario {args.scenario!r} in virtual time "
          f"({first['sim_s']:.1f} s of robot time, {first['sim_s'] / speedup:.2f} s of wall "
          f"time)")
    table(["figure", "result", "target"], [
        [f"virtual-time speed-up (median of {args.repeat} runs)", f"{speedup:.1f}x real time",
         ">= 100x"],
        ["  its runs", " ".join(f"{s:.1f}" for s in warm), ""],
        ["  first run of a process (imports, kernels)", f"{cold:.1f}x", ""],
        [f"runs per minute, {args.workers} workers, {args.runs} runs", f"{per_min:.1f}", "-"],
    ])
    return 0
