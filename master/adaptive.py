"""Li & Zhang: virtual line-path tracking with an adaptive fuzzy approximator.

The controlled point C sits ``L`` ahead of the wheel-axis centre P::

    x_C' = v cos a - L w sin a,   y_C' = v sin a + L w cos a,   a' = w

For the virtual line y = a_l x + b_l (or x = x_d when vertical) the tracking
error z = y_C - a_l x_C - b_l obeys z' = f + g w with

    f = (sin a - a_l cos a) v        g = (cos a + a_l sin a) L
    (vertical: f = v cos a, g = -L sin a, z = x_C - x_d)

Nominal law (``adaptive=False``): w = (-f - k z) / g, exact for a known speed.
An unknown speed deviation delta adds s(a) delta to f, s(a) = sin a - a_l cos a
(or cos a).  Adaptive law (ours, the standard Wang design the paper cites, its
eqs. 15-18 being garbled): the unknown part is approximated as
f_hat = theta^T xi(e_a), xi normalised Gaussian sets over the heading error
e_a, adapted by theta' = gamma z xi (the sign that makes V = z^2/2 +
|theta_err|^2/(2 gamma) decrease for z' = f + g w as written here), projected
onto |theta| <= M; w = (-f - f_hat - k z) / g, plus the supervisory term
u_s = -sgn(z) (|f_hat| + f_U) / g (the paper's eq. 17: divided by g itself, so
that its sign follows g's) while V > V_bar, V = z^2 / 2 being the part of the
Lyapunov function one can measure (the rest holds the unknown optimal
parameters).  One deviation from the paper, on purpose: f_hat approximates
only the unknown part s(a) delta, the known nominal f is kept (the paper lets
the fuzzy system approximate the whole f, which on y = 100 x spans +/- 100 v and
would need a projection bound M a hundred times larger to be representable).
When the target is not ahead (more than 90 degrees off), the robot turns on the
spot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from protocols import fp
from protocols.numeric import wrap_pi


@dataclass
class Line:
    """A virtual line through (x0, y0) toward the target D (xd, yd)."""

    x0: float
    y0: float
    xd: float
    yd: float
    vertical: bool = False
    a_l: float = 0.0
    b_l: float = 0.0

    @classmethod
    def through(cls, x0: float, y0: float, xd: float, yd: float) -> Line:
        if abs(xd - x0) < 1e-9:
            return cls(x0, y0, xd, yd, vertical=True)
        a_l = (yd - y0) / (xd - x0)
        return cls(x0, y0, xd, yd, a_l=a_l, b_l=y0 - a_l * x0)

    def z(self, x: float, y: float) -> float:
        return x - self.xd if self.vertical else y - self.a_l * x - self.b_l

    def distance(self, x: float, y: float) -> float:
        """Perpendicular distance (m) of (x, y) from the line."""
        if self.vertical:
            return abs(x - self.xd)
        return abs(self.z(x, y)) / math.sqrt(1 + self.a_l ** 2)

    @property
    def direction(self) -> float:
        return math.atan2(self.yd - self.y0, self.xd - self.x0)

    def fg(self, a: float, v: float, L: float) -> tuple[float, float, float]:
        """f, g and s(a) = df/dv."""
        if self.vertical:
            s = math.cos(a)
            return s * v, -L * math.sin(a), s
        s = math.sin(a) - self.a_l * math.cos(a)
        return s * v, (math.cos(a) + self.a_l * math.sin(a)) * L, s


@dataclass
class AdaptiveLineTracker:
    L: float = 0.15
    v: float = 0.10
    k: float = 0.6
    gamma: float = 0.05
    adaptive: bool = True
    M: float = 1.0  # projection bound on |theta|
    delta_max: float = 0.01  # the f_U bound comes from it
    V_bar: float = 0.125  # supervisory term active while z^2 / 2 exceeds it
    w_max: float = 1.5  # rad/s
    centres_deg: tuple[float, ...] = (-90, -60, -30, 0, 30, 60, 90)
    sigma_deg: float = 20.0
    theta: np.ndarray = field(default_factory=lambda: np.zeros(7))
    line: Line | None = None

    def start(self, x: float, y: float, a: float, target: tuple[float, float],
              line: tuple[float, float, float, float] | None = None) -> None:
        """The first virtual line: ``line`` (x0, y0, x1, y1) when the task names one (the
        paper's y = 100 x), else from where C stands to the target."""
        if line is not None:
            self.line = Line.through(*line)
        else:
            xc, yc = x + self.L * math.cos(a), y + self.L * math.sin(a)
            self.line = Line.through(xc, yc, *target)
        self.theta = np.zeros(len(self.centres_deg))

    def retarget(self, x: float, y: float, a: float, target: tuple[float, float]) -> None:
        """A new virtual line from where C is now (obstacle avoidance)."""
        xc, yc = x + self.L * math.cos(a), y + self.L * math.sin(a)
        self.line = Line.through(xc, yc, *target)

    def xi(self, e_a: float) -> np.ndarray:
        c = np.radians(self.centres_deg)
        mu = fp.exp(-0.5 * ((e_a - c) / math.radians(self.sigma_deg)) ** 2)
        return mu / mu.sum()

    def step(self, x: float, y: float, a: float, dt: float) -> tuple[float, float, float]:
        """(v, w, z) for the pose of P; ``dt`` for the adaptation."""
        assert self.line is not None
        ln = self.line
        xc, yc = x + self.L * math.cos(a), y + self.L * math.sin(a)
        to_target = math.atan2(ln.yd - yc, ln.xd - xc)
        if abs(wrap_pi(to_target - a)) > math.pi / 2:  # target not ahead: turn on the spot
            return 0.0, math.copysign(self.w_max * 0.5, wrap_pi(to_target - a)), ln.z(xc, yc)
        z = ln.z(xc, yc)
        f, g, s = ln.fg(a, self.v, self.L)
        if abs(g) < 1e-6:
            g = math.copysign(1e-6, g or 1.0)
        f_hat = 0.0
        if self.adaptive:
            xi = self.xi(wrap_pi(a - ln.direction))
            f_hat = float(self.theta @ xi)
            self.theta = self.theta + self.gamma * z * xi * dt
            norm = float(np.linalg.norm(self.theta))
            if norm > self.M:
                self.theta *= self.M / norm
        w = (-f - f_hat - self.k * z) / g
        if self.adaptive and 0.5 * z * z > self.V_bar:
            f_u = abs(s) * self.delta_max
            w += -math.copysign(1.0, z) * (abs(f_hat) + f_u) / g
        w = max(-self.w_max, min(self.w_max, w))
        return self.v, w, z
