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
