"""The CAN master against the CAN rig in virtual time: the obstacle run, lost nodes, bad frames."""

from __future__ import annotations

import asyncio
import math

import pytest

from firmware_emu.can_rig import CanRig, CanRigConfig
from master.can_master import CanMaster, CanMasterConfig
from protocols import can as cdb
from protocols.link import Clock, run
from sim import load_scenario
from tools.harness.can_loop import run_can


def test_obstacle_run_reaches_the_target_without_collision():
    """Li & Zhang's run: (0, 0, 0) to (0.5, 9) m with boxes across the straight line."""
    sc = load_scenario("adaptive-obstacles")
    res, rig = run_can(sc)
    assert res.goal_reached and not rig.sim.collisions
    # the boxes were in the way: the robot left the straight line by more than a box's width
    assert max(abs(x - y / 18) for _, x, y, _ in res.poses) > 0.5
    assert res.reaction_ms and max(res.reaction_ms) <= 20.0 + 1e-6  # next 20 ms tick
    x, y, _ = rig.sim.pose()
    assert math.hypot(x - 0.5, y - 9.0) < 0.5


def test_a_lost_heartbeat_stops_the_drive_within_1_5_s():
    async def main():
        rig = CanRig(CanRigConfig(load_scenario("adaptive-line")))
        await rig.start()
        logs: list[str] = []
        m = CanMaster(CanMasterConfig(target=(0.1, 10.0), log=logs.append), rig.port("PC104"))
        task = asyncio.ensure_future(m.run())
        await Clock().sleep(2.0)
        t_kill = Clock.now()
        rig.kill("SONAR")
        res = await task
        t_end = Clock.now()
        await Clock().sleep(0.5)
        speeds = rig.sim.wheel_speeds()
        await rig.stop()
        return res, logs, t_end - t_kill, speeds

    res, logs, took, speeds = run(main, virtual=True, start=100.0)
    assert res.lost_nodes == ["SONAR"] and "node lost" in res.reason
    assert any("SONAR node lost" in m for m in logs)
    assert 1.0 < took <= 1.5 + 0.5 + 0.02  # last heartbeat up to 0.5 s before the kill
    assert speeds == (0.0, 0.0)  # enable = 0: the wheels stopped


def test_bad_frames_on_the_bus_are_counted_and_survived():
    async def main():
        rig = CanRig(CanRigConfig(load_scenario("adaptive-line")))
        await rig.start()
        junk = rig.port("JUNK")
        m = CanMaster(CanMasterConfig(target=(0.1, 10.0), time_limit_s=1.0), rig.port("PC104"))
        task = asyncio.ensure_future(m.run())
        for _ in range(10):
            junk.send(0x201, bytes(3))  # NAV_POSE with a wrong DLC
            junk.send(0x555, bytes(8))  # unknown id
            await Clock().sleep(0.05)
        res = await task
        await rig.stop()
        return res

    res = run(main, virtual=True, start=100.0)
    assert res.wrong_dlc == 10 and res.unknown_id == 10
    assert res.commands > 30 and res.reason == "time limit"


def test_heartbeats_and_drive_commands_on_schedule():
    async def main():
        rig = CanRig(CanRigConfig(load_scenario("adaptive-line")))
        await rig.start()
        spy = rig.port("SPY")
        m = CanMaster(CanMasterConfig(target=(0.1, 10.0), time_limit_s=1.2), rig.port("PC104"))
        task = asyncio.ensure_future(m.run())
        got = []
        while not task.done():
            try:
                got.append(await asyncio.wait_for(spy.recv(), 0.1))
            except TimeoutError:
                pass
        await rig.stop()
        return got

    got = run(main, virtual=True, start=100.0)
    cmd = [t for t, f, _ in got if f == 0x101]
    hb = [t for t, f, _ in got if f == 0x701]
    gaps = [b - a for a, b in zip(cmd, cmd[1:], strict=False)]
    assert len(hb) >= 3 and all(abs(g - 0.020) < 1e-6 for g in gaps[1:-1])
    states = {cdb.decode(f, d)[1]["state"] for _, f, d in got if f == 0x701}
    assert states == {cdb.STATE_OPERATIONAL}  # the master's own heartbeat payload


def test_line_tracking_experiment_as_measured():
    """Li & Zhang's line-tracking run (y = 100 x from (0, 0) at pi/3, delta_max 0.01 m/s,
    k = 0.6, gamma = 0.05), non-adaptive against adaptive, truth distance of C from the line.

    The master tracks the scenario's line itself (P starts on it, so C starts 7.4 cm off).
    The paper reports the non-adaptive law departing by more than 5 cm and not converging.
    That is NOT reproduced: with delta in the linear speed only (the paper's own model,
    eq. 12) delta drops out of z' when the robot heads along the line, and the nominal law
    converges too; both stay within a centimetre after 10 s (measured, seeds 1-2: at most
    0.5-0.6 cm, the estimate's own error).  This test pins what we measure, so a change of
    the delta model that reproduces the paper must update it knowingly."""
    from master.adaptive import Line
    sc = load_scenario("adaptive-line")
    line = Line.through(0.0, 0.0, 0.1, 10.0)
    L = sc.data["robot"]["mass_centre_offset_m"]
    for adaptive in (False, True):
        res, rig = run_can(sc, adaptive=adaptive, avoid=False)
        assert res.goal_reached
        d = [(t, line.distance(x + L * math.cos(th), y + L * math.sin(th)))
             for t, x, y, th in rig.sim.truth]
        assert d[0][1] == pytest.approx(0.15 * math.sin(math.atan(100) - math.pi / 3), abs=1e-3)
        # the master's own first line is the paper's: its z distance starts at the same 7.4 cm
        assert res.z_distance_m[0][1] == pytest.approx(d[0][1], abs=0.01)
        late = max(v for t, v in d if t > 10.0)
        assert late < 0.02, (adaptive, late)
