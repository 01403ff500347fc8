"""The Li & Zhang line tracker's control law, checked against its own equations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from master.adaptive import AdaptiveLineTracker, Line


def _z_dot(line, a, v, w, L):
    """z' from the point-C kinematics directly."""
    xd = v * math.cos(a) - L * w * math.sin(a)
    yd = v * math.sin(a) + L * w * math.cos(a)
    return xd if line.vertical else yd - line.a_l * xd


@pytest.mark.parametrize("a_deg", [60.0, 80.0, 89.0, 100.0])
def test_nominal_law_gives_z_dot_equal_minus_k_z(a_deg):
    tr = AdaptiveLineTracker(adaptive=False, k=0.6, L=0.15, v=0.1)
    tr.line = Line.through(0.0, 0.0, 0.1, 10.0)  # y = 100 x
    a = math.radians(a_deg)
    x, y = 0.02, 0.5
    v, w, z = tr.step(x, y, a, 0.02)
    if abs(w) < tr.w_max:  # unsaturated: the law holds exactly
        assert _z_dot(tr.line, a, v, w, tr.L) == pytest.approx(-0.6 * z, rel=1e-9, abs=1e-12)


def test_vertical_line_form():
    ln = Line.through(1.0, 0.0, 1.0, 5.0)
    assert ln.vertical and ln.z(1.3, 2.0) == pytest.approx(0.3)
    f, g, s = ln.fg(math.radians(80), 0.1, 0.15)
    assert f == pytest.approx(0.1 * math.cos(math.radians(80)))
    assert g == pytest.approx(-0.15 * math.sin(math.radians(80)))


def test_turns_on_the_spot_when_the_target_is_behind():
    tr = AdaptiveLineTracker()
    tr.start(0.0, 0.0, 0.0, (0.5, 9.0))  # facing east, the target north: 87 degrees, ahead
    v, w, _ = tr.step(0.0, 0.0, math.radians(-120), 0.02)  # now it is behind
    assert v == 0.0 and w < 0  # the short way round: 153 degrees clockwise


def test_adaptation_is_bounded_by_the_projection():
    tr = AdaptiveLineTracker(adaptive=True, gamma=50.0, M=0.3)
    tr.line = Line.through(0.0, 0.0, 0.1, 10.0)
    for _ in range(500):
        tr.step(0.5, 0.0, math.radians(80), 0.02)  # a large, persistent error
    assert np.linalg.norm(tr.theta) <= 0.3 + 1e-12 and np.linalg.norm(tr.theta) > 0.29



def test_the_supervisory_term_is_the_papers_sign_and_trigger():
    """u_s = -sgn(z)(|f_hat| + f_U)/g, divided by g itself, so that g u_s always pulls z
    back toward the line, for g < 0 too; and only while V = z^2/2 exceeds V_bar."""
    ln = Line.through(0.0, 0.0, 0.1, 10.0)
    checked = 0
    for a_deg in (80.0, 95.0, 100.0, 265.0, 280.0):
        a = math.radians(a_deg)
        on = AdaptiveLineTracker(adaptive=True, gamma=0.0, V_bar=0.0, w_max=1e9)
        off = AdaptiveLineTracker(adaptive=True, gamma=0.0, V_bar=1e9, w_max=1e9)
        on.line = off.line = ln
        v_on, w_on, z = on.step(0.0, 0.05, a, 0.02)
        v_off, w_off, _ = off.step(0.0, 0.05, a, 0.02)
        if v_on == 0.0:
            continue  # the target behind: turning on the spot, no law
        _, g, s = ln.fg(a, on.v, on.L)
        # z' gets g u_s = -sgn(z)(|f_hat| + f_U), f_hat = 0 without adaptation
        assert g * (w_on - w_off) == pytest.approx(-math.copysign(abs(s) * on.delta_max, z),
                                                   rel=1e-9), a_deg
        checked += 1
    assert checked >= 2


def test_impedance_avoidance_takes_magnitude_along_the_motion_and_side_from_the_normal():
    """Li and Zhang eq. 25: psi = gamma sign(f_n), with B gamma' + K gamma = f_t, f_t the
    push against the motion.  An obstacle ahead-left turns the target right, ahead-right
    left; one nearly beside the robot (78.75 degrees off the heading) pushes little along
    the motion and turns the target little."""
    from master.can_master import CanMaster, CanMasterConfig
    from protocols.icd import SONAR_BEARINGS_DEG

    class _Port:
        def send(self, *a):  # noqa: ANN002, ANN202
            pass

    def psi_after(bearing_deg: float) -> float:
        m = CanMaster(CanMasterConfig(target=(0.5, 9.0)), _Port())  # type: ignore[arg-type]
        ranges = [0.0] * 8
        ranges[min(range(8), key=lambda i: abs(SONAR_BEARINGS_DEG[i] - bearing_deg))] = 0.4
        m.sonar = ranges
        psi = 0.0
        for _ in range(50):  # one second of 20 ms periods
            psi = m.impedance_step(0.02)
        return psi

    left, right, beside = psi_after(11.25), psi_after(-11.25), psi_after(78.75)
    assert left < 0 < right
    assert 0 < abs(beside) < 0.3 * abs(left)
