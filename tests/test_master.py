"""The master: pure parts, closed loops in virtual time, and the real thing over ptys."""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_emu.rig import Rig, RigConfig
from master.avoidance import Avoidance, Obstacle, literal, nearest
from master.estimation import PaperEKF, f, jacobians
from master.fuzzy import SPEED_CENTRES, ChoomuangFLC, rule_table, tri
from master.program import command_from_velocities
from master.sensors import SensorSpecs
from protocols.errors import ConfigError
from protocols.link import Clock
from protocols.numeric import wrap_pi as wrap
from sim import load_scenario
from tools.harness.closedloop import run_virtual

from .budget import examples
from .processes import ROOT, RigProcess, wait_for_rows


# -- pure parts ---------------------------------------------------------------------------
@pytest.mark.parametrize("x,u", [((0.1, -0.2, 0.3), (0.01, 0.008)),
                                 ((1.0, 2.0, -2.9), (-0.004, 0.006)),
                                 ((0.0, 0.0, 1.57), (0.02, 0.02))])
def test_paper_jacobians_match_finite_differences(x, u):
    x, u, b = np.array(x), np.array(u), 0.208
    A, B = jacobians(x, u, b)
    eps = 1e-7
    num_a = np.column_stack([(f(x + eps * e, u, b) - f(x - eps * e, u, b)) / (2 * eps)
                             for e in np.eye(3)])
    num_b = np.column_stack([(f(x, u + eps * e, b) - f(x, u - eps * e, b)) / (2 * eps)
                             for e in np.eye(2)])
    assert A == pytest.approx(num_a, abs=1e-6)
    assert B == pytest.approx(num_b, abs=1e-6)


@given(x=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-3.1, 3.1)),
       u=st.tuples(st.floats(-0.02, 0.02), st.floats(-0.02, 0.02)),
       z=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-3.1, 3.1)),
       rows=st.sampled_from([(0, 1, 2), (0, 1), (2,), (0,), (1, 2)]),
       steps=st.integers(1, 4))
@settings(max_examples=examples(60), deadline=None)
def test_ekf_is_filterpys_predict_and_update(x, u, z, rows, steps):
    """PaperEKF's prediction (Q written out) and its update for H = rows of I give what
    filterpy's stock ExtendedKalmanFilter does with A, B Gamma B^T + Q_sys and H."""
    from filterpy.kalman import ExtendedKalmanFilter

    b = 0.208
    ours = PaperEKF(*x, b)
    ref = ExtendedKalmanFilter(dim_x=3, dim_z=len(rows))
    ref.x, ref.P = ours.x.copy(), ours.P.copy()
    H = np.eye(3)[list(rows)]

    def residual(a, bb):  # noqa: ANN001, ANN202
        y = a - bb
        if 2 in rows:
            y[rows.index(2)] = wrap(y[rows.index(2)])
        return y

    for k in range(steps):
        dR, dL = u[0] * (k + 1), u[1]
        ours.predict_wheels(dR, dL)
        A, B = jacobians(ref.x, np.array([dR, dL]), b)
        gamma = np.diag([(ours.k_wheel * abs(dR)) ** 2 + ours.count_var,
                         (ours.k_wheel * abs(dL)) ** 2 + ours.count_var])
        ref.F, ref.Q = A, B @ gamma @ B.T + ours.Q_sys
        ref.x = f(ref.x, np.array([dR, dL]), b)
        ref.P = A @ ref.P @ A.T + ref.Q
        ref.x[2] = wrap(ref.x[2])
        assert ours.x == pytest.approx(ref.x, rel=1e-9, abs=1e-12)
        assert ours.P == pytest.approx(ref.P, rel=1e-9, abs=1e-12)
        # R from the specifications, the position's grown with the path counted so far
        path = sum(abs(u[0] * (j + 1) + u[1]) / 2 for j in range(k + 1))
        r = [ours.specs.position_variance(path)] * 2 + [ours.specs.heading_variance()]
        R = np.diag(r)[np.ix_(rows, rows)]
        vals = [z[i] if i in rows else None for i in range(3)]
        ours.correct(*vals)
        ref.update(np.array([z[i] for i in rows]), lambda _x: H, lambda xx: H @ xx, R=R,
                   residual=residual)
        ref.x[2] = wrap(ref.x[2])
        assert ours.x == pytest.approx(ref.x, rel=1e-9, abs=1e-12)
        assert ours.P == pytest.approx(ref.P, rel=1e-9, abs=1e-12)
        for name in ("S", "K", "y", "x_post", "P_post"):
            # to rounding: K grows to 10 and more, where 1e-12 absolute is 1e-13 relative
            assert getattr(ours, name) == pytest.approx(getattr(ref, name), rel=1e-9,
                                                        abs=1e-12), name


