"""Contact (docs/simulator.md, "Contact"): the body never enters an obstacle, in either
engine and in the compiled and the plain step loop; the wheels slip on while the body
stands; the master learns of it from its floor sensor alone, and neither believes a
position it cannot have nor pushes on for ever."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from protocols.errors import ConfigError
from sim import Simulator, load_scenario
from sim.geometry import World
from sim.scenario import parse_scenario
from sim.simulator import WheelInput
from tools.harness.builder import ScenarioBuilder
from tools.harness.closedloop import run_virtual

from .budget import examples

#: how far the body may go into a surface: rounding, nothing more
TOL_M = 1e-9


def _deepest(sc, truth) -> float:
    tr = np.asarray(truth)
    clear, _ = World.build(sc.data["obstacles"]).clearance(tr[:, 1], tr[:, 2])
    return float(sc.data["robot"]["body_diameter_m"] / 2 - clear.min())


obstacle = st.one_of(  # ahead of the robot, which starts at the origin facing +x
    st.builds(lambda x, y, r: {"type": "circle", "x_m": x, "y_m": y, "radius_m": r},
              st.floats(0.5, 1.2), st.floats(-0.4, 0.4), st.floats(0.05, 0.3)),
    st.builds(lambda x, y, w, h: {"type": "polygon", "points_m": [
        [x, y], [x + w, y], [x + w, y + h], [x, y + h]]},
        st.floats(0.3, 1.0), st.floats(-0.8, 0.3), st.floats(0.05, 0.6), st.floats(0.1, 0.8)),
    st.builds(lambda x, y, a: {"type": "wall", "from_m": [x, y],
                               "to_m": [x + 1.5 * math.cos(a), y + 1.5 * math.sin(a)]},
              st.floats(0.3, 1.2), st.floats(-1.0, 0.0), st.floats(0.3, math.pi - 0.3)))


@settings(max_examples=examples(60), deadline=None)
@given(obs=st.lists(obstacle, min_size=1, max_size=3),
       cmds=st.lists(st.tuples(st.floats(-0.2, 0.45), st.floats(-0.2, 0.45),
                               st.integers(1, 80)), min_size=3, max_size=10),
       friction=st.sampled_from([0.0, 0.3, 2.0]))
def test_the_body_never_enters_an_obstacle_in_either_engine(obs, cmds, friction):
    """Random layouts (circles, boxes, walls) and random wheel commands, driven long
    enough to reach them: no pose of either engine lies more than rounding inside, and
    the two engines give the same bits (contact included)."""
    raw = load_scenario("default").data
    raw = {**raw, "obstacles": obs, "robot": {**raw["robot"], "contact_friction": friction}}
    try:
        sc = parse_scenario(raw, "property")
    except ConfigError:  # the robot would start inside: nothing to drive
        return
    runs = []
    for engine in ("scalar", "numpy"):
        sim = Simulator(sc, seed=3, engine=engine, log_every_steps=1)
        t = 0.0
        for vl, vr, n20 in cmds:
            sim.set_wheels(t, WheelInput(vl, "drive"), WheelInput(vr, "drive"))
            t += n20 * 0.02
            sim.advance_to(t)
        assert _deepest(sc, sim.truth) <= TOL_M, engine
        for c in sim.collisions:
            assert c.push_m <= TOL_M
        runs.append(sim)
    a, b = runs
    event(f"contacts: {min(len(a.collisions), 2)}{'+' if len(a.collisions) > 1 else ''}")
    assert a.truth == b.truth and a.encoder_counts() == b.encoder_counts()
    assert a.position_counts() == b.position_counts()
    assert [c.as_dict() for c in a.collisions] == [c.as_dict() for c in b.collisions]


def test_the_plain_step_loop_is_the_compiled_one_through_a_contact(monkeypatch):
    from sim import kernel
    if not kernel.COMPILED:
        pytest.skip("numba is not in use (HIL_NO_JIT)")
    sc = ScenarioBuilder("default").no_obstacles().goal(2.5, 0.0).box(
        0.6, -0.3, 0.8, 0.3).build()

    def drive() -> Simulator:
        sim = Simulator(sc, seed=2, engine="scalar")
        sim.set_wheels(0.0, WheelInput(0.3, "drive"), WheelInput(0.32, "drive"))
        sim.advance_to(3.0)
        return sim
    a = drive()
    for name in ("steps", "resolve", "nearest", "stick"):
        monkeypatch.setattr(kernel, name, getattr(kernel, name).py_func)
    b = drive()
    assert a.collisions and a.truth == b.truth
    assert [c.as_dict() for c in a.collisions] == [c.as_dict() for c in b.collisions]


def test_against_a_wall_the_wheels_slip_the_floor_sensor_stands_and_friction_holds():
    """Driven straight at a wall: the body stops touching it, the encoders count on (the
    wheels spin), the position sensor does not; driven at it slantwise, the body slides
    along it, less far the more friction."""
    sc = ScenarioBuilder("default").no_obstacles().box(0.6, -2.0, 0.7, 2.0, "wall").build()
    sim = Simulator(sc, seed=1, engine="scalar")
    sim.set_wheels(0.0, WheelInput(0.3, "drive"), WheelInput(0.3, "drive"))
    sim.advance_to(2.0)
    enc0, pos0, x0 = sim.encoder_counts(), sim.position_counts(), sim.x
    sim.advance_to(3.0)
    r = sc.data["robot"]["body_diameter_m"] / 2
    assert sim.x == pytest.approx(0.6 - r, abs=1e-9) and x0 == pytest.approx(sim.x, abs=1e-9)
    assert min(b - a for a, b in zip(enc0, sim.encoder_counts(), strict=True)) > 100
    assert sim.position_counts() == pos0
    c = sim.collisions[0]
    assert c.obstacle == "wall" and c.end_s is None and c.push_m <= TOL_M
    assert c.slip_left_m > 0.25 and c.slip_right_m > 0.25  # a second at 0.3 m/s, and more

    def slide(friction: float) -> float:
        s = parse_scenario({**sc.data, "robot": {**sc.data["robot"],
                                                 "contact_friction": friction}}, "x")
        s = s.replace(**{"robot.start.theta_deg": 30.0})
        m = Simulator(s, seed=1, engine="scalar")
        m.set_wheels(0.0, WheelInput(0.3, "drive"), WheelInput(0.3, "drive"))
        m.advance_to(4.0)
        assert _deepest(s, m.truth) <= TOL_M
        return m.y
    free, some, stuck = slide(0.0), slide(0.3), slide(5.0)
    assert free > some > stuck
    assert stuck == pytest.approx(slide(50.0), abs=1e-9)  # past mu = cot 30 deg: it sticks


def test_a_goal_the_body_cannot_reach_is_refused_in_one_line(tmp_path):
    with pytest.raises(ConfigError, match=r"the goal \(2, 0\) is inside obstacle 'drum'"):
        ScenarioBuilder("default").no_obstacles().goal(2.0, 0.0).obstacle(
            2.0, 0.0, 0.3, "drum").build()
    with pytest.raises(ConfigError, match=r"0\.100 m from obstacle 'drum'.*radius"):
        ScenarioBuilder("default").no_obstacles().goal(2.0, 0.4).obstacle(
            2.0, 0.0, 0.3, "drum").build()
    from .processes import hil
    f = tmp_path / "drum.toml"
    f.write_text('include = "default"\n[scenario]\nname = "drum"\n[goal]\nx_m = 2.0\n'
                 'y_m = 0.0\n[[obstacles]]\ntype = "circle"\nname = "drum"\nx_m = 2.0\n'
                 'y_m = 0.0\nradius_m = 0.3\n')
    p = hil("run", "--scenario", str(f), "--out", str(tmp_path / "r"))
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "goal" in lines[0] and "drum" in lines[0], p.stderr
    assert "Traceback" not in p.stderr


def test_the_batch_refuses_a_world_it_does_not_model():
    from sim.batch import BatchSim
    with pytest.raises(ConfigError, match="no obstacles"):
        BatchSim(load_scenario("default").replace(**{"errors.slip_per_accel_s2_m": 0.0,
                                                     "errors.slip_per_turn_s_rad": 0.0}),
                 [1])


def _blind_at_a_wall(seed: int = 1):
    sc = (ScenarioBuilder("default").no_obstacles().goal(2.5, 0.0)
          .box(1.2, -6.0, 1.3, 6.0, "wall").set(**{"sensors.stereo.enabled": False})
          .build().replace(**{"scenario.duration_s": 25.0}))
    tele: list = []
    return sc, run_virtual(sc, seed=seed, telemetry=tele), tele


def test_a_master_blind_to_a_wall_learns_of_it_from_the_floor_and_backs_off():
    """No camera, a wall across the way: the body never goes in, the master detects each
    stall (wheels turning, the floor sensor still), never believes itself more than
    15 cm beyond where the body can be, and neither crashes nor pushes on: it reaches
    the time limit having backed off every time."""
    sc, run, tele = _blind_at_a_wall()
    assert run.result.reason == "time limit" and not run.result.goal_reached
    assert _deepest(sc, run.truth) <= TOL_M
    assert run.result.stalls >= 2 and len(run.collisions) >= run.result.stalls
    head = tele[0]
    ix = head.index("ekf_x_m")
    beyond = max(r[ix] for r in tele[1:]) - (1.2 - 0.17)
    assert beyond < 0.15, f"the EKF believed itself {beyond:.3f} m into the wall"
    ex, ey, _ = run.result.ekf
    tx, ty, _ = run.final_truth
    assert math.hypot(ex - tx, ey - ty) < 0.10
    for c in run.collisions[:-1]:
        assert c.end_s is not None and c.end_s - c.t_s < 1.5  # it backed off each time


def test_without_the_stall_rule_the_ekf_would_drive_through_the_wall(monkeypatch):
    """The negative control: the stall rule switched off, the same run's EKF follows the
    slipping wheels past the wall."""
    from master import stall
    monkeypatch.setattr(stall.StallGuard, "update", lambda self, t, w, p: False)
    _sc, run, tele = _blind_at_a_wall()
    ix = tele[0].index("ekf_x_m")
    assert max(r[ix] for r in tele[1:]) > 1.3 and run.result.stalls == 0


@pytest.mark.realtime
@pytest.mark.untimed
def test_hil_run_reports_each_contact(tmp_path):
    """Over ptys: the summary, --json and the run folder name each contact, its start and
    end, the obstacle, its push and the wheels' slip; the stalls too."""
    from .processes import hil
    f = tmp_path / "wall.toml"
    f.write_text('include = "default"\n[scenario]\nname = "wall"\nduration_s = 9.0\n'
                 '[goal]\nx_m = 2.5\ny_m = 0.0\n[sensors.stereo]\nenabled = false\n'
                 '[[obstacles]]\ntype = "wall"\nname = "wall"\nfrom_m = [1.2, -6.0]\n'
                 'to_m = [1.2, 6.0]\n')
    p = hil("run", "--scenario", str(f), "--out", str(tmp_path / "r"), "--json",
            timeout=120)
    assert p.returncode == 3, p.stderr  # the time limit
    s = json.loads(p.stdout)
    assert s["collisions"] >= 1 and len(s["contacts"]) == s["collisions"]
    c = s["contacts"][0]
    assert c["obstacle"] == "wall" and c["start_s"] is not None
    assert c["push_m"] <= TOL_M and c["slip_left_m"] > 0.02
    assert s["stalls"] >= 1
    saved = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert saved["contacts"] == s["contacts"]


def test_a_drum_before_the_goal_holds_the_robot_and_the_run_ends_at_its_time_limit():
    """The drum the camera cannot see (no stereo), just before the goal: no truth sample
    more than 1 mm inside it, the master's stall rule backs it off each time, the run
    ends at its time limit, and each contact is there with its obstacle's name."""
    sc = (ScenarioBuilder("default").no_obstacles().goal(2.5, 0.0)
          .obstacle(2.0, 0.0, 0.3, "drum").set(**{"sensors.stereo.enabled": False})
          .build().replace(**{"scenario.duration_s": 20.0}))
    run = run_virtual(sc, seed=2)
    assert _deepest(sc, run.truth) <= 1e-3
    assert run.result.reason == "time limit" or run.result.goal_reached
    assert run.collisions and {c.obstacle for c in run.collisions} == {"drum"}
    assert run.result.stalls >= 1
