"""A scenario written in code: ``ScenarioBuilder("default").obstacle(0.8, 0.0, 0.1)``.

Every call returns the builder; ``build()`` validates the result as a scenario file would
be (ConfigError naming the key).  Sensor faults go in the scenario's own ``faults``
windows, so the simulator applies them the same way in real and in virtual time.
"""

from __future__ import annotations

import copy
from typing import Any

from sim import Scenario, load_scenario
from sim.scenario import parse_scenario


class ScenarioBuilder:
    def __init__(self, base: str | Scenario = "default") -> None:
        sc = base if isinstance(base, Scenario) else load_scenario(base)
        self._raw: dict[str, Any] = copy.deepcopy(sc.data)
        self._source = f"{sc.source} (edited in code)"

    def start(self, x: float, y: float, theta_deg: float = 0.0) -> ScenarioBuilder:
        self._raw["robot"]["start"] = {"x_m": x, "y_m": y, "theta_deg": theta_deg}
        return self

    def goal(self, x: float, y: float, tolerance_m: float | None = None) -> ScenarioBuilder:
        g = self._raw.setdefault("goal", {"tolerance_m": 0.10})
        g.update(x_m=x, y_m=y)
        if tolerance_m is not None:
            g["tolerance_m"] = tolerance_m
        return self

    def obstacle(self, x: float, y: float, radius: float, name: str = "") -> ScenarioBuilder:
        """A round obstacle (a drum, a leg of a table) centred at x, y."""
        self._raw["obstacles"].append({"type": "circle", "name": name, "x_m": x, "y_m": y,
                                       "radius_m": radius})
        return self

    def box(self, x0: float, y0: float, x1: float, y1: float, name: str = ""
            ) -> ScenarioBuilder:
        """An axis-aligned box from corner x0, y0 to corner x1, y1."""
        xa, xb, ya, yb = min(x0, x1), max(x0, x1), min(y0, y1), max(y0, y1)
        self._raw["obstacles"].append({"type": "polygon", "name": name, "points_m": [
            [xa, ya], [xb, ya], [xb, yb], [xa, yb]]})
        return self

    def no_obstacles(self) -> ScenarioBuilder:
        self._raw["obstacles"] = []
        return self

    def sensor_fault(self, sensor: str, start_s: float, duration_s: float) -> ScenarioBuilder:
        """``hdg_invalid`` or ``pos_lost`` (board II's STAT flags) for a window of the run."""
        self._raw["faults"].append({"sensor": sensor, "start_s": start_s,
                                    "duration_s": duration_s})
        return self

    def set(self, **dotted: Any) -> ScenarioBuilder:
        """Any other key, dotted: ``set(**{"errors.slip_sigma": 0.05})``."""
        for key, v in dotted.items():
            d = self._raw
            *head, last = key.split(".")
            for h in head:
                d = d.setdefault(h, {})
            d[last] = v
        return self

    def build(self) -> Scenario:
        return parse_scenario(copy.deepcopy(self._raw), self._source)
