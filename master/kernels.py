"""The EKF's prediction and its update for H = I, compiled with numba (plain Python
where numba is not).

Every control cycle with the position sensor and the compass both valid updates the
3-state EKF with H = I.  In numpy that is some twenty calls on 3x3 arrays, each
costing more than its arithmetic; here it is one call.  The arithmetic is filterpy's
``ExtendedKalmanFilter.update`` (Joseph form) written out, with S inverted by its
adjugate; tests/test_master.py checks it against filterpy's own update to 1e-12.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

try:
    if os.environ.get("HIL_NO_JIT"):
        raise ImportError("HIL_NO_JIT is set")
    from numba import njit
except ImportError:  # pragma: no cover - numba is a dependency; this is the escape hatch
    def njit(*_args, **_kwargs):  # type: ignore[no-redef]  # noqa: ANN002, ANN003, ANN201
        return lambda fn: fn


@njit(cache=True)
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


@njit(cache=True)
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


def warm_up() -> None:
    """Load both kernels now (numba's cache, or a compilation the first time), with the
    argument types of the real calls: not in the first control cycle."""
    eye = np.eye(3)
    motion(np.zeros(3), 0.0, 0.0, 0.2, 0.02, 1e-6, eye)
    joseph_identity(np.zeros(3), eye, np.zeros(3), eye)


_defer = False
_compiling: int | None = None  # the background compiler's pid (-1: could not start one)


def defer_compilation() -> None:
    """For a program that must drive soon after it starts (``hil master``): when the kernels
    are not in numba's cache yet (a fresh checkout, a new install), ``kernels()`` hands out
    their plain Python versions (the same results to the bit, tested) and compiles the
    cache in a background process for the next start, instead of holding the first
    driving command up by the compilation (1.6-1.75 s here; a cached load is 0.22 s).
    Process-wide: set by the command-line layer only."""
    global _defer
    _defer = True


def kernels() -> tuple[Callable[..., tuple], Callable[..., tuple]]:
    """(motion, joseph_identity), compiled and loaded now, or (deferred, not cached yet)
    their Python versions."""
    if not hasattr(motion, "py_func"):  # HIL_NO_JIT, or no numba: plain functions already
        return motion, joseph_identity
    if _defer and not all(_cached(k) for k in (motion, joseph_identity)):
        _compile_elsewhere()
        return motion.py_func, joseph_identity.py_func  # type: ignore[attr-defined]
    warm_up()
    return motion, joseph_identity


def _cached(kernel: Any) -> bool:
    """numba's cache index for ``kernel`` exists (numba's own locator chose where: beside
    the source, or the user's cache folder where the package folder is read-only)."""
    try:
        return os.path.exists(kernel._cache._cache_file._index_path)
    except AttributeError:  # numba's private layout changed: load (or compile) now
        return True


def _compile_elsewhere() -> None:
    """Spawn ``python -c 'warm_up()'`` off real-time priority before it runs a single
    instruction (``posix_spawn``'s ``scheduler``: SCHED_OTHER; it refuses SCHED_IDLE), and
    at SCHED_IDLE from its first line: it runs only when nothing else wants the CPU.  A
    child forked from a SCHED_FIFO master inherits SCHED_FIFO, which ``os.nice`` does not
    change: the compilation then ran at real-time priority for 2 s and split the rig's
    replies on the wire (a tap test failed 6 runs of 6 on a fresh checkout)."""
    global _compiling
    if _compiling is not None:
        return
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
    devnull = os.open(os.devnull, os.O_RDWR)
    try:
        _compiling = os.posix_spawn(
            sys.executable, [sys.executable, "-c", "import os; os.sched_setscheduler(0, "
                             "os.SCHED_IDLE, os.sched_param(0)); import master.kernels as k; "
                             "k.warm_up()"],
            {**os.environ, "PYTHONPATH": path},
            file_actions=[(os.POSIX_SPAWN_DUP2, devnull, fd) for fd in (0, 1, 2)],
            setsid=True, scheduler=(os.SCHED_OTHER, os.sched_param(0)))
    except OSError:  # cannot spawn: the next start compiles, in the foreground
        _compiling = -1
    finally:
        os.close(devnull)


def wait_for_compilation(timeout_s: float) -> bool:
    """Wait for the background compilation, if one was started; True when it is done."""
    if _compiling is None or _compiling < 0:
        return True
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        pid, _ = os.waitpid(_compiling, os.WNOHANG)
        if pid:
            return True
        time.sleep(0.05)
    return False
