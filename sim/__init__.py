"""World simulator: differential-drive kinematics, motors, error models, obstacles, sensors.

Simulated time is step count times step length, never the wall clock; every
random draw comes from a seeded ``numpy.random.Generator`` per model, so the
same scenario and seed give a bit-identical trajectory whatever the wall clock
does.
"""

from .scenario import Scenario, load_scenario, scenario_names
from .simulator import Simulator

__all__ = ["Scenario", "Simulator", "load_scenario", "scenario_names"]
