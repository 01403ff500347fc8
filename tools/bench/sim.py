"""Simulated seconds per wall second (one robot, every sensor on, 1 ms step) and batch speed."""

from __future__ import annotations

import argparse
import time

import numpy as np

from protocols.icd import PERIOD_S
from sim import Simulator, load_scenario
from sim.batch import BatchSim
from sim.simulator import WheelInput
from tools.bench import emit_bench
from tools.report import table


def single(seconds: float, segment_s: float, engine: str = "numpy") -> float:
    sc = load_scenario("default")
    sim = Simulator(sc, engine=engine)
    n = int(seconds / segment_s)
    w = time.perf_counter()
    for k in range(n):
        turn = 0.05 * np.sin(k * segment_s)
        sim.set_wheels(k * segment_s, WheelInput(0.30 - turn, "drive"),
                       WheelInput(0.30 + turn, "drive"))
        sim.advance_to((k + 1) * segment_s)
    return n * segment_s / (time.perf_counter() - w)


def batch(n_robots: int, steps: int) -> tuple[float, float]:
    # the batch models the random slip only (sim/batch.py)
    sc = load_scenario("default").replace(**{"obstacles": [], "errors.slip_per_accel_s2_m": 0.0,
                                             "errors.slip_per_turn_s_rad": 0.0})
    b = BatchSim(sc, list(range(n_robots)))
    b.set_targets(np.full((n_robots, 2), 0.3), np.full((n_robots, 2), 0.02))  # not ICD: motor tau
    w = time.perf_counter()
    for _ in range(steps // 20):
        b.step(20)
    el = time.perf_counter() - w
    return n_robots * (steps // 20) * 20 / el, el


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=60.0, help="simulated seconds (default 60)")
    p.add_argument("--robots", type=int, default=1000, help="batch size N (default 1000)")


def run(args: argparse.Namespace) -> int:
    ctrl = single(args.seconds, PERIOD_S)  # inputs every control period
    long = single(args.seconds, 1.0)
    # the rig's workload: two board requests per 20 ms cycle, a segment of ~10 steps each
    short_np = single(args.seconds / 4, 0.01)
    short_sc = single(args.seconds / 4, 0.01, "scalar")
    rate, _ = batch(args.robots, 2000)
    if args.json:
        emit_bench({"realtime_factor": round(long, 1),
                   "realtime_factor_20ms_inputs": round(ctrl, 1),
                   "realtime_factor_10ms_numpy": round(short_np, 1),
                   "realtime_factor_10ms_scalar": round(short_sc, 1),
                   "batch_robot_steps_per_s": round(rate), "batch_robots": args.robots})
        return 0
    print("simulator speed, 1 ms step, every sensor on (default scenario)")
    table(["workload", "result", "target"], [
        ["one robot, inputs change every 1 s", f"{long:.0f}x real time", ">= 1000x"],
        ["one robot, inputs change every 20 ms", f"{ctrl:.0f}x real time", "-"],
        ["one robot, 10 ms segments, numpy engine", f"{short_np:.0f}x real time", "-"],
        ["one robot, 10 ms segments, scalar engine", f"{short_sc:.0f}x real time", "-"],
        [f"batch of {args.robots} robots", f"{rate:.3g} robot-steps/s", ">= 1e6"],
    ])
    print("realtime_factor is the 1 s workload: the numpy engine advances one constant-input "
          "segment per array evaluation, so its speed grows with the segment length; the "
          "scalar engine (the rig's) costs the same per step whatever the segment")
    return 0
