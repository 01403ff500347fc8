"""Odometry (Choomuang eq. 12) and the paper's EKF (eqs. 13-22) on filterpy.

State x = (x, y, theta); input u = (dR, dL), the wheel increments in metres.
Prediction x- = f(x, u), P- = A P A^T + B Gamma B^T + Q; correction with
z = (x, y, theta) from the position sensor and the compass, H = I (or the
rows of whichever measurements are valid), the heading innovation wrapped to
(-pi, pi].

Before the correction each measurement is gated on its innovation (``gate``):
the position (2 degrees of freedom) and the heading (1) separately, by the
normalised innovation squared nu^T S^-1 nu, S = H P- H^T + R, against the
chi-square quantile at 0.999 (13.82 and 10.83).  A good sensor fails it once
in a thousand cycles; a corrupt value that the plausibility gates let through
fails it.  A measurement gated ``GATE_REOPEN`` cycles in a row (0.5 s) is
taken all the same: then it is the estimate that went wrong, and a filter that
refused its sensors for ever would never come back.

R comes from the sensors' specifications (``SensorSpecs``), not from tuning.  The
compass's heading: its resolution's quantisation plus its stated accuracy.  The
position sensor's X and Y: its count's quantisation, plus an error that grows with
the path it has counted since its zero, its scale accuracy and (board II turns the
body-frame counts into world X and Y with the compass) the compass's accuracy times
that path.  So R for the position grows with the distance driven: about 0.02 mm at the
start, 27 mm after a metre.  The filter takes these errors for white, which they are
not (a scale error and a compass residual are nearly constant over a second); their
states would not help, being unobservable against an odometry that has its own scale
and no absolute heading (docs/controllers.md, "R from the specifications").
"""

# ruff: noqa: N803, N806  (textbook names: x, P, F, Q, R, H)
from __future__ import annotations

import math

import numpy as np

from protocols.numeric import wrap_pi

from .filterpy_ekf import ExtendedKalmanFilter
from .kernels import kernels
from .sensors import SensorSpecs

#: chi-square quantiles at 0.999: 2 degrees of freedom (position), 1 (heading)
GATE_CHI2_POS = 13.816
GATE_CHI2_HDG = 10.828
GATE_REOPEN = 25  # consecutive gated cycles (0.5 s at 20 ms) before a measurement is taken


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
        x, y, th = self.x.tolist()
        dD = (dR + dL) / 2
        dth = (dR - dL) / self.b
        phi = th + dth / 2
        self.x = np.array([x + dD * math.cos(phi), y + dD * math.sin(phi), wrap_pi(th + dth)])


class PaperEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the paper's motion model, Jacobians and input covariance."""

    def __init__(self, x0: float, y0: float, th0: float, track_m: float, *,
                 k_wheel: float = 0.02,  # not ICD: a 2 % wheel error
                 count_m: float = 0.00145,
                 q: tuple[float, float, float] = (1e-7, 1e-7, 1e-6),
                 specs: SensorSpecs | None = None) -> None:
        super().__init__(dim_x=3, dim_z=3, dim_u=2)
        self.b = track_m
        self.x = np.array([x0, y0, th0], dtype=float)
        self.P = np.diag([1e-4, 1e-4, math.radians(2) ** 2])
        self.Q_sys = np.diag(q)
        self.k_wheel = k_wheel  # wheel increment sd per metre travelled (slip, diameter)
        self.count_var = count_m ** 2 / 12  # encoder quantisation
        self.specs = specs or SensorSpecs()
        #: the path the position sensor has counted since its zero or its re-anchoring (m)
        self.sensor_path_m = 0.0
        self._anchor_var = 0.0
        self._r_heading = self.specs.heading_variance()
        self.R_full = np.diag([0.0, 0.0, self._r_heading])
        self._set_position_r()
        self._x_pred = self.x.copy()  # f(x, u), for predict_x
        self._by_rows: dict[tuple[int, ...], tuple] = {}  # H, h(x), residual per row set
        self.gated = {"position": 0, "heading": 0, "reopened": 0}
        self._gated_run = {"position": 0, "heading": 0}
        self._motion, self._joseph = kernels()

    def _set_position_r(self) -> None:
        r = self.specs.position_variance(self.sensor_path_m, self._anchor_var)
        self.R_full[0, 0] = self.R_full[1, 1] = self._r_position = r

    def reanchor(self) -> None:
        """The position sensor's reading is re-anchored on the estimate (after POS_LOST):
        its error from then on starts from the estimate's, and its path from zero."""
        self._anchor_var = float(self.P[0, 0] + self.P[1, 1]) / 2
        self.sensor_path_m = 0.0
        self._set_position_r()

    def gate(self, x_m: float | None, y_m: float | None, theta_rad: float | None
             ) -> tuple[float | None, float | None, float | None]:
        """The measurements that pass the innovation gate (the others None), counted in
        ``gated``; call after the prediction, before ``correct``."""
        (p00, p01, p02), (_, p11, _), (_, _, p22) = self.P.tolist()
        x0, x1, x2 = self.x.tolist()
        rxy, rth = self._r_position, self._r_heading  # R is diagonal
        if x_m is not None and y_m is not None:
            a, b = x_m - x0, y_m - x1
            s00, s01, s11 = p00 + rxy, p01, p11 + rxy
            det = s00 * s11 - s01 * s01
            d2 = (a * a * s11 - 2 * a * b * s01 + b * b * s00) / det
            if self._refused("position", d2 > GATE_CHI2_POS):
                x_m = y_m = None
        if theta_rad is not None:
            nu = wrap_pi(theta_rad - x2)
            if self._refused("heading", nu * nu / (p22 + rth) > GATE_CHI2_HDG):
                theta_rad = None
        return x_m, y_m, theta_rad

    def _refused(self, what: str, outside: bool) -> bool:
        if not outside:
            self._gated_run[what] = 0
            return False
        self._gated_run[what] += 1
        if self._gated_run[what] >= GATE_REOPEN:
            self._gated_run[what] = 0
            self.gated["reopened"] += 1
            return False
        self.gated[what] += 1
        return True

    def predict_x(self, u: np.ndarray | int = 0) -> None:  # type: ignore[override]
        self.x = self._x_pred

    def predict_wheels(self, dR: float, dL: float) -> None:
        """filterpy's ``predict`` with x- = f(x, u), F = A and Q = B Gamma B^T + Q_sys
        (eqs. 13-16), the three computed by one compiled call (``kernels.motion``: ``f``
        and ``jacobians`` written out; checked against them in tests/test_master.py)."""
        self._x_pred, self.F, self.Q = self._motion(self.x, float(dR), float(dL), self.b,
                                                    self.k_wheel, self.count_var, self.Q_sys)
        self.predict()
        self.x[2] = wrap_pi(self.x[2])
        if dR or dL:  # the position sensor counted this path too: its R grows
            self.sensor_path_m += abs(dR + dL) / 2
            self._set_position_r()

    def correct(self, x_m: float | None, y_m: float | None, theta_rad: float | None) -> None:
        """Update with whichever measurements are valid (None: skipped, not fed in)."""
        vals = (x_m, y_m, theta_rad)
        if x_m is not None and y_m is not None and theta_rad is not None:
            rows: tuple[int, ...] = (0, 1, 2)  # the usual case
            z = np.array(vals, dtype=float)
        else:
            rows = tuple(i for i, v in enumerate(vals) if v is not None)
            if not rows:
                return
            z = np.array([vals[i] for i in rows], dtype=float)
        cached = self._by_rows.get(rows)
        if cached is None:
            cached = self._by_rows[rows] = self._measurement_model(rows)
        self.update_rows(z, rows, cached)
        self.x[2] = wrap_pi(self.x[2])

    def update_rows(self, z: np.ndarray, rows: tuple[int, ...], model: tuple) -> None:
        """filterpy's ``ExtendedKalmanFilter.update`` (the Joseph form, and the attributes
        it sets) for H = the ``rows`` of I: P H^T is P's columns, H P H^T its block.
        Checked against filterpy's own update to 1e-12 (tests/test_master.py).  It skips
        what the general update pays for nothing here: scipy's checked inverse of S
        (numpy's instead), the products with H, the deep copy of z; with every
        measurement valid (H = I) it is one compiled call (``kernels.joseph_identity``).
        Measured with ``correct``: 26 -> 5 us a call with all three measurements, 29 ->
        24 us with two."""
        _, _, residual = model
        P = self.P
        if len(rows) == 3:  # H = I, the usual case: one compiled call
            R = self.R_full
            self.x, self.P, self.S, self.SI, self.K, self.y = self._joseph(self.x, P, z, R)
        else:
            idx = list(rows)
            R = self.R_full[np.ix_(idx, idx)]
            PHT = P[:, idx]
            self.S = PHT[idx] + R
            self.SI = np.linalg.inv(self.S)
            K = self.K = PHT @ self.SI
            self.y = residual(z, self.x[idx])
            I_KH = self._I.copy()
            I_KH[:, idx] -= K
            self.x = self.x + K @ self.y
            self.P = I_KH @ P @ I_KH.T + K @ R @ K.T
        self._log_likelihood = self._likelihood = self._mahalanobis = None
        self.z = z.copy()
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()

    def _measurement_model(self, rows: tuple[int, ...]) -> tuple:
        """H (the rows of I), h(x) and the residual for one set of valid measurements;
        built once per set (three at most matter: all, no heading, no position).  R is
        not among them: the position's grows with the path (``R_full``)."""
        H = np.eye(3)[list(rows)]
        heading = rows.index(2) if 2 in rows else None

        def residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            y = a - b
            if heading is not None:
                y[heading] = wrap_pi(y[heading])
            return y

        return (lambda _x: H), (lambda x: H @ x), residual
