"""The robot's nominal dimensions, as the master assumes them.  The scenario's robot
(``sim/scenarios/*.toml``, ``[robot]``) may differ: its wheel and track errors are what the
estimators have to live with."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RobotParams:
    track_m: float = 0.208
    top_speed_m_s: float = 0.45
    wheel_diameter_m: float = 0.0925
