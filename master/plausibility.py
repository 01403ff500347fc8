"""Plausibility gates: a reply whose checksum passed but whose values the robot cannot have
produced is corrupt, and never reaches odometry or the estimator.

An 8-bit sum misses two flips in the same bit of two bytes (about one frame in 4,000 at
1 % flips): such a reply once moved ENC1 by 4097 counts in 20 ms, odometry by 3 m, and
the next command to PWM 255.  Each gate compares a reply with the last reply it accepted,
over the time elapsed between their requests::

    encoder, per wheel   |dcounts| <= ceil(M * v_top * (dt + slack_s) / count_m) + 2
    heading              |wrap(dhdg)| <= M * w_top * (dt + slack_s) + 2 deg
    position             |dpos| <= M * v_top * (dt + slack_s) + 2 mm

with M = 1.5 (the margin: unequal wheels, a motor above its nominal speed, wheel spin),
v_top the wheel speed at full duty (MasterConfig.top_speed_m_s, 0.45 m/s), w_top =
2 v_top / track the top turn rate, and slack_s = 5 ms for the difference between when the
master wrote a request and when the board latched it.  At one 20 ms period that is 14
counts (20 mm) a wheel, 11.3 degrees and 19 mm: a flipped bit in an encoder's high byte
(256 counts, 0.37 m and more) or in the heading's high byte (25.6 degrees and more) never
passes, nor one in a position counter's high byte from bit 1 up (512 counts, 33 mm).  What
passes moves a value by no more than the robot could have moved; the EKF's innovation gate
and its small gain on one reading take what is left (a 16 mm position outlier moves the
estimate about 1 mm), and the free-running counters take it back at the next reply.

A rejected reply is counted as ``implausible`` and its values are not taken: the
counters' next good reply carries the cycle's distance, so none is lost.  Because the
limit grows with the time since the last accepted reply, a real jump (a compass that
comes back from HDG_INVALID elsewhere, the robot carried) is accepted once enough time has
passed for the robot to have made it.  Encoder counters that jump and stay (a board
reset puts them back to 0) are recognised by three replies in a row that agree with each
other but not with the last accepted one: the master rebases on them, counts it as
``rebased`` and says so; the distance of that gap is lost, and nothing else.

Pure: values and times in, verdicts out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocols import icd
from protocols.numeric import unwrap16, wrap_pi

from .robot import RobotParams

MARGIN = 1.5
SLACK_S = 0.005
ENC_SLACK_COUNTS = 2
HDG_SLACK_RAD = math.radians(2.0)
POS_SLACK_M = 0.002
REBASE_AFTER = 3


@dataclass(frozen=True)
class Limits:
    """What the robot can do, from the master's configuration.  The rates are worked out
    once (``__post_init__``): every reply asks."""

    top_speed_m_s: float = RobotParams.top_speed_m_s
    track_m: float = RobotParams.track_m
    count_m: float = math.pi * RobotParams.wheel_diameter_m / icd.COUNTS_PER_REV
    margin: float = MARGIN
    slack_s: float = SLACK_S

    def __post_init__(self) -> None:
        v = self.margin * self.top_speed_m_s  # m/s, margin included
        object.__setattr__(self, "_v", v)
        object.__setattr__(self, "_w", v * 2.0 / self.track_m)  # rad/s

    def distance_m(self, dt: float) -> float:
        """The furthest a wheel (or the robot) can go in ``dt`` seconds, margin included."""
        return self._v * ((dt if dt > 0.0 else 0.0) + self.slack_s)  # type: ignore[attr-defined]

    def counts(self, dt: float) -> int:
        d = self._v * ((dt if dt > 0.0 else 0.0) + self.slack_s)  # type: ignore[attr-defined]
        return math.ceil(d / self.count_m) + ENC_SLACK_COUNTS

    def turn_rad(self, dt: float) -> float:
        return self._w * ((dt if dt > 0.0 else 0.0) + self.slack_s) + HDG_SLACK_RAD  # type: ignore[attr-defined]


class EncoderGate:
    """Board I's two free-running counters (raw uint16 values as on the wire)."""

    def __init__(self, limits: Limits) -> None:
        self.lim = limits
        self.last: tuple[int, int] | None = None
        self.t_last = 0.0
        self._suspect: tuple[int, int] | None = None
        self._suspect_t = 0.0
        self._suspect_run = 0

    def reset(self) -> None:
        self.last, self._suspect, self._suspect_run = None, None, 0

    def judge(self, enc1: int, enc2: int, t: float) -> str:
        """'ok' (take it), 'implausible' (drop it) or 'rebase' (take it as the new base,
        with no increment)."""
        if self.last is None:
            self._take(enc1, enc2, t)
            return "ok"
        if self._fits(self.last, (enc1, enc2), t - self.t_last):
            self._take(enc1, enc2, t)
            return "ok"
        if self._suspect is not None and self._fits(self._suspect, (enc1, enc2),
                                                    t - self._suspect_t):
            self._suspect_run += 1
        else:
            self._suspect_run = 1
        self._suspect, self._suspect_t = (enc1, enc2), t
        if self._suspect_run >= REBASE_AFTER:
            self._take(enc1, enc2, t)
            return "rebase"
        return "implausible"

    def _fits(self, a: tuple[int, int], b: tuple[int, int], dt: float) -> bool:
        n = self.lim.counts(dt)
        return -n <= unwrap16(a[0], b[0]) <= n and -n <= unwrap16(a[1], b[1]) <= n

    def _take(self, enc1: int, enc2: int, t: float) -> None:
        self.last, self.t_last = (enc1, enc2), t
        self._suspect, self._suspect_run = None, 0


class SensorGate:
    """Board II's heading (radians) and position (metres, unwrapped) against the last
    accepted values."""

    def __init__(self, limits: Limits) -> None:
        self.lim = limits
        self.heading: float | None = None
        self.t_heading = 0.0
        self.pos: tuple[float, float] | None = None
        self.t_pos = 0.0

    def reset_position(self, x: float, y: float, t: float) -> None:
        self.pos, self.t_pos = (x, y), t

    def heading_ok(self, theta: float, t: float) -> bool:
        return self.heading is None or abs(wrap_pi(theta - self.heading)) <= \
            self.lim.turn_rad(t - self.t_heading)

    def position_ok(self, x: float, y: float, t: float) -> bool:
        return self.pos is None or math.hypot(x - self.pos[0], y - self.pos[1]) <= \
            self.lim.distance_m(t - self.t_pos) + POS_SLACK_M

    def take_heading(self, theta: float, t: float) -> None:
        self.heading, self.t_heading = theta, t

    def take_position(self, x: float, y: float, t: float) -> None:
        self.pos, self.t_pos = (x, y), t
