"""The CAN master against the CAN rig in one process: ``hil run --can``, the experiments
and the tests all run this one loop."""

from __future__ import annotations

from typing import Any

from firmware_emu.can_rig import CanRig, CanRigConfig
from master.can_master import CanMaster, CanMasterConfig, CanResult
from protocols.errors import ConfigError
from protocols.link import run
from sim import Scenario


def can_master_config(scenario: Scenario, **over: Any) -> CanMasterConfig:
    """The scenario's target, tolerance, duration and first line, then ``over``."""
    g = scenario.data.get("goal")
    if g is None:
        raise ConfigError(f"scenario {scenario.name} has no [goal]")
    cfg: dict[str, Any] = {"target": (g["x_m"], g["y_m"]), "tolerance_m": g["tolerance_m"],
                           "time_limit_s": scenario.data["scenario"]["duration_s"]}
    ln = scenario.data.get("line")
    if ln:
        cfg["line"] = (*ln["from_m"], *ln["to_m"])
    cfg.update({k: v for k, v in over.items() if v is not None})
    return CanMasterConfig(**cfg)


def run_can(scenario: Scenario, seed: int | None = None, virtual: bool = True,
            bus: str = "memory", channel: str = "hil", bus_log: str | None = None,
            **over: Any) -> tuple[CanResult, CanRig]:
    """The master (``CanMasterConfig`` fields in ``over``) against the rig, under the
    virtual clock or (``virtual=False``) the real one; ``bus``: the in-memory bus or a
    python-can interface, ``bus_log``: the bus log (.log or .asc).  The world is advanced
    to the master's end, so ``rig.sim`` has the truth of the whole run."""
    cfg = can_master_config(scenario, **over)

    async def main() -> tuple[CanResult, CanRig]:
        rig = CanRig(CanRigConfig(scenario, seed=seed, bus=bus, channel=channel, log=bus_log))
        await rig.start()
        try:
            res = await CanMaster(cfg, rig.port("PC104")).run()
            assert rig.sim is not None
            rig.sim.advance_to(rig.clock.now() - rig.t0)
            return res, rig
        finally:
            await rig.stop()

    return run(main, virtual=virtual, start=100.0)
