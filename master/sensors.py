"""The sensors' specifications the master knows, from which the EKF's R is derived.

Apart from master.estimation so that the master's configuration names them without
importing filterpy (and scipy behind it) before it starts."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

M_PER_INCH = 0.0254


@dataclass(frozen=True)
class SensorSpecs:
    """What the sensors' specifications say, from which the EKF's R is derived.

    The defaults are Choomuang's robot (section 3): a compass of 0.1 degree resolution
    whose accuracy after calibration is 1 degree (1 sigma; fluxgate modules of the kind
    state 1-2 degrees), a position sensor of 400 counts per inch that reads a surface to
    2 % (1 sigma, per axis: optical sensors of its kind, out of focus on a floor, read a
    few percent off).  On other hardware, set them from its data sheets."""

    compass_resolution_deg: float = 0.1
    compass_accuracy_deg: float = 1.0
    position_counts_per_inch: float = 400.0
    position_scale_accuracy: float = 0.02  # not ICD: 2 %

    def heading_variance(self) -> float:
        """rad^2: the resolution's quantisation (uniform, q^2/12) plus the accuracy."""
        q = math.radians(self.compass_resolution_deg)
        return q * q / 12 + math.radians(self.compass_accuracy_deg) ** 2

    def position_growth(self) -> float:
        """(m/m)^2 per axis: the variance the position gains per square metre of path, the
        scale accuracy and the compass's accuracy (board II's conversion to the world)."""
        return self.position_scale_accuracy ** 2 + math.radians(self.compass_accuracy_deg) ** 2

    def position_variance(self, path_m: float, anchor_var: float = 0.0) -> float:
        """m^2 per axis after ``path_m`` of path since the sensor's zero (or since it was
        re-anchored on an estimate of variance ``anchor_var``)."""
        q = M_PER_INCH / self.position_counts_per_inch
        return q * q / 12 + anchor_var + self.position_growth() * path_m * path_m

    def with_values(self, pairs: list[tuple[str, float]]) -> SensorSpecs:
        """These specifications with some replaced (``--sensor KEY=VALUE``), each checked:
        resolutions and counts per inch above 0, accuracies at 0 or above."""
        from protocols.errors import ConfigError
        names = [f.name for f in fields(self)]
        out = self
        for key, value in pairs:
            if key not in names:
                raise ConfigError(f"--sensor {key}: not a sensor specification; known: "
                                  f"{', '.join(names)}")
            low_ok = value >= 0 if "accuracy" in key else value > 0
            if not (low_ok and math.isfinite(value)):
                raise ConfigError(f"--sensor {key}={value:g}: must be a finite number "
                                  f"{'>= 0' if 'accuracy' in key else '> 0'}")
            out = replace(out, **{key: value})
        return out
