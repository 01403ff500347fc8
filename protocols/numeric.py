"""Small numeric helpers every layer shares: the angle wraps (one per range), the int16
reading of a 16-bit counter's difference, nearest-rank quantiles."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def wrap_pi(a: float) -> float:
    """An angle to (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def wrap_mod(a: np.ndarray | float) -> np.ndarray | float:
    """An angle (or an array of them) to [-pi, pi), by the modulo (the simulator's)."""
    out: np.ndarray = (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi  # Any in numpy 2.4's stubs
    return out


def int16(v: int) -> int:
    """A 16-bit value read as a signed int16 (a free-running counter's difference)."""
    v &= 0xFFFF
    return v - 0x10000 if v >= 0x8000 else v


def unwrap16(prev: int, new: int) -> int:
    """The change of a free-running 16-bit counter from ``prev`` to ``new`` (ICD 2-3)."""
    return int16(new - prev)


def quantile(values: Sequence[float], q: float) -> float:
    """Nearest-rank quantile; NaN for no values."""
    if not values:
        return float("nan")
    s = sorted(values)
    i = min(len(s) - 1, max(0, int(round(q * (len(s) - 1)))))
    return s[i]
