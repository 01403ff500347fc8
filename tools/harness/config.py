"""The one scenario-to-MasterConfig builder: the goal, the start, the tolerance and the
time limit from a scenario, anything else from ``over``."""

from __future__ import annotations

from typing import Any

from master.program import MasterConfig
from sim import Scenario


def master_config_for(scenario: Scenario, **over: Any) -> MasterConfig:
    """``over`` wins over the scenario (``time_limit_s`` included)."""
    g = scenario.data["goal"]
    x0, y0, _ = scenario.start
    kw: dict[str, Any] = dict(goal=(g["x_m"], g["y_m"]), start=(x0, y0),
                              tolerance_m=g["tolerance_m"],
                              time_limit_s=scenario.data["scenario"]["duration_s"])
    kw.update(over)
    return MasterConfig(**kw)