def test_r_is_derived_from_the_sensor_specifications():
    """The compass: 0.1 deg resolution and 1 deg accuracy give 1.0004 deg.  The position
    sensor: one 400 cpi count's quantisation at its zero (18 um), then its 2 % scale and
    the compass's 1 deg (board II's conversion) per metre of path counted: 26.5 mm after
    a metre, 53 mm after two; after POS_LOST it starts again from the estimate's own."""
    specs = SensorSpecs()
    assert math.degrees(math.sqrt(specs.heading_variance())) == pytest.approx(1.0004, abs=1e-4)
    assert math.sqrt(specs.position_variance(0.0)) == pytest.approx(18.3e-6, rel=1e-2)
    ekf = PaperEKF(0.0, 0.0, 0.0, 0.208, specs=specs)
    assert ekf.R_full[2, 2] == specs.heading_variance()
    for _ in range(100):  # 1 m straight ahead, 10 mm a period
        ekf.predict_wheels(0.01, 0.01)
        ekf.correct(float(ekf.x[0]), float(ekf.x[1]), float(ekf.x[2]))
    assert ekf.sensor_path_m == pytest.approx(1.0)
    assert math.sqrt(ekf.R_full[0, 0]) == pytest.approx(0.0265, abs=2e-4)
    assert ekf.R_full[1, 1] == ekf.R_full[0, 0]
    for _ in range(100):
        ekf.predict_wheels(-0.01, -0.01)  # backwards counts as path too
    assert math.sqrt(ekf.R_full[0, 0]) == pytest.approx(0.0530, abs=4e-4)
    p_xy = float(ekf.P[0, 0] + ekf.P[1, 1]) / 2
    ekf.reanchor()
    assert ekf.sensor_path_m == 0.0
    assert ekf.R_full[0, 0] == pytest.approx(p_xy + specs.position_variance(0.0))
    # other hardware: other data sheets, other R
    coarse = PaperEKF(0.0, 0.0, 0.0, 0.208, specs=SensorSpecs(
        compass_accuracy_deg=2.0, position_counts_per_inch=100, position_scale_accuracy=0.05))
    assert coarse.R_full[2, 2] > 3.9 * ekf.R_full[2, 2]
    assert coarse.R_full[0, 0] == pytest.approx(16 * specs.position_variance(0.0))


def _gated_headings(specs: SensorSpecs, cycles: int = 3000) -> int:
    """A standing robot's EKF fed a compass with 0.2 deg of noise over a slow 1 deg
    residual (the as-built compass of the Table 5 scenarios)."""
    rng = np.random.default_rng(5)
    ekf = PaperEKF(0.0, 0.0, 0.0, 0.208, specs=specs)
    for k in range(cycles):
        ekf.predict_wheels(0.0, 0.0)
        th = math.radians(math.sin(k / 500) + rng.normal(0.0, 0.2))
        ekf.correct(*ekf.gate(0.0, 0.0, th))
    return ekf.gated["heading"]


