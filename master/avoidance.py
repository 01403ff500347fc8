"""Obstacle avoidance, Choomuang section 4.4, eqs. (24)-(26).

As written::

    theta_d = theta_r - theta_obs                                   (24)
    theta_avoid = theta_g - theta_obs  if theta_d < 0
                  theta_g + theta_obs  otherwise                    (25)
    theta_error = theta_r - theta_avoid,  d_error = |goal - robot|  (26)

Where it behaves oddly (see docs/protocol.md, "avoidance"): read literally with
theta_obs the obstacle's world direction, (25) adds two world directions, so
the result depends on where the x axis points, and for an obstacle to the
right (theta_d > 0) it steers toward the obstacle.  ``mode="literal"`` does
exactly that.  The default ``mode="tangent"`` is our reading: the sign of
(24) picks the side, and (25) is applied to the obstacle direction with
theta_obs read as the clearance angle asin((r + margin) / d), i.e. steer
along the tangent that passes the obstacle at the robot's radius plus a
margin.  Only a point that blocks the way (ahead, closer than the goal,
within the clearance corridor) counts; the last avoidance is held for
``hold_s`` after the point is lost (the camera is blind under 0.5 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocols.icd import VISION_MAX_RANGE_M, VISION_MIN_RANGE_M
from protocols.numeric import wrap_pi

MIN_RANGE_M, MAX_RANGE_M = VISION_MIN_RANGE_M, VISION_MAX_RANGE_M




@dataclass
class Obstacle:
    d_m: float
    bearing_rad: float  # robot frame, + left


def nearest(points: np.ndarray) -> Obstacle | None:
    """The nearest detected point within 0.5-6.0 m; None for the paper's (0, 0, 0)."""
    if points is None or len(points) == 0:
        return None
    p = np.asarray(points, dtype=float)[:, :2]
    d = np.hypot(p[:, 0], p[:, 1])
    ok = (d >= MIN_RANGE_M) & (d <= MAX_RANGE_M)
    if not ok.any():
        return None
    i = int(np.argmin(np.where(ok, d, np.inf)))
    return Obstacle(float(d[i]), float(math.atan2(p[i, 1], p[i, 0])))


def literal(theta_r: float, theta_g: float, ob: Obstacle) -> float:
    """Eqs. (24)-(25) as printed, theta_obs the obstacle's world direction."""
    theta_obs = theta_r + ob.bearing_rad
    theta_d = wrap_pi(theta_r - theta_obs)
    return wrap_pi(theta_g - theta_obs) if theta_d < 0 else wrap_pi(theta_g + theta_obs)


class Avoidance:
    def __init__(self, mode: str = "tangent", radius_m: float = 0.17, margin_m: float = 0.15,
                 hold_s: float = 1.0) -> None:
        if mode not in ("tangent", "literal", "off"):
            raise ValueError(f"unknown avoidance mode {mode!r}")
        self.mode = mode
        self.clear = radius_m + margin_m
        self.hold_s = hold_s
        self._held: tuple[float, float] | None = None  # (until time, theta_avoid)
        self.active = False

    def blocking(self, ob: Obstacle | None, d_goal: float) -> Obstacle | None:
        if ob is None:
            return None
        ahead = math.cos(ob.bearing_rad) * ob.d_m
        lateral = abs(math.sin(ob.bearing_rad) * ob.d_m)
        if ahead <= 0 or ob.d_m >= d_goal or lateral > self.clear:
            return None
        return ob

    def theta_avoid(self, t: float, theta_r: float, theta_g: float, ob: Obstacle | None,
                    d_goal: float) -> float:
        """The direction to steer for (world, rad): the goal, or around an obstacle."""
        self.active = False
        if self.mode == "off":
            return theta_g
        ob = self.blocking(ob, d_goal)
        if ob is None:
            if self._held is not None and t < self._held[0]:
                self.active = True
                return self._held[1]
            self._held = None
            return theta_g
        self.active = True
        if self.mode == "literal":
            out = literal(theta_r, theta_g, ob)
        else:
            theta_obs_dir = theta_r + ob.bearing_rad
            theta_d = wrap_pi(theta_r - theta_obs_dir)  # (24): < 0 when the obstacle is left
            delta = math.asin(min(1.0, self.clear / ob.d_m))
            out = wrap_pi(theta_obs_dir - delta) if theta_d < 0 else wrap_pi(theta_obs_dir + delta)
        self._held = (t + self.hold_s, out)
        return out
