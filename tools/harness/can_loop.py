"""The CAN master against the CAN rig in one process."""

from __future__ import annotations

from firmware_emu.can_rig import CanRig, CanRigConfig
from master.can_master import CanMaster, CanMasterConfig, CanResult
from protocols.link import run
from sim import Scenario


def run_can_virtual(scenario: Scenario, seed: int | None = None, virtual: bool = True,
                    **over: object) -> tuple[CanResult, CanRig]:
    """The CAN master against the CAN rig in one process, under the virtual clock (or the
    real one with ``virtual=False``: the same in-memory bus, real-time periods)."""
    g = scenario.data["goal"]
    ln = scenario.data.get("line")
    if ln and "line" not in over:
        over["line"] = (*ln["from_m"], *ln["to_m"])

    async def main():  # noqa: ANN202
        rig = CanRig(CanRigConfig(scenario, seed=seed))
        await rig.start()
        try:
            m = CanMaster(CanMasterConfig(target=(g["x_m"], g["y_m"]),
                                          tolerance_m=g["tolerance_m"],
                                          time_limit_s=scenario.data["scenario"]["duration_s"],
                                          **over), rig.port("PC104"))
            res = await m.run()
            rig.sim.advance_to(res.time_s)
            return res, rig
        finally:
            await rig.stop()

    return run(main, virtual=virtual, start=100.0)