def test_the_specified_r_keeps_a_good_compass_inside_the_gate():
    """With R from the compass's specification no reading of a good compass is refused;
    with R its resolution alone (what a reading of "0.1 deg" as the noise would give) the
    gate refuses 95 of 3000, ten times and more what a consistent filter's 0.999 gate
    would (3): R decides what the gate may call an outlier."""
    assert _gated_headings(SensorSpecs()) == 0
    assert _gated_headings(SensorSpecs(compass_accuracy_deg=0.0)) > 30


def test_ekf_skips_invalid_measurements_and_wraps_heading():
    ekf = PaperEKF(0.0, 0.0, math.radians(179.0), 0.208)
    ekf.predict_wheels(0.0, 0.0)
    ekf.correct(None, None, math.radians(-179.0))  # 2 degrees away across the wrap
    assert abs(math.degrees(ekf.x[2])) > 178.9  # moved toward -179 the short way
    before = ekf.x.copy()
    ekf.correct(None, None, None)
    assert np.array_equal(ekf.x, before)
    ekf.correct(0.5, None, None)  # x only: y untouched except through correlation
    assert ekf.x[0] > 0.1 and abs(ekf.x[1] - before[1]) < 1e-4  # y only via P's correlation


def test_flc_paper_examples_and_directions():
    flc = ChoomuangFLC()
    right, left = flc(0.0, 1.0)  # ZE and N: left SLBW, right SLFW: straight, slowly
    assert right == pytest.approx(SPEED_CENTRES["SLFW"]) and left == pytest.approx(-40.0)
    right, left = flc(0.0, 0.0)  # every Z rule says S
    assert right == 0 and left == 0
    right, left = flc(30.0, 2.0)  # theta_error > 0 turns clockwise: left faster forward
    assert -left > right
    grid_r, grid_l = flc(np.linspace(-90, 90, 7), np.full(7, 4.0))
    assert grid_r.shape == (7,)


def test_set_banks_equal_the_membership_functions():
    from master.fuzzy import DIST_MF, THETA_MF, SetBank
    for mfs, xs in ((THETA_MF, np.linspace(-120, 120, 2401)), (DIST_MF, np.linspace(-1, 6, 701))):
        bank = SetBank(mfs)
        mu = bank(xs)
        for i, name in enumerate(bank.names):
            assert np.array_equal(mu[i], mfs[name](xs)), name


def test_rule_base_with_undefined_set_is_refused():
    with pytest.raises(ConfigError, match="IF A AND X THEN BIG: output set 'BIG'"):
        rule_table("t", {"A": tri(0, 1, 2)}, {"X": tri(0, 1, 2)}, {"S": 0.0}, {"A": ["BIG"]},
                  ["X"])
    with pytest.raises(ConfigError, match="row set 'Q'"):
        rule_table("t", {"A": tri(0, 1, 2)}, {"X": tri(0, 1, 2)}, {"S": 0.0}, {"Q": ["S"]},
                  ["X"])


def test_velocity_to_command_mirrored_left_motor():
    fwd = command_from_velocities(3, 50.0, 50.0)  # both robot-forward: DIR1 = 1, DIR2 = 0
    assert (fwd.dir1, fwd.dir2) == (1, 0) and fwd.pwm1 == fwd.pwm2 > 128
    back = command_from_velocities(3, -50.0, -50.0)
    assert (back.dir1, back.dir2) == (0, 1)
    assert command_from_velocities(0, 0.0, 0.0).pwm1 == 0
    assert command_from_velocities(0, 1.0, 0.0).pwm2 == round((0.06 + 0.94 * 0.01) * 255)


