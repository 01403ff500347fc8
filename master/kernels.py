"""The EKF's prediction and its update for H = I, as two plain functions over floats and
3x3 arrays, compiled with numba where that pays.

Every control cycle with the position sensor and the compass both valid updates the
3-state EKF with H = I.  In numpy that is some twenty calls on 3x3 arrays, each
costing more than its arithmetic; here it is one call.  The arithmetic is filterpy's
``ExtendedKalmanFilter.update`` (Joseph form) written out, with S inverted by its
adjugate; tests/test_master.py checks it against filterpy's own update to 1e-12.

Who compiles: a master that runs in real time (``hil master``, ``hil run``) calls
``use_plain_kernels()`` and never imports numba.  Importing numba costs 0.35 s on a warm
host whose calibration loop takes 1.7 s, 0.84-1.5 s where it takes 3.1 s, and 14.6 s there
with a cold page cache, all in front of the first driving command; compiled, the two calls
save about 0.08 ms of a 20 ms period (``hil bench tricks``, "numba EKF").  The virtual-time
experiments, which run thousands of cycles a second in one process, compile them on
first use (``kernels()``), cached on disk by numba.  Both forms give the same results to
the bit (tests/test_master.py).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np


def motion(x: np.ndarray, dR: float, dL: float, b: float, k_wheel: float,  # noqa: N803
           count_var: float, q_sys: np.ndarray) -> tuple:  # noqa: N803
    """f(x, u), A and B Gamma B^T + Q_sys (Choomuang eqs. 12-16), in the operations of
    ``estimation.f`` and ``estimation.jacobians``."""
    dD = (dR + dL) / 2  # noqa: N806
    dth = (dR - dL) / b
    phi = x[2] + dth / 2
    xn = np.empty(3)
    xn[0] = x[0] + dD * math.cos(phi)
    xn[1] = x[1] + dD * math.sin(phi)
    xn[2] = x[2] + dth
    phj = x[2] + (dR - dL) / (2 * b)
    s, c = math.sin(phj), math.cos(phj)
    A = np.eye(3)  # noqa: N806
    A[0, 2] = -dD * s
    A[1, 2] = dD * c
    B = np.empty((3, 2))  # noqa: N806
    B[0, 0], B[0, 1] = c / 2 - dD * s / (2 * b), c / 2 + dD * s / (2 * b)
    B[1, 0], B[1, 1] = s / 2 + dD * c / (2 * b), s / 2 - dD * c / (2 * b)
    B[2, 0], B[2, 1] = 1 / b, -1 / b
    g1 = (k_wheel * abs(dR)) ** 2 + count_var
    g2 = (k_wheel * abs(dL)) ** 2 + count_var
    Q = np.empty((3, 3))  # noqa: N806
    for i in range(3):
        for j in range(3):
            Q[i, j] = B[i, 0] * g1 * B[j, 0] + B[i, 1] * g2 * B[j, 1] + q_sys[i, j]
    return xn, A, Q


def joseph_identity(x: np.ndarray, P: np.ndarray, z: np.ndarray,  # noqa: N803
                    R: np.ndarray) -> tuple:  # noqa: N803
    """x, P, S, S^-1, K and the residual y after measuring z = (x, y, heading) with
    covariance R; the heading residual is wrapped to (-pi, pi]."""
    S = P + R  # noqa: N806
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e, f = S[1, 0], S[1, 1], S[1, 2]
    g, h, k = S[2, 0], S[2, 1], S[2, 2]
    c00, c01, c02 = e * k - f * h, c * h - b * k, b * f - c * e
    det = a * c00 + d * c01 + g * c02
    SI = np.empty((3, 3))  # noqa: N806
    SI[0, 0], SI[0, 1], SI[0, 2] = c00 / det, c01 / det, c02 / det
    SI[1, 0], SI[1, 1], SI[1, 2] = (f * g - d * k) / det, (a * k - c * g) / det, (
        c * d - a * f) / det
    SI[2, 0], SI[2, 1], SI[2, 2] = (d * h - e * g) / det, (b * g - a * h) / det, (
        a * e - b * d) / det
    K = np.zeros((3, 3))  # noqa: N806
    for i in range(3):
        for j in range(3):
            K[i, j] = P[i, 0] * SI[0, j] + P[i, 1] * SI[1, j] + P[i, 2] * SI[2, j]
    y = np.empty(3)
    y[0] = z[0] - x[0]
    y[1] = z[1] - x[1]
    r = z[2] - x[2]
    y[2] = math.atan2(math.sin(r), math.cos(r))
    xn = np.empty(3)
    ikh = -K
    for i in range(3):
        xn[i] = x[i] + K[i, 0] * y[0] + K[i, 1] * y[1] + K[i, 2] * y[2]
        ikh[i, i] += 1.0
    A = np.zeros((3, 3))  # noqa: N806  (I - KH) P
    B = np.zeros((3, 3))  # noqa: N806  K R
    for i in range(3):
        for j in range(3):
            A[i, j] = ikh[i, 0] * P[0, j] + ikh[i, 1] * P[1, j] + ikh[i, 2] * P[2, j]
            B[i, j] = K[i, 0] * R[0, j] + K[i, 1] * R[1, j] + K[i, 2] * R[2, j]
    Pn = np.zeros((3, 3))  # noqa: N806
    for i in range(3):
        for j in range(3):
            Pn[i, j] = (A[i, 0] * ikh[j, 0] + A[i, 1] * ikh[j, 1] + A[i, 2] * ikh[j, 2]
                        + B[i, 0] * K[j, 0] + B[i, 1] * K[j, 1] + B[i, 2] * K[j, 2])
    return xn, Pn, S, SI, K, y


_plain = False
_compiled: tuple[Callable[..., tuple], Callable[..., tuple]] | None = None


def use_plain_kernels() -> None:
    """For a program that must drive soon after it starts (``hil master``, ``hil run``):
    ``kernels()`` hands out the plain functions and numba is never imported.
    Process-wide: set by the command-line layer only."""
    global _plain
    _plain = True


def _jit_available() -> bool:
    if os.environ.get("HIL_NO_JIT"):
        return False
    try:
        import numba  # noqa: F401
    except ImportError:  # pragma: no cover - numba is a dependency; this is the escape hatch
        return False
    return True


def compiled() -> tuple[Callable[..., tuple], Callable[..., tuple]]:
    """(motion, joseph_identity) compiled by numba (from its cache after the first time),
    loaded now with the argument types of the real calls, not in a control cycle; the
    plain functions where numba is not, or HIL_NO_JIT is set."""
    global _compiled
    if _compiled is None:
        if not _jit_available():
            _compiled = (motion, joseph_identity)
        else:
            from protocols.jit import njit
            pair = (njit(cache=True)(motion), njit(cache=True)(joseph_identity))
            eye = np.eye(3)
            pair[0](np.zeros(3), 0.0, 0.0, 0.2, 0.02, 1e-6, eye)  # not ICD: k_wheel
            pair[1](np.zeros(3), eye, np.zeros(3), eye)
            _compiled = pair
    return _compiled


def warm_up() -> None:
    """Compile (or load from numba's cache) both kernels now."""
    compiled()


def kernels() -> tuple[Callable[..., tuple], Callable[..., tuple]]:
    """(motion, joseph_identity): plain after ``use_plain_kernels()``, else compiled."""
    if _plain:
        return motion, joseph_identity
    return compiled()


def is_compiled(kernel: Any) -> bool:
    return hasattr(kernel, "py_func")
