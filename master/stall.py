"""A stall: the wheels turn, the floor under the robot does not move.

The robot has no bumper.  Driven into a wall, its wheels slip on the floor: the encoders
count on, while the optical position sensor, which looks at the floor, stands still.
The EKF then gates the position sensor (its innovation grows past the gate) and follows
odometry through the wall.  The papers are silent on what their masters did: none of
their reported runs touched an obstacle.  Our decision, in docs/controllers.md:

- **Detect** (:class:`StallGuard`): over the last ``window_s``, the wheels claim at
  least ``min_wheel_m`` of travel (the mean of the two, so that turning on the spot is
  none) while the position sensor saw less than ``max_ratio`` of it.  The floor's own
  slip and the sensor's loss above its tracking speed take far less (at most a third
  of the travel in every shipped scenario).  No judgement while POS_LOST or without a
  valid reading, nor while HDG_INVALID (board II turns its counts into X and Y by its
  compass).
- **Believe the floor**: on a stall the EKF's position is set to the position sensor's
  reading, the only sensor that saw the body stop.
- **Back off and turn** (:class:`Recovery`): reverse ``back_m`` at ``back_pct``, turn
  ``turn_deg`` on the spot toward the goal's side (alternating where the goal is dead
  ahead), then hand back to the controller.
- **Give up** after ``max_stalls``: stop frames until the time limit, said once.  A
  master that pushed on would only heat its motors.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field


@dataclass
class StallGuard:
    window_s: float = 0.5
    min_wheel_m: float = 0.06
    max_ratio: float = 0.25
    _hist: deque[tuple[float, float, tuple[float, float] | None]] = field(
        default_factory=deque)
    _travel: float = 0.0

    def update(self, t: float, wheel_m: float, pos: tuple[float, float] | None) -> bool:
        """One cycle: ``wheel_m`` the wheels' mean travel since the last, ``pos`` the
        position sensor's reading in the world (None: none valid).  Whether the robot is
        stalled now."""
        self._travel += abs(wheel_m)
        h = self._hist
        h.append((t, self._travel, pos))
        while len(h) > 1 and t - h[1][0] >= self.window_s:
            h.popleft()
        t0, d0, p0 = h[0]
        if t - t0 < 0.9 * self.window_s or pos is None or p0 is None:
            return False
        wheels = self._travel - d0
        body = math.hypot(pos[0] - p0[0], pos[1] - p0[1])
        return wheels >= self.min_wheel_m and body < self.max_ratio * wheels

    def reset(self) -> None:
        self._hist.clear()


@dataclass
class Recovery:
    """Back off, turn, hand back: the wheel commands (right, left, in %) while it runs."""

    back_m: float = 0.20
    back_pct: float = 30.0
    turn_deg: float = 60.0
    turn_pct: float = 25.0
    max_s: float = 3.0
    max_stalls: int = 5
    stalls: int = 0
    phase: str = ""  # "", "back", "turn", "blocked"
    _t0: float = 0.0
    _from: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _side: float = 1.0

    @property
    def active(self) -> bool:
        return self.phase != ""

    def start(self, t: float, pose: tuple[float, float, float], goal_side_deg: float) -> str:
        """A stall at ``t``; ``goal_side_deg`` the goal's bearing less the heading."""
        self.stalls += 1
        if self.stalls > self.max_stalls:
            self.phase = "blocked"
            return (f"stalled {self.max_stalls} times: the way is blocked; stop frames "
                    "until the time limit")
        if abs(goal_side_deg) > 10.0:
            self._side = 1.0 if goal_side_deg > 0 else -1.0
        else:
            self._side = 1.0 if self.stalls % 2 else -1.0
        self.phase, self._t0, self._from = "back", t, pose
        return (f"stall {self.stalls}: the wheels turn, the floor does not move; backing off "
                f"{self.back_m:.2f} m and turning {'left' if self._side > 0 else 'right'}")

    def command(self, t: float, pose: tuple[float, float, float]) -> tuple[float, float]:
        x, y, th = pose
        x0, y0, th0 = self._from
        if self.phase == "blocked":
            return 0.0, 0.0
        if self.phase == "back":
            if math.hypot(x - x0, y - y0) >= self.back_m or t - self._t0 > self.max_s:
                self.phase, self._t0, self._from = "turn", t, pose
            else:
                return -self.back_pct, -self.back_pct
        if self.phase == "turn":
            turned = abs(math.remainder(th - self._from[2], 2 * math.pi))
            if turned >= math.radians(self.turn_deg) or t - self._t0 > self.max_s:
                self.phase = ""  # the controller's own command this cycle: no stop frame
            p = self.turn_pct * self._side
            return p, -p  # right wheel forward turns left
        return 0.0, 0.0