def test_the_memory_avoidance_keeps_what_it_saw_and_steers_clear_of_all_of_it():
    """Points seen from one pose are kept in the world frame and steer the robot after they
    left the camera's view; a path clear of them all is the goal's own direction; points
    the robot has passed, or seen too long ago, are forgotten."""
    av = Avoidance("memory")
    # a wall of points 1 m ahead, across the line, seen from the origin facing +x
    wall = np.array([[1.0, y, 0.0] for y in np.linspace(-0.3, 0.3, 13)])
    av.observe(0.0, (0.0, 0.0, 0.0), wall)
    assert len(av.memory) == 13
    steer = av.theta_avoid(0.1, 0.0, 0.0, None, 3.0, (0.0, 0.0))
    assert av.active and abs(steer) > math.radians(15)
    # nothing in view now, the robot beside the wall's end: still steered clear of it
    side = math.copysign(1.0, steer)
    again = av.theta_avoid(0.5, 0.0, 0.0, None, 3.0, (0.6, 0.5 * side))
    assert av.active and math.copysign(1.0, again) == side, "it kept to its side"
    # once past (more than 0.6 m beyond the points), they are forgotten
    assert av.theta_avoid(1.0, 0.0, 0.0, None, 1.0, (1.7, 0.5 * side)) == 0.0
    assert len(av.memory) == 0 and not av.active
    # and after forget_s, however near
    av.observe(2.0, (0.0, 0.0, 0.0), wall)
    av.theta_avoid(2.0 + av.memory.forget_s + 0.1, 0.0, 0.0, None, 3.0, (0.0, 0.0))
    assert len(av.memory) == 0
    # a clear way is the goal's direction, whatever lies aside
    aside = Avoidance("memory")
    aside.observe(0.0, (0.0, 0.0, 0.0), np.array([[1.0, 1.2, 0.0]]))
    assert aside.theta_avoid(0.0, 0.0, 0.3, None, 3.0, (0.0, 0.0)) == 0.3
    with pytest.raises(ValueError, match="position"):
        Avoidance("memory").theta_avoid(0.0, 0.0, 0.0, None, 3.0)


def test_avoidance_equations():
    ob = Obstacle(2.0, math.radians(5.0))  # ahead, slightly left
    # literal eqs. 24-25: theta_obs = world direction; theta_d < 0 -> theta_g - theta_obs
    assert literal(0.3, 0.0, ob) == pytest.approx(-(0.3 + math.radians(5.0)))
    ob_r = Obstacle(2.0, math.radians(-5.0))
    assert literal(0.3, 0.0, ob_r) == pytest.approx(0.3 - math.radians(5.0))
    av = Avoidance("tangent")
    steer = av.theta_avoid(0.0, 0.0, 0.0, ob, 4.0)
    assert steer < -math.radians(4.0)  # obstacle on the left: pass it on its right
    assert av.theta_avoid(0.1, 0.0, 0.0, ob_r, 4.0) > math.radians(4.0)
    # not in the way (far to the side, or beyond the goal) -> the goal direction
    assert Avoidance("tangent").theta_avoid(0, 0, 0.2, Obstacle(2.0, math.radians(60)),
                                            4.0) == 0.2
    assert Avoidance("tangent").theta_avoid(0, 0, 0.2, ob, 1.5) == 0.2
    assert nearest(np.array([[0.0, 0.0, 0.0]])) is None  # the paper's "no obstacle"
    assert nearest(np.array([[0.3, 0.0, 0], [7.0, 0, 0], [2.0, 1.0, 0]])).d_m == \
        pytest.approx(math.hypot(2, 1))


# -- closed loops in virtual time -----------------------------------------------------------
def test_default_scenario_closed_loop_virtual():
    r = run_virtual(load_scenario("default"))
    assert r.result.goal_reached and not r.collisions
    g = load_scenario("default").goal
    # the goal's 0.10 m tolerance, judged on the EKF, plus the EKF's own error at the end
    # of this path (0.10-0.11 m on seeds 9201-9204, the robot as built)
    assert math.hypot(r.final_truth[0] - g[0], r.final_truth[1] - g[1]) < 0.25
    assert r.result.com1["exchange_ms_p50"] == pytest.approx(13.0, abs=0.01)  # 12 T + 0.5 ms
    assert r.result.com2["exchange_ms_p50"] == pytest.approx(10.717, abs=0.01)
    assert r.result.missed_periods == 0


