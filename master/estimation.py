"""Odometry (Choomuang eq. 12) and the paper's EKF (eqs. 13-22) on filterpy.

State x = (x, y, theta); input u = (dR, dL), the wheel increments in metres.
Prediction x- = f(x, u), P- = A P A^T + B Gamma B^T + Q; correction with
z = (x, y, theta) from the position sensor and the compass, H = I (or the
rows of whichever measurements are valid), the heading innovation wrapped to
(-pi, pi].
"""

# ruff: noqa: N803, N806  (textbook names: x, P, F, Q, R, H)
from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def f(x: np.ndarray, u: np.ndarray, b: float) -> np.ndarray:
    dR, dL = u
    dD = (dR + dL) / 2
    dth = (dR - dL) / b
    phi = x[2] + dth / 2
    return np.array([x[0] + dD * math.cos(phi), x[1] + dD * math.sin(phi), x[2] + dth])


def jacobians(x: np.ndarray, u: np.ndarray, b: float) -> tuple[np.ndarray, np.ndarray]:
    """A = df/dx and B = df/du (columns d/d dR, d/d dL), from eq. 12."""
    dR, dL = u
    dD = (dR + dL) / 2
    phi = x[2] + (dR - dL) / (2 * b)
    s, c = math.sin(phi), math.cos(phi)
    A = np.array([[1.0, 0.0, -dD * s], [0.0, 1.0, dD * c], [0.0, 0.0, 1.0]])
    B = np.array([[c / 2 - dD * s / (2 * b), c / 2 + dD * s / (2 * b)],
                  [s / 2 + dD * c / (2 * b), s / 2 - dD * c / (2 * b)],
                  [1 / b, -1 / b]])
    return A, B


class Odometry:
    """Dead reckoning from the wheel increments alone (the paper's "FLC" estimate)."""

    def __init__(self, x0: float, y0: float, th0: float, track_m: float) -> None:
        self.x = np.array([x0, y0, th0], dtype=float)
        self.b = track_m

    def step(self, dR: float, dL: float) -> None:
        # eq. 12 in plain floats: a 3-vector does not pay numpy's per-call overhead
        x, y, th = float(self.x[0]), float(self.x[1]), float(self.x[2])
        dD = (dR + dL) / 2
        dth = (dR - dL) / self.b
        phi = th + dth / 2
        self.x = np.array([x + dD * math.cos(phi), y + dD * math.sin(phi), wrap(th + dth)])


class PaperEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the paper's motion model, Jacobians and input covariance."""

    def __init__(self, x0: float, y0: float, th0: float, track_m: float, *,
                 k_wheel: float = 0.02, count_m: float = 0.00145,
                 q: tuple[float, float, float] = (1e-7, 1e-7, 1e-6),
                 sigma_xy_m: float = 0.005, sigma_theta_rad: float = math.radians(0.5)) -> None:
        super().__init__(dim_x=3, dim_z=3, dim_u=2)
        self.b = track_m
        self.x = np.array([x0, y0, th0], dtype=float)
        self.P = np.diag([1e-4, 1e-4, math.radians(2) ** 2])
        self.Q_sys = np.diag(q)
        self.k_wheel = k_wheel  # wheel increment sd per metre travelled (slip, diameter)
        self.count_var = count_m ** 2 / 12  # encoder quantisation
        self.R_full = np.diag([sigma_xy_m ** 2, sigma_xy_m ** 2, sigma_theta_rad ** 2])
        self._u = np.zeros(2)
        self._by_rows: dict[tuple[int, ...], tuple] = {}  # H, R, Hx, residual per row set

    def predict_x(self, u: np.ndarray | int = 0) -> None:  # type: ignore[override]
        self.x = f(self.x, self._u, self.b)

    def predict_wheels(self, dR: float, dL: float) -> None:
        u = np.array([dR, dL])
        self._u = u
        A, B = jacobians(self.x, u, self.b)
        Gamma = np.diag([(self.k_wheel * abs(dR)) ** 2 + self.count_var,
                         (self.k_wheel * abs(dL)) ** 2 + self.count_var])
        self.F = A
        self.Q = B @ Gamma @ B.T + self.Q_sys
        self.predict()
        self.x[2] = wrap(self.x[2])

    def correct(self, x_m: float | None, y_m: float | None, theta_rad: float | None) -> None:
        """Update with whichever measurements are valid (None: skipped, not fed in)."""
        vals = (x_m, y_m, theta_rad)
        rows = tuple(i for i, v in enumerate(vals) if v is not None)
        if not rows:
            return
        z = np.array([vals[i] for i in rows], dtype=float)
        cached = self._by_rows.get(rows)
        if cached is None:
            cached = self._by_rows[rows] = self._measurement_model(rows)
        H_of, Hx, R, residual = cached
        self.update(z, H_of, Hx, R=R, residual=residual)
        self.x[2] = wrap(self.x[2])

    def _measurement_model(self, rows: tuple[int, ...]) -> tuple:
        """H (the rows of I), R, h(x) and the residual for one set of valid measurements;
        built once per set (three at most matter: all, no heading, no position)."""
        H = np.eye(3)[list(rows)]
        R = self.R_full[np.ix_(rows, rows)]
        heading = rows.index(2) if 2 in rows else None

        def residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            y = a - b
            if heading is not None:
                y[heading] = wrap(y[heading])
            return y

        return (lambda _x: H), (lambda x: H @ x), R, residual
