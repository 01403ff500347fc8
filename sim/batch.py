"""N robots stepped together (Monte Carlo): motors, error models, kinematics, encoders.

The same pure functions as :class:`sim.Simulator` (``lag``, ``arcs``,
``running``) run over a leading robot axis, and robot i draws its slip from
the same seeded stream a single ``Simulator`` with seed ``seeds[i]`` uses, so
batch and single runs agree step for step.  Sensors other than the encoders
are not simulated in batch, nor obstacles, nor the slip that grows with acceleration and turn rate
(``slip_per_accel_s2_m``, ``slip_per_turn_s_rad``): a scenario that sets them is refused,
since a batch that ignored them would not be that scenario's robot.
"""

from __future__ import annotations

import math

import numpy as np

from protocols import fp, icd
from protocols.errors import ConfigError

from .kinematics import StepNoise, arcs, lag, running
from .scenario import Scenario


class BatchSim:
    def __init__(self, scenario: Scenario, seeds: list[int]) -> None:
        cfg = scenario.data
        r, e = cfg["robot"], cfg["errors"]
        if e["delta_where"] != "ground":
            raise ConfigError("the batch simulator models delta in the ground travel only",
                              source=scenario.source, key="errors.delta_where")
        for k in ("slip_per_accel_s2_m", "slip_per_turn_s_rad"):
            if e[k]:
                raise ConfigError(f"the batch simulator does not model errors.{k} (set it "
                                  "to 0 for a batch run, or run sim.Simulator)",
                                  source=scenario.source, key=f"errors.{k}")
        if cfg["obstacles"]:
            raise ConfigError("the batch simulator has no obstacles (no contact, no ray): "
                              "drop them for a batch run (obstacles = []), or run "
                              "sim.Simulator", source=scenario.source, key="obstacles")
        for side in ("left", "right"):
            for k, v in r[side].items():
                if v is not None:
                    raise ConfigError("the batch simulator takes one motor for both wheels "
                                      f"(drop robot.{side}.{k}, or run sim.Simulator)",
                                      source=scenario.source, key=f"robot.{side}.{k}")
        self.n = len(seeds)
        self.dt = r["step_s"]
        self.cfg, self.err = r, e
        self.v_max = r["top_speed_m_s"]
        self.track = np.full(self.n, r["track_m"] * (1 + e["track_width"]))
        self.scale = np.tile([1 + e["wheel_diameter_left"], 1 + e["wheel_diameter_right"]],
                             (self.n, 1))
        self.wheel_circ = math.pi * r["wheel_diameter_m"]
        x0, y0, th0 = scenario.start
        self.x = np.full(self.n, x0)
        self.y = np.full(self.n, y0)
        self.th = np.full(self.n, th0)
        self.w = np.zeros((self.n, 2))
        self.phi = np.zeros((self.n, 2))
        self.k = 0
        self._anchor_k = 0
        self._anchor_w = self.w.copy()
        self._tgt = np.zeros((self.n, 2))
        self._tau = np.full((self.n, 2), r["coast_tau_s"])
        self._slip: list[tuple[StepNoise, StepNoise]] = []
        self._phase = np.zeros(self.n)
        for i, s in enumerate(seeds):
            kids = np.random.SeedSequence(s).spawn(12)
            self._slip.append((StepNoise(np.random.default_rng(kids[0])),
                               StepNoise(np.random.default_rng(kids[1]))))
            self._phase[i] = np.random.default_rng(kids[10]).uniform(0, 2 * np.pi)

    def set_targets(self, target_m_s: np.ndarray, tau_s: np.ndarray) -> None:
        """New wheel targets (N, 2) and time constants (N, 2) from the next step on."""
        self._tgt = np.asarray(target_m_s, dtype=float).reshape(self.n, 2)
        self._tau = np.asarray(tau_s, dtype=float).reshape(self.n, 2)
        self._anchor_k = self.k
        self._anchor_w = self.w.copy()

    def step(self, n_steps: int) -> None:
        k0, end = self.k, self.k + n_steps
        j = np.arange(k0 + 1 - self._anchor_k, end + 1 - self._anchor_k, dtype=float)
        w, travel = lag(self._anchor_w, self._tgt, self._tau, self.dt, j,
                        self.cfg["stiction_m_s"])  # (N, 2, K)
        sig = self.err["slip_sigma"]
        g = travel * self.scale[..., None]
        if sig > 0:
            slip = np.stack([np.stack([a.get(k0, end), b.get(k0, end)]) for a, b in self._slip])
            g = travel * self.scale[..., None] * (1.0 - np.clip(np.abs(slip) * sig, 0.0, 1.0))
        dmax = self.err["delta_max_m_s"]
        if dmax > 0:
            tk = np.arange(k0 + 1, end + 1) * self.dt
            delta = dmax * fp.sin(2 * np.pi * tk[None, :] / self.err["delta_period_s"]
                                  + self._phase[:, None])
            g = g + (delta * self.dt)[:, None, :]
        xs, ys, ths = arcs(self.x, self.y, self.th, g[:, 0], g[:, 1], self.track)
        self.phi = np.stack([running(self.phi[:, 0], travel[:, 0])[:, -1],
                             running(self.phi[:, 1], travel[:, 1])[:, -1]], axis=1)
        self.x, self.y, self.th = xs[:, -1], ys[:, -1], ths[:, -1]
        self.w = w[..., -1]
        self.k = end

    def encoder_counts(self, counts_per_rev: int = icd.COUNTS_PER_REV) -> np.ndarray:
        per = self.wheel_circ / counts_per_rev
        return np.floor(self.phi / per + 1e-9).astype(int)