def test_a_period_without_both_replies_is_a_missed_period():
    """``missed_periods`` counts the control periods that ran without both good replies by
    their deadline (what an adapter's latency costs), not only the periods skipped whole:
    a board silent for 0.2 s (10 periods) misses 10 periods, and nothing is skipped."""
    from tools.harness.schedule import fault

    sc = load_scenario("default").replace(**{"scenario.duration_s": 3.0})
    r = run_virtual(sc, plan=[fault("com2", at=1.0, duration=0.2, silent=True)]).result
    assert r.skipped_periods == 0
    assert r.com2["timeouts"] == 10, r.com2
    assert r.missed_periods == r.com1["timeouts"] + 10, (r.missed_periods, r.com1)


def test_with_ideal_sensors_the_ekf_beats_odometry_by_far_over_seeds():
    """The EKF as its model assumes its sensors: white noise about the truth.  Not the
    robot the paper built (the default scenario is; test_the_main_job_... below)."""
    sc = load_scenario("ideal-sensors").replace(**{"errors.wheel_diameter_left": 0.01})
    ekf, odo = [], []
    for seed in (11, 12, 13):
        r = run_virtual(sc, seed=seed)
        ekf.append(r.final_error("ekf"))
        odo.append(r.final_error("odometry"))
    # measured: EKF 1-3 mm, odometry 0.25-0.3 m
    assert all(e < o / 5 for e, o in zip(ekf, odo, strict=True)), (ekf, odo)
    assert max(ekf) < 0.02 and min(odo) > 0.05


def test_the_main_job_runs_on_the_as_built_robot_and_its_ekf_errs_like_one():
    """The default scenario is the Table 5 robot (its sensors' as-built errors): on seeds
    nobody tuned to, the EKF ends at least 20 mm from the truth and within a factor 3 of
    odometry's error, either way (measured on seeds 9201-9204: EKF 55-57 mm, odometry
    92-118 mm)."""
    sc = load_scenario("default")
    assert sc["sensors"]["position"]["scale_error_fwd"] == 0.02
    assert sc["sensors"]["compass"]["hard_iron_deg"] == 1.0
    for seed in (9201, 9202, 9203, 9204):
        r = run_virtual(sc, seed=seed)
        ekf, odo = r.final_error("ekf"), r.final_error("odometry")
        assert r.result.goal_reached, seed
        assert ekf >= 0.020 and odo / 3 <= ekf <= 3 * odo, (seed, ekf, odo)


def test_flagged_measurements_are_not_fed_in():
    from firmware_emu.faults import parse_fault_specs
    faults = parse_fault_specs(["com2:hdg_invalid=2+30", "com2:pos_lost=2+30"])
    sc = load_scenario("default").replace(**{"errors.wheel_diameter_left": 0.01})
    r = run_virtual(sc, seed=4, faults=faults)
    # with both sensors flagged from 2 s on, the EKF can only dead-reckon: its error grows
    # like odometry's instead of staying at millimetres
    assert r.final_error("ekf") > 0.05


def test_garbage_on_both_ports_is_counted_and_survived():
    from firmware_emu.faults import parse_fault_specs
    faults = parse_fault_specs(["com1:garbage=0.2", "com2:garbage=0.2", "com1:split=0.2",
                                "com2:delay=0.05@25"])
    r = run_virtual(load_scenario("default"), faults=faults)
    assert r.result.goal_reached and not r.collisions
    assert r.result.com1["stray_bytes"] > 0 and r.result.com2["stray_bytes"] > 0
    assert r.result.com2["timeouts"] > 0  # a 25 ms delay misses the 20 ms deadline


