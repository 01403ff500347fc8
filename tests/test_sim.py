"""World simulator: kinematics, error models, sensors, collisions, determinism, validation."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from protocols.errors import ConfigError
from protocols.icd import SONAR_BEARINGS_DEG
from sim import Simulator, load_scenario, scenario_names
from sim.batch import BatchSim
from sim.geometry import World
from sim.scenario import parse_scenario
from sim.simulator import IR_BEARINGS_DEG, WheelInput


def bare(**extra) -> dict:
    """A scenario with every error and noise off."""
    raw = {
        "scenario": {"name": "t", "seed": 3},
        "robot": {"start": {"x_m": 0.0, "y_m": 0.0, "theta_deg": 0.0}},
        "errors": {"slip_sigma": 0.0},
        "sensors": {"compass": {"noise_deg": 0.0}, "position": {"noise_m_per_sqrt_m": 0.0},
                    "gyro": {"noise_deg_s": 0.0}, "stereo": {"depth_noise_per_m2": 0.0},
                    "sonar": {"noise_m": 0.0, "noise_rel": 0.0},
                    "ir": {"noise_m": 0.0, "noise_rel": 0.0}},
    }
    for k, v in extra.items():
        d = raw
        *head, last = k.split("__")
        for h in head:
            d = d.setdefault(h, {})
        d[last] = v
    return raw


ENGINE = {"name": "numpy"}


@pytest.fixture(autouse=True, params=["numpy", "scalar"])
def engine(request: pytest.FixtureRequest) -> str:
    """Every test here runs on both simulator engines (``sim_of`` and the tests that take
    ``engine`` build their simulators on it)."""
    ENGINE["name"] = request.param
    return request.param


def sim_of(raw: dict, seed: int | None = None) -> Simulator:
    return Simulator(parse_scenario(raw, "test"), seed=seed, engine=ENGINE["name"])


def drive(sim: Simulator, left: float, right: float, seconds: float, t0: float = 0.0) -> None:
    sim.set_wheels(t0, WheelInput(left, "drive"), WheelInput(right, "drive"))
    sim.advance_to(t0 + seconds)


# -- kinematics ---------------------------------------------------------------------
def test_straight_line_with_equal_wheels():
    s = sim_of(bare())
    drive(s, 0.3, 0.3, 5.0)
    x, y, th = s.pose()
    tau = s.cfg["motor_tau_s"]
    assert y == pytest.approx(0.0, abs=1e-12) and th == pytest.approx(0.0, abs=1e-12)
    # exact first-order lag: distance = v (t - tau (1 - e^(-t/tau)))
    assert x == pytest.approx(0.3 * (5.0 - tau * (1 - math.exp(-5.0 / tau))), rel=1e-9)


def test_circle_radius_for_unequal_speeds():
    s = sim_of(bare())
    vl, vr = 0.2, 0.3
    b = s.track_true
    drive(s, vl, vr, 0.5)  # let the lag settle
    pts = []
    for k in range(1, 40):
        s.advance_to(0.5 + 0.25 * k)
        pts.append(s.pose()[:2])
    pts = np.array(pts)
    R_theory = b / 2 * (vr + vl) / (vr - vl)
    # centre: least-squares circle fit
    A = np.c_[2 * pts, np.ones(len(pts))]
    c = np.linalg.lstsq(A, (pts ** 2).sum(axis=1), rcond=None)[0]
    R_fit = math.sqrt(c[2] + c[0] ** 2 + c[1] ** 2)
    assert R_fit == pytest.approx(R_theory, rel=1e-6)


def test_turning_on_the_spot():
    s = sim_of(bare())
    drive(s, -0.1, 0.1, 3.0)
    x, y, _ = s.pose()
    assert math.hypot(x, y) < 1e-12
    tau = s.cfg["motor_tau_s"]
    expected = 2 * 0.1 * (3.0 - tau * (1 - math.exp(-3.0 / tau))) / s.track_true
    assert s.th == pytest.approx(expected, rel=1e-9)


def test_mirrored_pwm_mapping_and_deadband():
    s = sim_of(bare())
    s.set_pwm(0.0, True, True, False, 255, 255)
    s.advance_to(1.0)
    assert s.wheel_speeds()[0] == pytest.approx(s.v_max, rel=1e-6)  # full duty = top speed
    s.set_pwm(1.0, True, True, False, 5, 5)  # under the 4 % deadband: coasts
    s.advance_to(2.0)
    assert abs(s.wheel_speeds()[0]) < 1e-3
    s.set_pwm(2.0, False, True, True, 255, 255)  # brake overrides PWM
    s.advance_to(2.1)
    assert s.wheel_speeds() == pytest.approx((0.0, 0.0), abs=1e-6)


def test_two_inputs_in_one_step_the_later_wins():
    a, b = sim_of(bare()), sim_of(bare())
    a.set_wheels(0.0101, WheelInput(0.1, "drive"), WheelInput(0.1, "drive"))
    a.set_wheels(0.0102, WheelInput(0.3, "drive"), WheelInput(0.3, "drive"))
    b.set_wheels(0.0102, WheelInput(0.3, "drive"), WheelInput(0.3, "drive"))
    a.advance_to(2.0)
    b.advance_to(2.0)
    assert a.pose() == b.pose() and a._pending == []


# -- error models: each changes what it should and nothing else ----------------------
def _run(raw, seconds=4.0, vl=0.3, vr=0.3):
    s = sim_of(raw)
    drive(s, vl, vr, seconds)
    return s


def test_wheel_diameter_error_bends_path_but_not_encoders():
    ref, err = _run(bare()), _run(bare(errors__wheel_diameter_left=0.02))
    assert err.encoder_counts() == ref.encoder_counts()
    assert err.th < -0.01  # larger left wheel turns the robot right
    assert err.x != ref.x


def test_track_error_changes_turn_rate_only():
    ref, err = _run(bare()), _run(bare(errors__track_width=0.1))
    assert err.pose() == pytest.approx(ref.pose(), abs=1e-12)  # straight line unchanged
    ref, err = _run(bare(), vl=-0.1, vr=0.1), _run(bare(errors__track_width=0.1), vl=-0.1, vr=0.1)
    assert err.th == pytest.approx(ref.th / 1.1, rel=1e-9)
    assert err.encoder_counts() == ref.encoder_counts()


def test_encoder_quantisation():
    q = _run(bare(), seconds=0.37)
    c = _run(bare(errors__encoder_quantisation=False), seconds=0.37)
    assert all(isinstance(v, int) for v in q.encoder_counts())
    assert q.encoder_counts()[0] == math.floor(c.encoder_counts()[0])
    assert q.encoder_counts()[0] != c.encoder_counts()[0]
    assert q.pose() == c.pose()
    # 200 counts per wheel revolution
    rev = math.pi * q.cfg["wheel_diameter_m"]
    assert q.encoder_counts()[0] == math.floor(q.phi[0] / (rev / 200) + 1e-9)
    assert q.encoder_counts(2048)[0] == math.floor(q.phi[0] / (rev / 2048) + 1e-9)


def test_random_slip_shortens_travel_not_encoder_counts():
    ref, slip = _run(bare()), _run(bare(errors__slip_sigma=0.05))
    assert slip.encoder_counts() == ref.encoder_counts()
    assert slip.x < ref.x * 0.99
    a, b = _run(bare(errors__slip_sigma=0.05)), _run(bare(errors__slip_sigma=0.05))
    assert a.pose() == b.pose()


def test_slip_patch_only_inside_the_patch():
    patch = [{"kind": "slip", "x_m": 1.0, "y_m": 0.0, "radius_m": 0.3, "slip": 0.5}]
    ref = _run(bare(), seconds=6.0)
    s = sim_of({**bare(), "floor": patch})
    drive(s, 0.3, 0.3, 2.0)
    early = s.x
    ref_early = _run(bare(), seconds=2.0).x
    assert early == ref_early  # before the patch: identical
    s.advance_to(6.0)
    assert s.x < ref.x - 0.1


def test_delta_disturbance_bounded_and_encoders_untouched():
    raw = bare(errors__delta_max_m_s=0.01, errors__delta_period_s=2.0)
    ref, d = _run(bare(), seconds=6.0), _run(raw, seconds=6.0)
    assert d.encoder_counts() == ref.encoder_counts()
    assert abs(d.x - ref.x) <= 0.01 * 6.0 + 1e-9
    assert d.x != ref.x
    assert d.th == pytest.approx(ref.th, abs=1e-12)  # equal on both wheels: no turn


# -- sensors ----------------------------------------------------------------------------
def _with_obstacles(obstacles, **extra):
    return sim_of({**bare(**extra), "obstacles": obstacles})


def _expected_sonars(bearing_deg, dist, r):
    ang_r = math.degrees(math.asin(r / dist))
    out = set()
    for k, b in enumerate(SONAR_BEARINGS_DEG, start=1):
        if abs(bearing_deg - b) < 12.5 + ang_r - 0.3:
            out.add(k)
    return out


@pytest.mark.parametrize("bearing", [0.0, 30.0, -45.0, 70.0, 11.25, -78.0])
def test_sonar_sees_obstacle_exactly_in_covering_cones(bearing):
    d, r = 2.0, 0.05
    ob = [{"type": "circle", "x_m": d * math.cos(math.radians(bearing)),
           "y_m": d * math.sin(math.radians(bearing)), "radius_m": r}]
    s = _with_obstacles(ob)
    s.advance_to(0.1)
    seen = {k + 1 for k, v in enumerate(s.read.sonar) if v > 0}
    assert seen == _expected_sonars(bearing, d, r)
    for k in seen:
        assert 1.7 < s.read.sonar[k - 1] < 2.0


def test_sonar_range_limits():
    near = _with_obstacles([{"type": "circle", "x_m": 0.25, "y_m": 0.0, "radius_m": 0.02}])
    far = _with_obstacles([{"type": "circle", "x_m": 12.0, "y_m": 0.0, "radius_m": 0.2}])
    for s in (near, far):
        s.advance_to(0.1)
        assert not np.any(s.read.sonar > 0)  # 0 means no echo


@pytest.mark.parametrize("dist,seen", [(0.4, False), (1.0, True), (5.5, True), (7.0, False)])
def test_stereo_range_limits(dist, seen):
    s = _with_obstacles([{"type": "circle", "x_m": dist + 0.1, "y_m": 0.0, "radius_m": 0.1}])
    s.advance_to(0.1)
    pts = s.read.stereo
    assert (len(pts) > 0) == seen
    if seen:
        assert pts[:, 0].min() == pytest.approx(dist, abs=1e-6)  # robot frame, x forward


def test_stereo_depth_noise_grows_with_range_squared():
    def spread(dist):
        s = _with_obstacles([{"type": "wall", "from_m": [dist, -3.0], "to_m": [dist, 3.0]}],
                            sensors__stereo__depth_noise_per_m2=0.01)
        vals = []
        for k in range(1, 60):
            s.advance_to(k / 15)
            pts = s.read.stereo
            vals.append(pts[len(pts) // 2, 0] - dist)
        return np.std(vals)
    assert spread(4.0) / spread(1.0) == pytest.approx(16.0, rel=0.5)


def test_ir_layout_six_front_three_behind():
    front = [b for b in IR_BEARINGS_DEG if abs(b) < 90]
    assert len(IR_BEARINGS_DEG) == 9 and len(front) == 6
    s = _with_obstacles([{"type": "wall", "from_m": [-0.6, -2], "to_m": [-0.6, 2]}])
    s.advance_to(0.1)
    hits = {b for b, v in zip(IR_BEARINGS_DEG, s.read.ir, strict=True) if v < 0.8}
    assert hits == {150.0, 180.0, -150.0}


def test_compass_convention_resolution_and_invalid_window():
    raw = {**bare(), "faults": [{"sensor": "hdg_invalid", "start_s": 1.0, "duration_s": 1.0}]}
    s = sim_of(raw)
    s.advance_to(0.5)
    assert s.read.compass_deg == pytest.approx(90.0)  # facing east
    drive(s, -0.05, 0.05, 0.45, t0=0.5)
    before = s.read.compass_deg
    s.advance_to(1.5)
    assert s.read.compass_invalid and s.read.compass_deg == before  # holds last good value
    s.advance_to(2.2)
    assert not s.read.compass_invalid and s.read.compass_deg != before
    assert round(s.read.compass_deg * 10) == pytest.approx(s.read.compass_deg * 10, abs=1e-6)


def test_position_sensor_world_aligned_and_lost_patch():
    raw = {**bare(robot__start={"x_m": 0.0, "y_m": 0.0, "theta_deg": 90.0}),
           "floor": [{"kind": "pos_lost", "x_m": 0.0, "y_m": 0.5, "radius_m": 0.1}]}
    s = sim_of(raw)
    drive(s, 0.3, 0.3, 1.6)
    assert s.pos_lost  # over the patch now (y ~ 0.47 m)
    drive(s, 0.3, 0.3, 1.4, t0=1.6)
    px, py = s.position_counts()
    # world-aligned: heading north moves only the y counter; frozen over the 0.2 m patch
    assert abs(px) < 1e-9
    assert py == pytest.approx(s.y - 0.2, abs=0.012)
    assert not s.pos_lost


def test_position_sensor_counts_body_axes_and_board_ii_turns_them_with_its_compass():
    """Choomuang 3.2 as built: the sensor counts the body's forward and sideways motion;
    board II turns the counts into world X and Y with its own compass heading, so a
    compass bias of 2 degrees tilts the reported path by 2 degrees."""
    raw = bare(sensors__compass__bias_deg=2.0)
    s = sim_of(raw)
    drive(s, 0.3, 0.3, 3.0)  # east, 0.9 m
    f, lat = s.position_axes()
    assert f == pytest.approx(s.x, abs=1e-9) and lat == 0.0
    px, py = s.position_counts()
    assert px == pytest.approx(s.x * math.cos(math.radians(2)), abs=0.0003)
    # the compass reads 2 degrees clockwise (east of north): the board turns the path south
    assert py == pytest.approx(-s.x * math.sin(math.radians(2)), abs=0.0003)


def test_without_a_compass_heading_board_ii_freezes_x_and_y_and_reports_pos_lost():
    """HDG_INVALID leaves the converter nothing to turn the counts with: X and Y freeze
    (the ICD's POS_LOST meaning) until the compass is good again."""
    raw = {**bare(), "faults": [{"sensor": "hdg_invalid", "start_s": 1.0, "duration_s": 1.0}]}
    s = sim_of(raw)
    drive(s, 0.2, 0.2, 1.2)
    assert s.read.compass_invalid and s.pos_lost
    frozen = s.position_counts()
    drive(s, 0.2, 0.2, 0.5, t0=1.2)
    assert s.position_counts() == frozen and s.pos_lost
    drive(s, 0.2, 0.2, 0.5, t0=1.7)
    assert not s.pos_lost
    # the 1 s without a heading is missing from X; everything else counted
    assert s.position_counts()[0] == pytest.approx(s.x - 0.2, abs=0.012)


def test_position_sensor_scale_error_tracking_limit_and_offset():
    s = sim_of(bare(sensors__position__scale_error_fwd=0.04))
    drive(s, 0.2, 0.2, 2.0)
    assert s.position_axes()[0] == pytest.approx(1.04 * s.x, rel=1e-9)
    # above its tracking speed the sensor misses counts: it sees 0.356 of every 0.45 m/s
    s = sim_of(bare(sensors__position__max_speed_m_s=0.356))
    drive(s, 0.45, 0.45, 2.0)
    moved = s.x
    s.advance_to(2.0)
    assert s.position_axes()[0] < 0.85 * moved
    assert s.position_axes()[0] > 0.356 / 0.45 * moved * 0.98
    # turning on the spot, a sensor 5 cm behind the axle is carried sideways
    s = sim_of(bare(sensors__position__offset_m=-0.05))
    drive(s, -0.1, 0.1, 1.0)
    f, lat = s.position_axes()
    assert abs(f) < 1e-9 and lat == pytest.approx(-0.05 * s.th, rel=1e-6)


def test_slip_grows_with_acceleration_and_turn_rate():
    """The encoders count the wheels' rotation; the ground sees less of it while the
    wheels accelerate (from rest, with a 20 ms motor lag) and while they turn."""
    still = sim_of(bare())
    drive(still, 0.4, 0.4, 1.0)
    acc = sim_of(bare(errors__slip_per_accel_s2_m=0.005))
    drive(acc, 0.4, 0.4, 1.0)
    assert acc.encoder_counts() == still.encoder_counts()
    lost = still.x - acc.x
    # slip k * a on the way up to v: the ground loses k * integral(a v dt) = k v**2 / 2
    assert lost == pytest.approx(0.005 * 0.4 ** 2 / 2, rel=0.02)
    turn = sim_of(bare(errors__slip_per_turn_s_rad=0.02))
    drive(turn, 0.2, 0.3, 1.0)
    ref = sim_of(bare())
    drive(ref, 0.2, 0.3, 1.0)
    assert turn.path_length_m < ref.path_length_m * (1 - 0.02 * 0.1 / ref.track_true * 0.9)


def test_compass_residuals_once_and_twice_round():
    for key, harmonic in (("hard_iron_deg", 1), ("soft_iron_deg", 2)):
        errs = []
        for th in (0.0, 45.0, 90.0, 135.0):
            s = sim_of(bare(**{f"sensors__compass__{key}": 1.0,
                               "sensors__compass__resolution_deg": 0.001},
                            robot__start={"x_m": 0.0, "y_m": 0.0, "theta_deg": th}))
            errs.append(((s.read.compass_deg - (90 - th)) + 180) % 360 - 180)
        want = [math.sin(harmonic * math.radians(th)) for th in (0.0, 45.0, 90.0, 135.0)]
        assert errs == pytest.approx(want, abs=2e-3), key


def test_gyro_measures_yaw_rate():
    s = sim_of(bare())
    drive(s, -0.1, 0.1, 1.0)
    assert s.read.gyro_rad_s == pytest.approx(0.2 / s.track_true, rel=1e-3)


def test_collision_events_with_time_and_place():
    s = _with_obstacles([{"type": "wall", "name": "w", "from_m": [1.0, -1], "to_m": [1.0, 1]}])
    drive(s, 0.3, 0.3, 5.0)
    assert len(s.collisions) == 1
    ev = s.collisions[0]
    assert ev.obstacle == "w" and ev.x_m == pytest.approx(1.0 - s.radius, abs=0.001)
    assert 2.5 < ev.t_s < 3.0


def test_every_contact_is_found_however_close_the_path_grazes(engine):
    """Contact checks are skipped while the clearance budget says none is possible; against
    a brute-force check of every step, no onset is missed or invented, however the robot
    weaves along the obstacles' edges.  A body touches within ``kernel.TOUCH_M``; it
    never goes in (tests/test_contact.py)."""
    obstacles = [  # set against the weave's crests and troughs, a few mm deep
        {"type": "wall", "name": "w", "from_m": [0.0, 0.236], "to_m": [3.0, 0.236]},
        {"type": "circle", "name": "c", "x_m": 1.23, "y_m": -0.358, "radius_m": 0.2},
        {"type": "polygon", "name": "p", "points_m": [[1.74, -0.45], [1.94, -0.45],
                                                      [1.94, -0.153], [1.74, -0.153]]}]
    s = Simulator(parse_scenario({**bare(), "obstacles": obstacles}, "test"), engine=engine,
                  log_every_steps=1)
    for k in range(600):  # weave: y swings between about 0.01 and 0.08 m
        turn = 0.08 * math.cos(k / 20.0)
        s.set_wheels(k * 0.02, WheelInput(0.25 - turn, "drive"), WheelInput(0.25 + turn, "drive"))
        s.advance_to((k + 1) * 0.02 - 0.0137 * (k % 2))
    tr = np.array(s.truth)
    clear, who = s.world.clearance(tr[:, 1], tr[:, 2])
    from sim import kernel
    assert clear.min() >= s.radius - 1e-9
    contact = clear < s.radius + kernel.TOUCH_M
    onsets = np.nonzero(contact[1:] & ~contact[:-1])[0] + 1
    expected = [(round(tr[i, 0], 9), s.world.names[who[i]]) for i in onsets]
    assert {n for _, n in expected} == {"w", "c", "p"} and len(expected) >= 6
    assert [(round(c.t_s, 9), c.obstacle) for c in s.collisions] == expected


# -- determinism ------------------------------------------------------------------------
def _scripted(sim: Simulator, chunk_s: float) -> list:
    t = 0.0
    for k in range(40):
        sim.set_wheels(k * 0.137, WheelInput(0.3 - 0.01 * (k % 5), "drive"),
                       WheelInput(0.3, "drive"))
        while t < (k + 1) * 0.137:
            t = min(t + chunk_s, (k + 1) * 0.137)
            sim.advance_to(t)
    return sim.truth + [sim.encoder_counts(), sim.position_counts(), sim.read.compass_deg,
                        sim.read.sonar.tolist(), sim.read.gyro_rad_s]


def test_bit_identical_whatever_the_query_pattern(engine):
    sc = load_scenario("default")
    a = _scripted(Simulator(sc, engine=engine), 0.003)
    b = _scripted(Simulator(sc, engine=engine), 0.05)
    c = _scripted(Simulator(sc, engine=engine), 0.0171)
    assert a == b == c
    assert _scripted(Simulator(sc, seed=99, engine=engine), 0.01) != a


def _everything(engine: str, chunk_s: float) -> Simulator:
    """Every error model and sensor on, obstacles hit, floor patches crossed, fault windows,
    and drive, coast and brake (the stiction path) in turn."""
    sc = load_scenario("choomuang-map3").replace(**{
        "errors.delta_max_m_s": 0.01, "errors.slip_sigma": 0.02,
        "errors.slip_per_accel_s2_m": 0.004, "errors.slip_per_turn_s_rad": 0.01,
        "sensors.position.slip": 0.05, "sensors.position.scale_error_fwd": 0.03,
        "sensors.position.scale_error_lat": -0.02, "sensors.position.max_speed_m_s": 0.1,
        "sensors.position.offset_m": -0.05, "sensors.compass.hard_iron_deg": 1.0,
        "sensors.compass.soft_iron_deg": 0.5, "sensors.compass.bias_deg": 0.3})
    wall = {"type": "wall", "name": "w", "from_m": [0.79, 1.7], "to_m": [0.79, 2.1]}
    raw = {**sc.data, "obstacles": [*sc.data["obstacles"], wall], "floor": [
        {"kind": "slip", "x_m": 0.42, "y_m": 1.998, "radius_m": 0.04, "slip": 0.4},
        {"kind": "pos_lost", "x_m": 0.5, "y_m": 1.99, "radius_m": 0.03},
        {"kind": "hdg_invalid", "x_m": 0.56, "y_m": 1.987, "radius_m": 0.02}],
        "faults": [{"sensor": "pos_lost", "start_s": 1.0, "duration_s": 0.3},
                   {"sensor": "gyro_fault", "start_s": 2.0, "duration_s": 0.5}]}
    sim = Simulator(parse_scenario(raw, "test"), seed=4, engine=engine)
    t = 0.0
    for k in range(250):
        mode = ("drive", "drive", "coast", "drive", "brake")[k // 10 % 5]
        v = 0.12 if mode == "drive" else 0.0
        sim.set_wheels(k * 0.02, WheelInput(v + 0.01 * (k % 3) * (v > 0), mode),
                       WheelInput(v, mode))
        while t < (k + 1) * 0.02 - 1e-12:
            t = min(t + chunk_s, (k + 1) * 0.02)
            sim.advance_to(t)
    return sim


def test_the_two_engines_agree():
    a, b = _everything("numpy", 0.007), _everything("scalar", 0.007)
    assert len(a.truth) == len(b.truth) > 400
    assert np.abs(np.array(a.truth) - np.array(b.truth)).max() < 1e-12
    assert (a.x, a.y, a.th) == pytest.approx((b.x, b.y, b.th), abs=1e-12)
    assert a.encoder_counts() == b.encoder_counts()
    assert a.position_counts() == pytest.approx(b.position_counts(), abs=1e-12)
    assert a.read.compass_deg == b.read.compass_deg
    assert a.read.sonar.tolist() == pytest.approx(b.read.sonar.tolist(), abs=1e-9)
    assert a.read.gyro_rad_s == pytest.approx(b.read.gyro_rad_s, abs=1e-9)
    assert [(c.t_s, c.obstacle) for c in a.collisions] == [
        (c.t_s, c.obstacle) for c in b.collisions]
    assert a.collisions  # the run does hit something
    assert a.path_length_m == pytest.approx(b.path_length_m, rel=1e-12)
    assert (a.w == b.w).all() or np.abs(a.w - b.w).max() < 1e-12
    # and the scalar engine too is independent of how the time is chunked
    assert _everything("scalar", 0.02).truth == b.truth


def test_the_compiled_kernel_is_the_interpreted_one_bit_for_bit(engine, monkeypatch):
    """numba's steps and ray_hits give the very bits of the same functions run by
    CPython (numba's float ** int and math.hypot would not: the kernel avoids them), so
    a machine without numba, or with HIL_NO_JIT=1, computes the same runs."""
    from sim import kernel

    if engine != "scalar":
        pytest.skip("the kernel is the scalar engine's")
    if os.environ.get("HIL_NO_JIT"):
        pytest.skip("HIL_NO_JIT is set: nothing is compiled")
    assert kernel.COMPILED, "numba is a dependency: the kernel should be compiled"
    a = _everything("scalar", 0.007)
    for name in ("steps", "ray_hits", "stick"):
        monkeypatch.setattr(kernel, name, getattr(kernel, name).py_func)
    b = _everything("scalar", 0.007)
    assert a.truth == b.truth and a.collisions == b.collisions
    assert (a.x, a.y, a.th, a.path_length_m) == (b.x, b.y, b.th, b.path_length_m)
    assert a.encoder_counts() == b.encoder_counts()
    assert a.position_counts() == b.position_counts()
    assert a.read.compass_deg == b.read.compass_deg and a.read.gyro_rad_s == b.read.gyro_rad_s


def test_the_kernels_are_loaded_before_the_first_segment_and_once(engine):
    """A board waiting for numba's first load (0.5 s) made the master's start-up probe
    fail: the scalar engine loads its kernels when it is made, with the argument types
    of the real calls, so a whole closed-loop run compiles nothing more."""
    from master import kernels as master_kernels
    from sim import kernel
    from tools.harness.closedloop import run_virtual

    if engine != "scalar":
        pytest.skip("the kernels are the scalar engine's")
    if os.environ.get("HIL_NO_JIT"):
        pytest.skip("HIL_NO_JIT is set: nothing is compiled")
    Simulator(load_scenario("default"), engine="scalar")
    loaded = {n: len(getattr(kernel, n).signatures) for n in ("steps", "ray_hits",
                                                                "stereo_points")}
    assert loaded == {"steps": 1, "ray_hits": 1, "stereo_points": 1}
    run_virtual(load_scenario("default").replace(**{"scenario.duration_s": 1.0}), seed=3)
    assert {n: len(getattr(kernel, n).signatures) for n in loaded} == loaded
    motion, joseph = master_kernels.compiled()
    assert len(motion.signatures) == 1
    assert len(joseph.signatures) == 1


def _raycast_numpy(world, ox, oy, angles, max_range):  # noqa: ANN001, ANN202
    """The vectorised raycast the kernel replaced, as the reference."""
    dx, dy = np.cos(angles), np.sin(angles)
    best = np.full(angles.shape, np.inf)
    if len(world.circles):
        cx = world.circles[:, 0][None, :] - ox
        cy = world.circles[:, 1][None, :] - oy
        r = world.circles[:, 2][None, :]
        b = cx * dx[:, None] + cy * dy[:, None]
        c = cx * cx + cy * cy - r * r
        disc = b * b - c
        with np.errstate(invalid="ignore"):
            sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
            t1, t2 = b - sq, b + sq
        t = np.where(t1 >= 0, t1, np.where(c <= 0, 0.0, np.inf))
        t = np.where(np.isnan(t) | (t2 < 0), np.inf, t)
        best = np.minimum(best, t.min(axis=1))
    if len(world.segments):
        x1 = world.segments[:, 0][None, :] - ox
        y1 = world.segments[:, 1][None, :] - oy
        ex = (world.segments[:, 2] - world.segments[:, 0])[None, :]
        ey = (world.segments[:, 3] - world.segments[:, 1])[None, :]
        rx, ry = dx[:, None], dy[:, None]
        den = rx * ey - ry * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (x1 * ey - y1 * ex) / den
            u = (x1 * ry - y1 * rx) / den
        ok = (np.abs(den) > 1e-12) & (t >= 0) & (u >= 0) & (u <= 1)
        best = np.minimum(best, np.where(ok, t, np.inf).min(axis=1))
    return np.where(best <= max_range, best, np.inf)


@pytest.mark.parametrize("name", ["default", "corridor", "choomuang-map3", "ir-obstacles"])
def test_raycast_kernel_gives_the_vectorised_bits(name, engine):
    if engine != "scalar":
        pytest.skip("one engine is enough: the world is the same")
    world = World.build(load_scenario(name).data["obstacles"])
    rng = np.random.default_rng(7)
    hits = 0
    for _ in range(400):
        ox, oy = rng.uniform(-1, 5, 2)
        angles = rng.uniform(-4, 4, 61)
        got = world.raycast(ox, oy, angles, 6.0)
        assert np.array_equal(got, _raycast_numpy(world, ox, oy, angles, 6.0))
        hits += int(np.isfinite(got).sum())
    assert hits > 1000  # the rays do meet the obstacles


@pytest.mark.parametrize("name", ["default", "it2-obstacles", "corridor"])
def test_stereo_kernel_gives_the_vectorised_bits(name, engine):
    """The camera's points: the numpy form (raycast, depth noise, range window, bearings)
    and the compiled one agree to the bit."""
    if engine != "scalar":
        pytest.skip("one engine is enough")
    sim = Simulator(load_scenario(name), seed=4, engine="scalar")
    c = sim.sens["stereo"]
    rel, n = sim._stereo_rel, c["rays"]
    rng_ = np.random.default_rng(3)
    seen = 0
    for idx in range(300):
        x, y, th = rng_.uniform(-0.5, 4.5), rng_.uniform(-1, 2.5), rng_.uniform(-3.1, 3.1)
        got = sim._stereo(x, y, th, c, idx)
        noise = sim._stereo_n.get(idx * n, idx * n + n)
        r = _raycast_numpy(sim.world, x, y, th + rel, c["max_range_m"] * 1.5)
        r = r + c["depth_noise_per_m2"] * np.where(np.isfinite(r), r, 0) ** 2 * noise
        ok = np.isfinite(r) & (r >= c["min_range_m"]) & (r <= c["max_range_m"])
        want = np.stack([r[ok] * np.cos(rel[ok]), r[ok] * np.sin(rel[ok])], axis=1)
        assert got.shape == want.shape and np.array_equal(got, want)
        seen += len(got)
    assert seen > 20  # the camera does see the obstacles from some of the poses


def test_unknown_engine_is_refused():
    with pytest.raises(ValueError, match="numpy or scalar"):
        Simulator(load_scenario("default"), engine="numba")


def test_batch_equals_single(engine):
    sc = load_scenario("default").replace(**{"obstacles": [], "errors.delta_max_m_s": 0.01,
                                             "errors.slip_per_accel_s2_m": 0.0,
                                             "errors.slip_per_turn_s_rad": 0.0})
    seeds = [5, 6, 7, 8]
    b = BatchSim(sc, seeds)
    sims = [Simulator(sc, seed=s, engine=engine) for s in seeds]
    for seg in range(60):
        tl, tr = 0.25 + 0.02 * (seg % 4), 0.3
        b.set_targets(np.array([[tl, tr]] * len(seeds)), np.full((len(seeds), 2), 0.02))
        for s in sims:
            s.set_wheels(seg * 0.02, WheelInput(tl, "drive"), WheelInput(tr, "drive"))
        b.step(20)
        for s in sims:
            s.advance_steps(b.k)
    for i, s in enumerate(sims):
        assert (s.x, s.y, s.th) == pytest.approx((b.x[i], b.y[i], b.th[i]), abs=1e-12)
        assert s.encoder_counts() == tuple(b.encoder_counts()[i])
    assert len({round(s.x, 9) for s in sims}) == len(sims)  # the seeds differ


def test_the_batch_refuses_a_slip_it_does_not_model():
    with pytest.raises(ConfigError, match="does not model errors.slip_per_accel_s2_m"):
        BatchSim(load_scenario("default"), [1, 2])


# -- scenarios ---------------------------------------------------------------------------
def test_a_scenario_includes_another_and_overrides_it(tmp_path):
    """``include``: the named files' tables first, the file's own over them (tables merge
    key by key, an array of tables is replaced whole); a loop and a missing file are
    refused with the file and the key."""
    own = tmp_path / "mine.toml"
    own.write_text('include = "default"\n[scenario]\nname = "mine"\n'
                   "[sensors.position]\nscale_error_fwd = 0.005\n")
    sc, base = load_scenario(own), load_scenario("default")
    assert sc.name == "mine" and sc["sensors"]["position"]["scale_error_fwd"] == 0.005
    assert sc["sensors"]["position"]["scale_error_lat"] == -0.015  # from the robot part
    assert sc["obstacles"] == base["obstacles"] and sc.goal == base.goal
    # the default and the three Table 5 maps share one robot
    for m in (1, 2, 3):
        mp = load_scenario(f"choomuang-map{m}")
        assert mp["errors"] == base["errors"] and mp["sensors"] == base["sensors"]
    assert load_scenario("ideal-sensors")["sensors"]["position"]["scale_error_fwd"] == 0.0
    loop = tmp_path / "a.toml"
    loop.write_text('include = "b"\n[scenario]\nname = "a"\n')
    (tmp_path / "b.toml").write_text('include = "a.toml"\n')
    with pytest.raises(ConfigError, match="include loop"):
        load_scenario(loop)
    own.write_text('include = "no-such-part"\n[scenario]\nname = "mine"\n')
    with pytest.raises(ConfigError, match="include 'no-such-part': no such file"):
        load_scenario(own)
    own.write_text('include = 3\n[scenario]\nname = "mine"\n')
    with pytest.raises(ConfigError, match="include"):
        load_scenario(own)


def test_every_shipped_scenario_loads():
    names = scenario_names()
    for n in ("default", "choomuang-map1", "choomuang-map2", "choomuang-map3", "it2-free",
              "it2-obstacles", "adaptive-line", "adaptive-obstacles", "ir-free", "ir-obstacles",
              "corridor"):
        assert n in names
        sc = load_scenario(n)
        Simulator(sc).advance_to(0.1)
    assert len(load_scenario("choomuang-map3")["obstacles"]) == 7


@pytest.mark.parametrize("mutate,key,words", [
    (lambda r: r["robot"].update(wheel_diameter_mm=92.5), "robot.wheel_diameter_mm",
     "did you mean 'wheel_diameter_m'"),
    (lambda r: r["robot"].update(track_m="wide"), "robot.track_m", "must be a number"),
    (lambda r: r["robot"].update(track_m=-0.2), "robot.track_m", "must be positive"),
    (lambda r: r.update(obstacles=[{"type": "circle", "x_m": 0.1, "y_m": 0, "radius_m": 0.2}]),
     "robot.start", "inside or touching"),
    (lambda r: r.update(obstacles=[{"type": "circle", "x_m": 2, "y_m": 0, "radius_m": -1}]),
     "obstacles[0].radius_m", "must be positive"),
    (lambda r: r.update(obstacles=[{"type": "blob"}]), "obstacles[0].type", "must be one of"),
    (lambda r: r.update(colour="red"), "colour", "unknown key"),
    (lambda r: r["errors"].update(slip_sigma=True), "errors.slip_sigma", "must be a number"),
    (lambda r: r["sensors"]["sonar"].update(min_range_m=20.0), "sensors.sonar.min_range_m",
     "below max_range_m"),
])
def test_scenario_validation_names_file_key_and_problem(mutate, key, words):
    raw = bare()
    mutate(raw)
    with pytest.raises(ConfigError) as ei:
        parse_scenario(raw, "my.toml")
    msg = str(ei.value)
    assert msg.startswith("my.toml: ") and key in msg and words in msg


def test_unknown_scenario_lists_shipped_ones(tmp_path):
    with pytest.raises(ConfigError, match="shipped scenarios: .*default"):
        load_scenario("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario\nname=1")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_scenario(bad)


def test_delta_in_the_drive_is_counted_by_the_encoders_and_in_the_ground_is_not():
    """errors.delta_where: "drive" (the servo holds v + delta) moves the wheels, so the
    encoders count what the robot travels; "ground" (a wheel-radius error) moves the robot
    the encoders never see.  1 cm/s over 10 s at 0.2 m/s: 0.1 m either way."""
    from protocols import icd

    base = {"errors.slip_sigma": 0.0, "errors.slip_per_accel_s2_m": 0.0,
            "errors.slip_per_turn_s_rad": 0.0, "errors.wheel_diameter_left": 0.0,
            "errors.wheel_diameter_right": 0.0, "errors.encoder_quantisation": False}
    runs = {}
    for where, extra in (("drive", {"errors.delta_mean_m_s": 0.01}),
                         ("ground", {"errors.delta_max_m_s": 0.01, "errors.delta_period_s": 1e6})):
        sc = load_scenario("default").replace(**base, **extra, **{"errors.delta_where": where})
        s = Simulator(sc, seed=1)
        s._delta_phase = math.pi / 2  # the ground's sine at its peak: 0.01 m/s throughout
        s.set_wheel_speeds(0.0, 0.2, 0.2)
        s.advance_to(10.0)
        per = s.wheel_circ / icd.COUNTS_PER_REV
        runs[where] = (s.path_length_m, sum(s.encoder_counts()) / 2 * per)
    travelled, counted = runs["drive"]
    assert travelled == pytest.approx(counted, rel=0.01) and travelled > 2.0
    travelled_g, counted_g = runs["ground"]
    assert travelled_g - counted_g == pytest.approx(0.1, rel=0.05)
    assert counted_g == pytest.approx(counted - 0.1, rel=0.01)


def test_numba_caches_are_flushed_when_any_file_they_span_changes(tmp_path, monkeypatch):
    """``kernel.cache_follows``: a compiled function's cache on disk is emptied once any
    of the files it depends on changed, not only its own (the 8051 core calls the chip's
    functions in another file); unchanged files leave it alone."""
    import importlib

    from sim import kernel
    if not kernel.COMPILED:
        pytest.skip("HIL_NO_JIT is set: nothing is compiled")
    name = "follows_" + "".join(c if c.isalnum() else "_" for c in tmp_path.name)
    own = tmp_path / f"{name}.py"
    own.write_text("from numba import njit\n\n\n@njit(cache=True)\ndef f(x):\n    return x + 1\n")
    other = tmp_path / "other.py"
    other.write_text("K = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = importlib.import_module(name)
    files = [str(own), str(other)]
    assert kernel.cache_follows(vars(mod), files, name)  # no stamp yet: flushed
    assert mod.f(1) == 2  # compiled, and saved to the cache
    [index] = (tmp_path / "__pycache__").glob(f"{name}.f-*.nbi")
    full = index.stat().st_size
    assert not kernel.cache_follows(vars(mod), files, name)  # nothing changed
    assert index.stat().st_size == full
    other.write_text("K = 2\n")  # only the other file
    assert kernel.cache_follows(vars(mod), files, name)
    assert index.stat().st_size < full  # the overload is gone from the index
    assert not kernel.cache_follows(vars(mod), files, name)
