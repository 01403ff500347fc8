"""What the board cores need of the world, and its implementation on the simulator."""

from __future__ import annotations

import math
from typing import Protocol

from protocols import icd
from sim import Simulator


class DriveBackend(Protocol):
    def set_bridges(self, t: float, dir1: int, dir2: int, brake: int, pwm1: int,
                    pwm2: int) -> None: ...

    def wheel_counts(self, t: float) -> tuple[int, int]:
        """Encoder counts (left, right), + when the wheel drives the robot forward."""
        ...


class SensorBackend(Protocol):
    def compass(self, t: float) -> tuple[int, bool]:
        """HDG in tenths of a degree clockwise from north, and HDG_INVALID."""
        ...

    def position_counts(self, t: float) -> tuple[int, int, bool]:
        """Position sensor edge counts since power-up (x, y), and POS_LOST."""
        ...


class CanBackend(Protocol):
    """What the CAN platform's nodes need of the world (ICD section 6)."""

    @property
    def wheel_diameter_m(self) -> float: ...

    @property
    def start(self) -> tuple[float, float, float]:
        """x, y (m) and heading (rad) at power-up."""
        ...

    def set_wheel_speeds(self, t: float, left_m_s: float, right_m_s: float) -> None:
        """The drive's servo amplifiers: wheel surface speeds, + robot forward."""
        ...

    def can_wheel_counts(self, t: float) -> tuple[int, int]:
        """The 2048-count encoders (left, right), + forward, since power-up."""
        ...

    def gyro(self, t: float) -> tuple[float, bool]:
        """The fibre gyro's yaw rate (rad/s, + counter-clockwise) and its fault flag."""
        ...

    def sonar_ranges(self, t: float) -> list[float]:
        """The eight sonars' ranges in metres (0: no echo)."""
        ...


class SimBackend:
    """Every backend (the serial boards', the CAN nodes') on one :class:`Simulator`; sim
    time = clock time - ``t0``."""

    def __init__(self, sim: Simulator, t0: float) -> None:
        self.sim = sim
        self.t0 = t0
        self._t: float | None = None  # the time last advanced to

    def _at(self, t: float) -> None:
        if t == self._t:  # a second question at the same instant: the world is there
            return
        self._t = t
        self.sim.advance_to(max(0.0, t - self.t0))

    def set_bridges(self, t: float, dir1: int, dir2: int, brake: int, pwm1: int,
                    pwm2: int) -> None:
        # ICD section 2: the left motor is mirrored; robot forward is DIR1 = 1, DIR2 = 0.
        self._at(t)
        self.sim.set_pwm(max(0.0, t - self.t0), bool(dir1), not bool(dir2), bool(brake), pwm1,
                         pwm2)

    def wheel_counts(self, t: float) -> tuple[int, int]:
        self._at(t)
        left, right = self.sim.encoder_counts()
        return int(left), int(right)

    # -- the CAN nodes
    @property
    def wheel_diameter_m(self) -> float:
        return float(self.sim.cfg["wheel_diameter_m"])

    @property
    def start(self) -> tuple[float, float, float]:
        x, y, th = self.sim.scenario.start
        return float(x), float(y), float(th)

    def set_wheel_speeds(self, t: float, left_m_s: float, right_m_s: float) -> None:
        self._at(t)
        self.sim.set_wheel_speeds(max(0.0, t - self.t0), left_m_s, right_m_s)

    def can_wheel_counts(self, t: float) -> tuple[int, int]:
        self._at(t)
        left, right = self.sim.encoder_counts(icd.CAN_COUNTS_PER_REV)
        return int(left), int(right)

    def gyro(self, t: float) -> tuple[float, bool]:
        self._at(t)
        return float(self.sim.read.gyro_rad_s), bool(self.sim.read.gyro_fault)

    def sonar_ranges(self, t: float) -> list[float]:
        self._at(t)
        return [float(r) for r in self.sim.read.sonar]

    # -- board II
    def compass(self, t: float) -> tuple[int, bool]:
        self._at(t)
        r = self.sim.read
        return round(r.compass_deg * 10) % 3600, bool(r.compass_invalid)

    def position_counts(self, t: float) -> tuple[int, int, bool]:
        self._at(t)
        x, y = self.sim.position_world()
        return math.floor(x + 1e-9), math.floor(y + 1e-9), self.sim.pos_lost