def test_frozen_board_link_down_then_recovers():
    from firmware_emu.faults import parse_fault_specs
    logs: list[str] = []
    r = run_virtual(load_scenario("default"), faults=parse_fault_specs(["com1:freeze=3+0.5"]),
                    log=logs.append)
    assert r.result.goal_reached
    assert any("COM1 link down" in m for m in logs) and any("link back" in m for m in logs)
    assert r.result.com1["timeouts"] >= 5


# -- over ptys, in real time -----------------------------------------------------------------
def _hil(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.realtime
def test_main_job_over_ptys_reaches_goal(tmp_path):
    """The README's main job.  Its exchange median is never below the wire's 13.0 ms; above
    14.5 ms the host was busy for the whole run (16.2 ms once in a clean-clone suite on a
    2-core host, 13.4 ms alone right after), which a second run tells apart."""
    medians = []
    for attempt in range(2):
        out = tmp_path / f"run{attempt}"
        p = _hil("run", "--out", str(out), "--json")
        assert p.returncode == 0, p.stderr
        s = json.loads(p.stdout)
        for key in ("goal_reached", "collisions", "time_s", "path_length_m",
                    "final_error_odometry_m", "final_error_ekf_m", "exchange_ms_p50",
                    "exchange_ms_p99", "missed_periods", "checksum_errors", "timeouts",
                    "run_dir", "robot"):
            assert key in s
        assert s["goal_reached"] and s["collisions"] == 0
        assert s["final_error_ekf_m"] < s["final_error_odometry_m"]
        assert 0.020 <= s["final_error_ekf_m"]  # the as-built robot's sensors err
        assert s["exchange_ms_p50"] >= 13.0  # never faster than the wire
        for name in ("telemetry.csv", "truth.csv", "trajectory.png", "summary.json"):
            assert (out / name).stat().st_size > 100
        medians.append(s["exchange_ms_p50"])
        if s["exchange_ms_p50"] < 14.5:
            return
    pytest.fail(f"the exchange median was {medians} ms in two runs: the host was busy for "
                "both, or the rig or the master is slow")


@pytest.mark.realtime
@pytest.mark.soak  # 32 s; the virtual fault soak (tests/test_robust_master.py) runs 40 seeds
def test_one_percent_drops_and_flips_on_both_ports_over_ptys(tmp_path):
    """The fault soak's short real-time run: the issue's command (fault seed 14 once
    jumped odometry 3 m), over ptys with wire timing."""
    p = _hil("run", "--out", str(tmp_path / "run"), "--json", "--fault", "com1:drop=0.01",
             "--fault", "com1:flip=0.01", "--fault", "com2:drop=0.01", "--fault",
             "com2:flip=0.01", "--seed", "1", "--fault-seed", "14")
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["goal_reached"] and s["collisions"] == 0
    assert s["checksum_errors"] > 0 and s["timeouts"] > 0
    assert s["max_odometry_step_m"] <= 0.45 * 0.040  # top speed x 40 ms
    faults = [json.loads(line) for line in (tmp_path / "run" / "faults.jsonl").open()]
    assert len(faults) > 20 and {e["fault"] for e in faults} == {"flip", "drop"}


@pytest.mark.untimed
@pytest.mark.realtime
def test_killing_the_rig_mid_run_is_reported(tmp_path):
    with RigProcess() as rig:
        master = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "master", "--com1", rig.info["com1"], "--com2",
             rig.info["com2"], "--goal", "3,1", "--telemetry", str(tmp_path / "t.csv")],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            wait_for_rows(tmp_path / "t.csv", 25, 60.0, master, "half a second of driving")
            os.kill(rig.proc.pid, signal.SIGKILL)
            rig.proc.wait(5)
            _, err = master.communicate(timeout=15)
        finally:
            if master.poll() is None:
                master.kill()
    assert master.returncode not in (0, None)
    lines = [ln for ln in err.splitlines() if "error" in ln]
    assert len(lines) == 1 and ("COM1 link lost" in lines[0] or "COM2 link lost" in lines[0])
    assert "Traceback" not in err


