"""The real master against the real boards in one process: in memory under the virtual
clock (deterministic, faster than real time) for tests and experiments."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from firmware_emu.faults import PortFaults
from firmware_emu.rig import Rig, RigConfig
from protocols.link import run
from sim import Scenario

from .program import Master, MasterConfig, MasterResult
from .vision import SimVision


@dataclass
class LoopRun:
    result: MasterResult
    truth: list[tuple[float, float, float, float]]
    collisions: list[Any]
    final_truth: tuple[float, float, float]
    t0: float

    def final_error(self, which: str) -> float:
        est = self.result.ekf if which == "ekf" else self.result.odometry
        return math.hypot(est[0] - self.final_truth[0], est[1] - self.final_truth[1])


def master_config_for(scenario: Scenario, **over: Any) -> MasterConfig:
    g = scenario.data["goal"]
    x0, y0, _ = scenario.start
    kw: dict[str, Any] = dict(goal=(g["x_m"], g["y_m"]), start=(x0, y0),
                              tolerance_m=g["tolerance_m"],
                              time_limit_s=scenario.data["scenario"]["duration_s"])
    kw.update(over)
    return MasterConfig(**kw)


def run_virtual(scenario: Scenario, seed: int | None = None,
                faults: dict[str, PortFaults] | None = None, **master_over: Any) -> LoopRun:
    async def main() -> LoopRun:
        rig = Rig(RigConfig(scenario, seed=seed, transport="memory", faults=faults or {}))
        await rig.start()
        try:
            m = Master(master_config_for(scenario, **master_over), rig.user_ends["com1"],
                       rig.user_ends["com2"], SimVision(rig))
            res = await m.run()
            assert rig.sim is not None
            rig.sim.advance_to(res.t_end - rig.t0)
            return LoopRun(res, list(rig.sim.truth), list(rig.sim.collisions),
                           rig.sim.pose(), rig.t0)
        finally:
            await rig.stop()

    return run(main, virtual=True, start=1000.0)
