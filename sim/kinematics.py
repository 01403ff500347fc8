"""Pure motion models, vectorised over robots (leading axes) and steps (last axis).

Motor: first-order lag toward a target wheel surface speed, solved exactly::

    w(k)      = target + (w0 - target) * a**k,          a = exp(-dt / tau)
    travel(k) = target*dt + (w(k-1) - target) * tau * (1 - a)   (exact integral)

Body: the differential-drive arc, exact for constant wheel speeds in a step
(Choomuang eq. 12 with the chord instead of the arc length)::

    dD = (dR + dL)/2,  dtheta = (dR - dL)/b
    x' = x + dD * sinc(dtheta/2) * cos(theta + dtheta/2)
    y' = y + dD * sinc(dtheta/2) * sin(theta + dtheta/2),  theta' = theta + dtheta

Every step of a constant-input segment is computed from the segment's anchor
(its first state) and running sums, so where a caller splits the work does
not change a single bit of the result.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from protocols import fp


def lag(w0: np.ndarray, target: np.ndarray, tau: np.ndarray, dt: float,
        k: np.ndarray, stiction: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Wheel speed after step k and the distance travelled during step k (k >= 1).

    ``w0``, ``target``, ``tau``: shape (...,); ``k``: shape (K,) of step numbers
    counted from the anchor.  Returns arrays of shape (..., K).  A wheel slowing
    toward a zero target stops dead once it is below ``stiction`` (m/s): friction,
    without which a coasting wheel would creep on forever.
    """
    a = fp.exp(-dt / tau)[..., None]
    ak = fp.power(a, k)
    ak1 = fp.power(a, k - 1)
    tgt = target[..., None]
    d0 = (w0 - target)[..., None]
    w = tgt + d0 * ak
    travel = tgt * dt + d0 * ak1 * (tau[..., None] * (1.0 - a))
    if stiction > 0 and not np.all(target):  # only a wheel told to stop can stick
        w_prev = tgt + d0 * ak1
        stopped = (tgt == 0.0) & (np.abs(w_prev) < stiction)
        w = np.where(stopped | ((tgt == 0.0) & (np.abs(w) < stiction)), 0.0, w)
        travel = np.where(stopped, 0.0, travel)
    return w, travel


def running(start: np.ndarray, incr: np.ndarray) -> np.ndarray:
    """start + incr[0], then + incr[1], ... one addition at a time (shape (..., K)).

    The start value is summed in sequence with the increments, so continuing
    from any intermediate value gives the same bits as one long sum.
    """
    a = np.array(incr, dtype=float)  # a copy: the first sum folds the start in
    if a.shape[-1] == 0:
        return a
    a[..., 0] = np.asarray(start, dtype=float) + a[..., 0]
    return np.cumsum(a, axis=-1)


def arcs(x0: Any, y0: Any, th0: Any, d_left: np.ndarray, d_right: np.ndarray, track: Any
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # x0, y0, th0, track: arrays of shape (...) or numpy scalars (the scalar engine)
    """Poses after each step from wheel ground travel per step, shape (..., K)."""
    dD = 0.5 * (d_left + d_right)
    dth = (d_right - d_left) / track[..., None]
    th = running(th0, dth)
    phi = th - 0.5 * dth
    chord = dD * fp.sinc(dth / (2.0 * np.pi))  # sinc(u) = sin(pi u)/(pi u)
    x = running(x0, chord * fp.cos(phi))
    y = running(y0, chord * fp.sin(phi))
    return x, y, th




class StepNoise:
    """Per-step random numbers indexed by step, drawn in blocks from one generator.

    ``get(k0, k1)`` returns the values of steps k0..k1-1 whatever the calls
    before it asked for, so results do not depend on how time is chunked.
    """

    def __init__(self, rng: np.random.Generator, block: int = 4096,
                 kind: str = "normal") -> None:
        self._rng = rng
        self._block = block
        self._kind = kind
        self._start = 0
        self._buf = np.zeros(0)

    def get(self, k0: int, k1: int) -> np.ndarray:
        while self._start + len(self._buf) < k1:
            more = (self._rng.standard_normal(self._block) if self._kind == "normal"
                    else self._rng.random(self._block))
            keep = self._buf[max(0, k0 - self._start):]
            self._start += len(self._buf) - len(keep)
            self._buf = np.concatenate([keep, more])
        if k0 < self._start:
            raise ValueError("step noise asked for steps already discarded")
        i0 = k0 - self._start
        return self._buf[i0:i0 + (k1 - k0)]