async def wait_for_event(cond, bound_s: float, what: str, proc=None) -> None:  # noqa: ANN001
    """Poll ``cond`` every 20 ms until it holds; fail after ``bound_s`` with what the
    process said, or as soon as it ends."""
    end = asyncio.get_running_loop().time() + bound_s
    while not cond():
        if proc is not None and proc.returncode is not None:
            err = (await proc.stderr.read()).decode(errors="replace") if proc.stderr else ""
            raise AssertionError(f"the process ended ({proc.returncode}) before {what}: {err}")
        if asyncio.get_running_loop().time() > end:
            raise AssertionError(f"no {what} within {bound_s:g} s")
        await asyncio.sleep(0.02)


@pytest.mark.realtime
async def test_ctrl_c_puts_a_stop_frame_on_the_wire():
    rig = Rig(RigConfig(load_scenario("default")))
    await rig.start()
    try:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "tools.cli", "master", "--com1", rig.paths["com1"], "--com2",
            rig.paths["com2"], "--goal", "3,1", cwd=ROOT, stderr=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE)
        # the event, not a fixed time: the first driving command on the wire (a slow, cold
        # host takes seconds to start a Python program)
        await wait_for_event(lambda: (rig.board1.last_command is not None
                                      and rig.board1.last_command.pwm1 > 0), 30.0,
                             "a driving command from the master", proc)
        t_sig = Clock.now()
        proc.send_signal(signal.SIGINT)
        await asyncio.wait_for(proc.wait(), 10)
        last = rig.board1.last_command
        assert last.pwm1 == 0 and last.pwm2 == 0 and not last.brake
        assert rig.board1.last_command_t > t_sig  # the stop frame came after the signal
        assert proc.returncode == 130
    finally:
        await rig.stop()


@pytest.mark.untimed
@pytest.mark.realtime
def test_swapped_ports_are_recognised():
    with RigProcess() as rig:
        p = _hil("master", "--com1", rig.info["com2"], "--com2", rig.info["com1"], "--goal",
                 "1,1", timeout=30)
    assert p.returncode == 1
    assert "swapped" in p.stderr and len(p.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("args,words", [
    (["--com1", "/dev/null", "--com2", "/dev/null", "--goal", "1,x"], "two numbers"),
    (["--com1", "/dev/null", "--com2", "/dev/null", "--goal", "1,1", "--telemetry",
      "/proc/nope/t.csv"], "--telemetry"),
])
def test_master_bad_input_exit_2_before_anything_moves(args, words):
    p = _hil("master", *args, timeout=30)
    assert p.returncode == 2, p.stderr
    assert words in p.stderr and len(p.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("version,refused", [((1, 1), False), ((1, 0), False), ((2, 0), True)])
def test_board2_contract_version_checked_at_start(version, refused):
    """Same major version: the master goes on and says so (for another minor); another major
    version: refused at start with the reason, before anything moves."""
    from master.program import Master, MasterError
    from protocols.link import run
    from tools.harness.closedloop import master_config_for
    from tools.harness.sim_sensors import SimVision

    async def main():
        sc = load_scenario("default")
        rig = Rig(RigConfig(sc, transport="memory", vision=False))
        await rig.start()
        rig.board2.version = version
        said: list[str] = []
        m = Master(master_config_for(sc, log=said.append), rig.user_ends["com1"],
                   rig.user_ends["com2"], SimVision(rig))
        try:
            await m.startup()
            return said, None, rig.board1.stats.good
        except MasterError as e:
            return said, str(e), rig.board1.stats.good
        finally:
            await rig.stop()

    said, err, commands = run(main, virtual=True)
    if refused:
        assert err is not None and "2.0" in err and "major" in err
        assert commands <= 3  # only the probe's stop frames reached board I
    else:
        assert err is None
        assert any("1.1" in s and "same major" in s for s in said) == (version == (1, 1))
