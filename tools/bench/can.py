"""CAN timing over python-can's virtual bus: period jitter and the master's reaction time.

Every periodic frame's period jitter, and the master's reaction time from a SONAR frame to
the next DRIVE_CMD."""

from __future__ import annotations

import argparse
import asyncio

import numpy as np

from protocols import icd
from protocols.link import run as run_loop
from protocols.link.clock import try_realtime_priority
from sim import load_scenario
from tools.bench import emit_bench
from tools.process import prompt_gil
from tools.report import table

NAMES = {0x181: "DRIVE_FB", 0x201: "NAV_POSE", 0x202: "NAV_RATE", 0x301: "SONAR_A",
         0x302: "SONAR_B", 0x101: "DRIVE_CMD", 0x701: "HEARTBEAT_PC104",
         0x702: "HEARTBEAT_DRIVE", 0x703: "HEARTBEAT_NAV", 0x704: "HEARTBEAT_SONAR"}


async def measure(seconds: float) -> tuple[dict[str, dict[str, float]], list[float]]:
    from firmware_emu.can_rig import CanRig, CanRigConfig
    from master.can_master import CanMaster, CanMasterConfig

    rig = CanRig(CanRigConfig(load_scenario("adaptive-obstacles"), bus="virtual",
                              channel="hil-bench"))
    await rig.start()
    spy = rig.port("SPY")
    m = CanMaster(CanMasterConfig(target=(0.5, 9.0), time_limit_s=seconds), rig.port("PC104"))
    task = asyncio.ensure_future(m.run())
    stamps: dict[int, list[float]] = {}
    while not task.done():
        try:
            t, fid, _ = await asyncio.wait_for(spy.recv(), 0.2)
        except TimeoutError:
            continue
        stamps.setdefault(fid, []).append(t)
    res = await task
    await rig.stop()
    out = {}
    for fid, ts in sorted(stamps.items()):
        name = NAMES.get(fid, hex(fid))
        base = name.split("_")[0] if name.startswith("HEARTBEAT") else name
        period = icd.CAN_PERIOD_S.get(base, 0.0)
        d = np.diff(ts)
        if len(d) < 3 or not period:
            continue
        jit = np.abs(d - period) * 1000
        out[name] = {"period_ms": period * 1000, "frames": len(ts),
                     "jitter_ms_p50": float(np.percentile(jit, 50)),
                     "jitter_ms_p99": float(np.percentile(jit, 99))}
    return out, res.reaction_ms


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=20.0, help="run length (default 20)")


def run(args: argparse.Namespace) -> int:
    try_realtime_priority()
    prompt_gil()
    per, react = run_loop(lambda: measure(args.seconds))
    fast = [v["jitter_ms_p99"] for v in per.values() if v["period_ms"] <= 20]
    out = {"period_jitter_ms_p99": round(max(fast), 3) if fast else None,
           "reaction_ms_p50": round(float(np.percentile(react, 50)), 3) if react else None,
           "per_frame": {k: {kk: round(vv, 3) for kk, vv in v.items()} for k, v in per.items()}}
    if args.json:
        emit_bench(out)
        return 0
    print(f"CAN over python-can's virtual bus, {args.seconds:.0f} s, rig and master in one "
          "process (the virtual bus does not cross processes)")
    table(["frame", "period", "frames", "jitter p50", "jitter p99"],
          [[k, f"{v['period_ms']:.0f} ms", v["frames"], f"{v['jitter_ms_p50']:.3f} ms",
            f"{v['jitter_ms_p99']:.3f} ms"] for k, v in per.items()])
    print(f"worst p99 jitter at 20 ms periods: {out['period_jitter_ms_p99']} ms (target < 2 ms); "
          f"SONAR to next DRIVE_CMD p50: {out['reaction_ms_p50']} ms")
    return 0
