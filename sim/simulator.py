"""The world simulator: one robot, its motors, error models, sensors and the world.

Time is a fixed grid of ``step_s`` (default 1 ms).  An input given at time t
takes effect from the first grid point at or after t; a reading at time t is
the state at the last grid point at or before t.  ``advance_to(t)`` computes
lazily, one constant-input segment at a time (see ``sim.kinematics``), and
every random draw is indexed by step or sample number, so the trajectory is
bit-identical for the same scenario, seed and inputs however the caller
splits its queries.

Frames: world x east, y north, theta counter-clockwise from +x; robot frame x
forward, y left.  Wheel speeds are surface speeds, + drives the robot forward
(the board I emulator maps the ICD's mirrored left motor onto this).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from protocols import fp, icd
from protocols.numeric import wrap_mod, wrap_pi

from .geometry import World
from .kinematics import StepNoise, arcs, lag, running
from .scenario import Scenario

IR_BEARINGS_DEG = (75.0, 45.0, 15.0, -15.0, -45.0, -75.0, 150.0, 180.0, -150.0)




@dataclass(slots=True)
class CollisionEvent:
    """One contact of the body with an obstacle: from the step it first touched (within
    ``kernel.TOUCH_M``) to the first step it was clear again (``end_s``; None while it
    still touches).  ``push_m``: the deepest the body's edge went into the surface, zero
    by construction (``kernel.resolve``) to rounding.  ``slip_*_m``: each wheel's travel
    over the floor that did not move the body, over the contact."""

    t_s: float
    x_m: float
    y_m: float
    obstacle: str
    end_s: float | None = None
    push_m: float = 0.0
    slip_left_m: float = 0.0
    slip_right_m: float = 0.0
    #: what the master saw and chose before it, where the harness can say (closed loops)
    note: str = ""

    def __repr__(self) -> str:
        end = "the end" if self.end_s is None else f"{self.end_s:.2f} s"
        return (f"<contact with {self.obstacle} at ({self.x_m:.3f}, {self.y_m:.3f}) from "
                f"{self.t_s:.2f} s to {end}{'; ' + self.note if self.note else ''}>")

    def as_dict(self) -> dict[str, object]:
        return {"obstacle": self.obstacle, "start_s": round(self.t_s, 4),
                "end_s": None if self.end_s is None else round(self.end_s, 4),
                "x_m": round(self.x_m, 4), "y_m": round(self.y_m, 4),
                "push_m": self.push_m, "slip_left_m": round(self.slip_left_m, 5),
                "slip_right_m": round(self.slip_right_m, 5),
                **({"note": self.note} if self.note else {})}


@dataclass(frozen=True, slots=True)
class WheelInput:
    target_m_s: float = 0.0
    mode: str = "coast"  # drive | coast | brake


@dataclass
class _Readings:
    compass_deg: float = 0.0  # heading CW from north, quantised, last good value
    compass_invalid: bool = False
    stereo: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    stereo_t: float = -1.0
    sonar: np.ndarray = field(default_factory=lambda: np.zeros(8))
    sonar_t: float = -1.0
    ir: np.ndarray = field(default_factory=lambda: np.zeros(9))
    ir_t: float = -1.0
    gyro_rad_s: float = 0.0
    gyro_fault: bool = False


def _kernel():  # noqa: ANN202 - the module
    """sim.kernel, imported on first use: numba costs 0.2 s to import, 0.3 s to load."""
    global _KERNEL
    if _KERNEL is None:
        from . import kernel
        _KERNEL = kernel
    return _KERNEL


_KERNEL = None


class Simulator:
    def __init__(self, scenario: Scenario, seed: int | None = None,
                 log_every_steps: int = 10, engine: str = "numpy") -> None:
        """``engine``: how a constant-input segment is computed.  ``numpy`` evaluates the
        whole segment in array operations (fast for long segments: experiments, Monte
        Carlo, ``hil bench sim``); ``scalar`` steps in plain Python floats (fast for the
        few-millisecond segments between two board requests, where numpy's per-call cost
        dominates).  The two agree to rounding (1e-12 m over a run, the same counts; tested);
        each one alone is bit-identical however the caller splits its queries."""
        if engine not in ("numpy", "scalar"):
            raise ValueError(f"unknown simulator engine {engine!r}: numpy or scalar")
        self.engine = engine
        self.scenario = scenario
        cfg = scenario.data
        r, e, s = cfg["robot"], cfg["errors"], cfg["sensors"]
        self.cfg, self.err, self.sens = r, e, s
        self.seed = cfg["scenario"]["seed"] if seed is None else seed
        self.dt = r["step_s"]
        if self.dt > 0.001 + 1e-12:
            raise ValueError("the internal step must be at most 1 ms")
        self.radius = r["body_diameter_m"] / 2
        self.wheel_circ = math.pi * r["wheel_diameter_m"]
        self.track_true = r["track_m"] * (1 + e["track_width"])
        self.scale_l = 1 + e["wheel_diameter_left"]
        self.scale_r = 1 + e["wheel_diameter_right"]
        self.v_max = r["top_speed_m_s"]
        #: each wheel's motor (left, right): drive time constant, speed at full duty and
        #: deadband, the robot-wide values where the scenario gives none of its own
        self.motors = tuple(
            (r[side]["motor_tau_s"] or r["motor_tau_s"],
             r[side]["top_speed_m_s"] or r["top_speed_m_s"],
             r["deadband"] if r[side]["deadband"] is None else r[side]["deadband"])
            for side in ("left", "right"))
        self.world = World.build(cfg["obstacles"])
        self.patches = cfg["floor"]
        self.windows = [(w["sensor"], w["start_s"], w["start_s"] + w["duration_s"])
                        for w in cfg["faults"]]
        lost = [(a, b) for name, a, b in self.windows if name == "pos_lost"]
        self._lost_windows = (np.array([a for a, _ in lost], dtype=float),
                              np.array([b for _, b in lost], dtype=float))
        self.forced: dict[str, bool] = {"hdg_invalid": False, "pos_lost": False,
                                        "gyro_fault": False}
        ss = np.random.SeedSequence(self.seed)
        kids = ss.spawn(12)
        rng = [np.random.default_rng(k) for k in kids]
        self._slip_l, self._slip_r = StepNoise(rng[0]), StepNoise(rng[1])
        self._pos_nx, self._pos_ny = StepNoise(rng[2]), StepNoise(rng[3])
        self._pos_slip = StepNoise(rng[4], kind="uniform")
        self._compass_n = StepNoise(rng[5])
        self._gyro_n = StepNoise(rng[6])
        self._stereo_n, self._sonar_n, self._ir_n = (StepNoise(rng[7]), StepNoise(rng[8]),
                                                     StepNoise(rng[9]))
        fov = math.radians(s["stereo"]["fov_deg"])  # the camera's ray bearings, once
        self._stereo_rel = np.linspace(-fov / 2, fov / 2, s["stereo"]["rays"])
        self._stereo_cos, self._stereo_sin = fp.cos(self._stereo_rel), fp.sin(self._stereo_rel)
        self._sonar_b = np.radians(icd.SONAR_BEARINGS_DEG)
        self._ir_b = np.radians(IR_BEARINGS_DEG)
        self._delta_phase = float(rng[10].uniform(0, 2 * np.pi))
        #: delta in the ground travel (the kernels'); in the drive it enters set_wheels
        self._delta_ground = (self.err["delta_max_m_s"] if self.err["delta_where"] == "ground"
                              else 0.0)
        # state after step self.k
        x0, y0, th0 = scenario.start
        self.k = 0
        self.x, self.y, self.th = x0, y0, th0
        self.w = np.zeros(2)  # wheel surface speeds (left, right), m/s, + forward
        self.phi = np.zeros(2)  # nominal wheel rotation, metres of nominal surface
        self.pos_acc = np.zeros(2)  # the position sensor's two axes, body frame (m)
        # board II's converter (``_convert``): world displacement so far, in counts, and
        # the sensor's counts and the compass heading it last turned them with
        self._conv_world = [0.0, 0.0]
        self._conv_counts = (0, 0)
        self._conv_heading: float | None = None
        self._conv_started = False
        self._pfs = np.empty(0)  # the scalar engine's per-step sensor axes (reused)
        self._pls = np.empty(0)
        self._inputs = (WheelInput(), WheelInput())
        self._pending: list[tuple[int, WheelInput, WheelInput]] = []
        self._anchor_k = 0
        self._anchor_w = self.w.copy()
        self._anchor_slip = (0.0, 0.0)
        self._anchor_lost = False
        self._kernel_const: tuple | None = None  # the scalar engine's fixed arguments
        self._taus = {"drive": r["motor_tau_s"], "coast": r["coast_tau_s"],
                      "brake": r["brake_tau_s"]}
        self._kernel_anchor: tuple | None = None  # and those fixed since the anchor
        self.read = _Readings()
        self.collisions: list[CollisionEvent] = []
        self._touching: CollisionEvent | None = None  # the contact under way
        self._clear_budget = 0.0  # travel left before a contact is possible (m)
        self.friction = float(r["contact_friction"])
        # the world as the step loop reads it (its radius 0: no obstacles, nothing checked);
        # an obstacle the loop names is a circle's index, then the segments'
        w = self.world
        self._w_arrays = (np.ascontiguousarray(w.circles, dtype=float),
                          np.ascontiguousarray(w.segments, dtype=float),
                          0.0 if w.empty else float(self.radius))
        self._w_owner = [*w.circle_owner.tolist(), *w.segment_owner.tolist()]
        self._touch = np.empty(0, dtype=np.int64)  # the step loop's contact outputs
        self._gap = np.empty(0)
        self._slips = np.empty(0)
        self.log_every = log_every_steps
        self.truth: list[tuple[float, float, float, float]] = [(0.0, x0, y0, th0)]
        self.late_inputs = 0
        self.path_length_m = 0.0
        self._periods = {name: max(1, round(1.0 / (s[name]["rate_hz"] * self.dt)))
                         for name in ("compass", "stereo", "ir", "sonar", "gyro")}
        self._hist_len = self._periods["gyro"] + 2
        self._sampled = [(name, n) for name, n in self._periods.items()
                         if s[name]["enabled"]]  # the sensors switched on, with periods
        self._gyro_on = bool(s["gyro"]["enabled"])
        self._th_hist = [th0]
        self._th_hist_end = 0
        if engine == "scalar":
            _kernel().warm_up()  # not on the first segment a board waits for
        self._sample_all(0)

    # -- time ---------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.k * self.dt

    def step_at_or_after(self, t: float) -> int:
        return max(0, math.ceil(t / self.dt - 1e-9))

    def step_at_or_before(self, t: float) -> int:
        return max(0, math.floor(t / self.dt + 1e-9))

    # -- inputs -------------------------------------------------------------------
    def set_wheels(self, t: float, left: WheelInput, right: WheelInput) -> None:
        """New wheel inputs, in effect from the first step at or after t."""
        k = self.step_at_or_after(t)
        if k <= self.k:
            self.late_inputs += 1
            k = self.k + 1
        if self.err["delta_where"] == "drive":  # the servo's speed error: both wheels
            d = self.delta_at(k * self.dt)
            if left.mode == "drive" and left.target_m_s:
                left = WheelInput(left.target_m_s + d, "drive")
            if right.mode == "drive" and right.target_m_s:
                right = WheelInput(right.target_m_s + d, "drive")
        if self._pending and self._pending[-1][0] > k:  # out of order: keep them sorted
            self._pending.append((k, left, right))
            self._pending.sort(key=lambda p: p[0])
        else:
            self._pending.append((k, left, right))

    def delta_at(self, t: float) -> float:
        """The linear speed's deviation delta at t (m/s): its constant part and its slow
        sine (``errors.delta_*``)."""
        e = self.err
        return e["delta_mean_m_s"] + e["delta_max_m_s"] * math.sin(
            2 * math.pi * t / e["delta_period_s"] + self._delta_phase)

    def set_pwm(self, t: float, dir_left_fwd: bool, dir_right_fwd: bool, brake: bool,
                duty_left: int, duty_right: int) -> None:
        """Bridge inputs: duty 0-255 per side, direction as robot-forward flags."""
        self.set_wheels(t, self._bridge(0, dir_left_fwd, brake, duty_left),
                        self._bridge(1, dir_right_fwd, brake, duty_right))

    def _bridge(self, side: int, fwd: bool, brake: bool, duty: int) -> WheelInput:
        if brake:
            return WheelInput(0.0, "brake")
        frac = duty / 255.0
        _, v_max, db = self.motors[side]
        if frac <= db:
            return WheelInput(0.0, "coast")
        v = (frac - db) / (1.0 - db) * v_max
        return WheelInput(v if fwd else -v, "drive")

    def set_wheel_speeds(self, t: float, left_m_s: float, right_m_s: float) -> None:
        """Speed-controlled drive (the CAN platform's servo amplifiers)."""
        lim_l, lim_r = self.motors[0][1], self.motors[1][1]
        self.set_wheels(t, WheelInput(float(np.clip(left_m_s, -lim_l, lim_l)), "drive"),
                        WheelInput(float(np.clip(right_m_s, -lim_r, lim_r)), "drive"))

    def force(self, what: str, on: bool) -> None:
        """Force a sensor fault on or off now (fault injection): hdg_invalid, pos_lost,
        gyro_fault."""
        if what not in self.forced:
            raise ValueError(f"unknown sensor fault {what!r}")
        self.forced[what] = on

    # -- stepping -----------------------------------------------------------------
    def advance_to(self, t: float) -> None:
        self.advance_steps(self.step_at_or_before(t))

    def advance_steps(self, k_target: int) -> None:
        while self.k < k_target:
            if self._pending and self._pending[0][0] <= self.k + 1:
                # every input due by the next step; the latest given wins
                while self._pending and self._pending[0][0] <= self.k + 1:
                    _, left, right = self._pending.pop(0)
                self._inputs = (left, right)
                self._reanchor()
            end = k_target
            if self._pending:
                end = min(end, self._pending[0][0] - 1)
            if self.patches:
                block = 10
                nxt = (self.k // block + 1) * block
                if self.k % block == 0 and self._anchor_k != self.k:
                    self._reanchor()
                end = min(end, nxt)
            if end <= self.k:
                end = self.k + 1
            if self.engine == "scalar":
                self._segment_scalar(end)
            else:
                self._segment(end)

    def _reanchor(self) -> None:
        self._kernel_anchor = None
        self._anchor_k = self.k
        self._anchor_w = self.w.copy()
        if self.patches:
            self._anchor_slip = (self._patch_value("slip"), self._patch_value("slip"))
            self._anchor_lost = self._in_patch("pos_lost")
        else:  # no floor patches: nothing to look up
            self._anchor_slip, self._anchor_lost = (0.0, 0.0), False

    def _tau(self, inp: WheelInput, side: int) -> float:
        return self.motors[side][0] if inp.mode == "drive" else self._taus[inp.mode]

    def _segment(self, end: int) -> None:
        k0, dt = self.k, self.dt
        j = np.arange(k0 + 1 - self._anchor_k, end + 1 - self._anchor_k, dtype=float)
        steps = np.arange(k0 + 1, end + 1)
        tgt = np.array([self._inputs[0].target_m_s, self._inputs[1].target_m_s])
        tau = np.array([self._tau(self._inputs[0], 0), self._tau(self._inputs[1], 1)])
        w, travel = lag(self._anchor_w, tgt, tau, dt, j, self.cfg["stiction_m_s"])
        sig = self.err["slip_sigma"]
        slip_l = np.full(len(j), self._anchor_slip[0])
        slip_r = np.full(len(j), self._anchor_slip[1])
        if sig > 0:
            slip_l = slip_l + np.abs(self._slip_l.get(k0, end)) * sig
            slip_r = slip_r + np.abs(self._slip_r.get(k0, end)) * sig
        k_acc, k_turn = self.err["slip_per_accel_s2_m"], self.err["slip_per_turn_s_rad"]
        if k_acc > 0:  # the motor lag's acceleration, exact: d0 (a**j - a**(j-1)) / dt
            a = fp.exp(-dt / tau)[:, None]
            d0 = (self._anchor_w - tgt)[:, None]
            acc = np.abs(d0 * (fp.power(a, j) - fp.power(a, j - 1)) / dt)
            slip_l = slip_l + k_acc * acc[0]
            slip_r = slip_r + k_acc * acc[1]
        if k_turn > 0:
            turn = np.abs(w[1] - w[0]) / np.float64(self.track_true)
            slip_l = slip_l + k_turn * turn
            slip_r = slip_r + k_turn * turn
        g_l = travel[0] * self.scale_l * (1.0 - np.clip(slip_l, 0.0, 1.0))
        g_r = travel[1] * self.scale_r * (1.0 - np.clip(slip_r, 0.0, 1.0))
        dmax = self._delta_ground
        if dmax > 0:
            tk = steps * dt
            delta = dmax * fp.sin(2 * np.pi * tk / self.err["delta_period_s"] + self._delta_phase)
            g_l = g_l + delta * dt
            g_r = g_r + delta * dt
        xs, ys, ths = arcs(self.x, self.y, self.th, g_l, g_r, np.float64(self.track_true))
        dth = (g_r - g_l) / np.float64(self.track_true)
        # wheel rotation (encoders count rotation, not ground travel)
        phi_l = running(self.phi[0], travel[0])
        phi_r = running(self.phi[1], travel[1])
        dx = np.diff(np.concatenate([[self.x], xs]))
        dy = np.diff(np.concatenate([[self.y], ys]))
        hs = np.hypot(dx, dy)
        seg_path = float(hs.sum())
        if not self.world.empty:
            if self._clear_budget - seg_path <= _kernel().TOUCH_M:
                # the body may reach an obstacle: contact is step by step (each step's
                # motion depends on where the one before ended), in the step loop, whose
                # bits are this engine's wherever nothing is touched
                self._segment_scalar(end)
                return
            self._clear_budget -= seg_path
        self.path_length_m += seg_path
        ps = self.sens["position"]
        lost = self._window_mask("pos_lost", steps) | self._anchor_lost | self.forced["pos_lost"]
        pfs = pls = None
        if ps["enabled"]:
            # the sensor's two axes in the body frame: forward the chord, sideways the turn
            # at the sensor's offset; counts missed above its tracking speed
            chord = 0.5 * (g_l + g_r) * fp.sinc(dth / (2.0 * np.pi))
            gf, gl, v_track, off, _ = self._pos_params()
            sat = np.ones(len(j))
            if v_track > 0:
                fast = hs > v_track * dt
                sat = np.where(fast, v_track / np.where(fast, hs, 1.0) * dt, 1.0)
            miss = 1.0
            if ps["slip"] > 0:
                miss = 1 - ps["slip"] * self._pos_slip.get(k0, end)
            mf = chord * gf * sat * miss
            ml = dth * off * gl * sat * miss
            nz = ps["noise_m_per_sqrt_m"]
            if nz > 0:
                dist = np.sqrt(hs)
                mf = mf + nz * dist * self._pos_nx.get(k0, end)
                ml = ml + nz * dist * self._pos_ny.get(k0, end)
            mf = np.where(lost, 0.0, mf)
            ml = np.where(lost, 0.0, ml)
            pfs, pls = running(self.pos_acc[0], mf), running(self.pos_acc[1], ml)
            self.pos_acc = np.array([pfs[-1], pls[-1]])
        lost = np.asarray(lost)
        self._pos_lost_now = bool(lost[-1]) if lost.ndim else bool(lost)
        # truth log
        idx = np.nonzero(steps % self.log_every == 0)[0]
        if len(idx):
            self.truth.extend(zip((steps[idx] * dt).tolist(), xs[idx].tolist(),
                                  ys[idx].tolist(), ths[idx].tolist(), strict=True))
        # commit the state
        self.x, self.y, self.th = float(xs[-1]), float(ys[-1]), float(ths[-1])
        self.w = w[:, -1].copy()
        self.phi = np.array([phi_l[-1], phi_r[-1]])
        # sensors sampled on their own grids, from the per-step arrays
        self._sample_in(k0 + 1, end, xs, ys, ths, pfs, pls)
        self.k = end

    def _pos_params(self) -> tuple[float, float, float, float, bool]:
        """The position sensor's forward and sideways gains, tracking speed (0: none),
        offset ahead of the axle, and whether it is on."""
        ps = self.sens["position"]
        return (1 + ps["scale_error"] + ps["scale_error_fwd"],
                1 + ps["scale_error"] + ps["scale_error_lat"],
                float(ps["max_speed_m_s"]), float(ps["offset_m"]), bool(ps["enabled"]))

    def _segment_scalar(self, end: int) -> None:
        """``_segment`` step by step: the same formulas in the same order
        (``sim.kinematics``), for short segments, in ``sim.kernel.steps``."""
        kernel = _kernel()
        k0, dt = self.k, self.dt
        n = end - k0
        const = self._kernel_const
        if const is None:
            const = self._kernel_const = self._kernel_constants()
        anchor = self._kernel_anchor
        if anchor is None:
            anchor = self._kernel_anchor = self._kernel_anchor_params()
        sig, pos_on, pslip, nz = const[0], const[1], const[2], const[3]
        none = kernel.NO_NOISE
        ns_l = self._slip_l.get(k0, end) if sig > 0 else none
        ns_r = self._slip_r.get(k0, end) if sig > 0 else none
        nsl = self._pos_slip.get(k0, end) if pslip > 0 else none
        nx = self._pos_nx.get(k0, end) if nz > 0 else none
        ny = self._pos_ny.get(k0, end) if nz > 0 else none
        pax, pay = self.pos_acc.tolist()
        phl, phr = self.phi.tolist()
        xs, ys, ths = np.empty((3, n))
        if len(self._touch) < n:
            m = max(n, 64)
            self._touch, self._gap, self._slips = (np.empty(m, dtype=np.int64), np.empty(m),
                                                   np.empty(2 * m))
        if pos_on:
            if len(self._pfs) < n:
                self._pfs, self._pls = np.empty(max(n, 64)), np.empty(max(n, 64))
            pfs, pls = self._pfs, self._pls
        else:
            pfs = pls = kernel.NO_NOISE
        state = (float(self.x), float(self.y), float(self.th), phl, phr, pax, pay,
                 bool(self._anchor_lost or self.forced["pos_lost"]), self._clear_budget)
        (x, y, th, phl, phr, pax, pay, path, w_l, w_r, lost, budget) = kernel.steps(
            n, k0, k0 - self._anchor_k, dt, anchor, const[4:19],
            (ns_l, ns_r, nsl, nx, ny, *const[19:]), state, (*self._w_arrays, self.friction),
            (xs, ys, ths, pfs, pls, self._touch, self._gap, self._slips))
        self._clear_budget = budget
        log_every = self.log_every
        for i in range((-(k0 + 1)) % log_every, n, log_every):
            self.truth.append(((k0 + 1 + i) * dt, float(xs[i]), float(ys[i]), float(ths[i])))
        self.path_length_m += path
        # the state arrays are the simulator's own (readers copy them): written in place
        if pos_on:
            self.pos_acc[0], self.pos_acc[1] = pax, pay
        self._pos_lost_now = bool(lost)
        if self._w_arrays[2] > 0:
            self._contacts(k0, n, xs, ys)
        self.x, self.y, self.th = x, y, th
        self.w[0], self.w[1] = w_l, w_r
        self.phi[0], self.phi[1] = phl, phr
        self._sample_in(k0 + 1, end, xs, ys, ths, pfs[:n] if pos_on else None,
                        pls[:n] if pos_on else None)
        self.k = end

    def _contacts(self, k0: int, n: int, xs: np.ndarray, ys: np.ndarray) -> None:
        """The contacts of the step loop's last ``n`` steps (``touch``, ``gap``, ``slips``)."""
        touch = self._touch[:n]
        cur = self._touching
        # max() of the list, not numpy's any(): the segments are a few steps long, and
        # numpy's call is most of the check's cost there
        if cur is None and max(touch.tolist(), default=-1) < 0:
            return
        dt, names, owner = self.dt, self.world.names, self._w_owner
        for i in range(n):
            who = int(touch[i])
            if who >= 0:
                if cur is None:
                    cur = CollisionEvent(float((k0 + 1 + i) * dt), float(xs[i]), float(ys[i]),
                                         names[owner[who]])
                    self.collisions.append(cur)
                cur.push_m = max(cur.push_m, -float(self._gap[i]))
                cur.slip_left_m += float(self._slips[2 * i])
                cur.slip_right_m += float(self._slips[2 * i + 1])
            elif cur is not None:
                cur.end_s = float((k0 + 1 + i) * dt)
                cur = None
        self._touching = cur

    def _kernel_constants(self) -> tuple:
        """``kernel.steps``' ``run`` (items 4-18) and the sensor's lost windows (19, 20),
        behind four switches of the segment's own (slip sigma, position sensor on, its
        slip, its noise)."""
        err, ps = self.err, self.sens["position"]
        pos_on = bool(ps["enabled"])
        sig = float(err["slip_sigma"])
        pslip = float(ps["slip"]) if pos_on else 0.0
        nz = float(ps["noise_m_per_sqrt_m"]) if pos_on else 0.0
        dmax = float(self._delta_ground)
        gf, gl, v_track, off, _ = self._pos_params()
        return (sig, pos_on, pslip, nz,
                float(err["slip_per_accel_s2_m"]), float(err["slip_per_turn_s_rad"]),
                float(self.scale_l), float(self.scale_r), float(self.track_true), dmax,
                float(err["delta_period_s"]) if dmax > 0 else 1.0, float(self._delta_phase),
                pos_on, float(gf), float(gl), v_track, off, pslip, nz) + self._lost_windows

    def _kernel_anchor_params(self) -> tuple:
        """``kernel.steps``' arguments fixed from one anchor (new inputs) to the next."""
        dt = self.dt
        stiction = float(self.cfg["stiction_m_s"])
        (inp_l, inp_r), (w0_l, w0_r) = self._inputs, self._anchor_w.tolist()
        tg_l, tg_r = float(inp_l.target_m_s), float(inp_r.target_m_s)
        tau_l, tau_r = self._tau(inp_l, 0), self._tau(inp_r, 1)
        a_l, a_r = math.exp(-dt / tau_l), math.exp(-dt / tau_r)
        return (tg_l, tg_r, w0_l - tg_l, w0_r - tg_r, a_l, a_r,
                tau_l * (1.0 - a_l), tau_r * (1.0 - a_r),
                stiction > 0 and tg_l == 0.0, stiction > 0 and tg_r == 0.0, stiction,
                float(self.err["slip_sigma"]), float(self._anchor_slip[0]),
                float(self._anchor_slip[1]))

    # -- patches and windows ------------------------------------------------------------
    def _patch_hits(self, kind: str) -> list[dict]:
        return [p for p in self.patches if p["kind"] == kind
                and math.hypot(self.x - p["x_m"], self.y - p["y_m"]) <= p["radius_m"]]

    def _patch_value(self, kind: str) -> float:
        hits = self._patch_hits(kind)
        return max((p["slip"] for p in hits), default=0.0)

    def _in_patch(self, kind: str) -> bool:
        return bool(self._patch_hits(kind))

    def _window_mask(self, what: str, steps: np.ndarray) -> np.ndarray | bool:
        if not self.windows:
            return False  # broadcasts like an all-False mask
        m = np.zeros(len(steps), dtype=bool)
        tk = steps * self.dt
        for name, a, b in self.windows:
            if name == what:
                m |= (tk >= a) & (tk < b)
        return m

    def _fault_at(self, what: str, k: int) -> bool:
        tk = k * self.dt
        if self.forced[what]:
            return True
        return any(name == what and a <= tk < b for name, a, b in self.windows)

    # -- sensors ---------------------------------------------------------------------
    def _sample_in(self, k0: int, k1: int, xs: np.ndarray, ys: np.ndarray,
                   ths: np.ndarray, pfs: np.ndarray | None = None,
                   pls: np.ndarray | None = None) -> None:
        """Each sensor's latest sample in steps k0..k1 (only the latest can be read; every
        sample's noise is indexed by its sample number, so skipping is exact).  With the
        position sensor on (``pfs``, ``pls``: its axes after each step), every compass
        sample is taken, and board II's converter turns the counts with it."""
        skip_compass = False
        if pfs is not None and pls is not None and self.sens["compass"]["enabled"]:
            n = self._periods["compass"]
            for ks in range(-(-k0 // n) * n, k1 + 1, n):
                i = ks - k0
                self._sample("compass", ks, float(xs[i]), float(ys[i]), float(ths[i]))
                self._convert(float(pfs[i]), float(pls[i]))
            skip_compass = True
        if self._gyro_on:  # only the gyro looks back at the heading
            tail = ths[-self._hist_len:]
            self._th_hist = (self._th_hist + (tail.tolist() if isinstance(tail, np.ndarray)
                                              else list(tail)))[-self._hist_len:]
            self._th_hist_end = k1
        for name, n in self._sampled:
            ks = (k1 // n) * n
            if ks < k0 or (skip_compass and name == "compass"):
                continue
            i = ks - k0
            self._sample(name, ks, float(xs[i]), float(ys[i]), float(ths[i]))

    def _convert(self, pf: float, pl: float) -> None:
        """Board II's converter, at each compass sample: the position sensor's new counts
        (body frame, whole counts) turned into world X and Y with the board's own compass
        heading (the mean of the last two readings), as Choomuang's protocol converter
        would; compass errors therefore enter the position.  Between two samples the board
        turns the counts since the last one with the last heading (``position_world``)."""
        cf, cl = math.floor(pf / icd.M_PER_COUNT + 1e-9), math.floor(pl / icd.M_PER_COUNT + 1e-9)
        if self.read.compass_invalid:
            # no heading to turn them with: the counts pass uncounted, X and Y stay frozen
            # and the board reports POS_LOST with HDG_INVALID (docs/protocol.md, section 3)
            self._conv_counts = (cf, cl)
            self._conv_heading = None
            return
        psi = math.radians(90.0 - self.read.compass_deg)
        prev = self._conv_heading
        if prev is None:  # the first heading, or the first after HDG_INVALID
            prev = psi
        if self._conv_started:
            mid = prev + 0.5 * wrap_pi(psi - prev)
            df, dl = cf - self._conv_counts[0], cl - self._conv_counts[1]
            c, s = math.cos(mid), math.sin(mid)
            self._conv_world[0] += c * df - s * dl
            self._conv_world[1] += s * df + c * dl
        self._conv_counts = (cf, cl)
        self._conv_heading = psi
        self._conv_started = True

    def _theta_at(self, k: int) -> float:
        back = self._th_hist_end - k
        if back < 0 or back >= len(self._th_hist):
            return float(self._th_hist[0])
        return float(self._th_hist[-1 - back])

    def _sample_all(self, k: int) -> None:
        for name in self._periods:
            if self.sens[name]["enabled"]:
                self._sample(name, k, self.x, self.y, self.th)
        if self.sens["position"]["enabled"] and self.sens["compass"]["enabled"]:
            self._convert(*self.position_axes())

    def _sample(self, name: str, k: int, x: float, y: float, th: float) -> None:
        n = self._periods[name]
        idx = k // n
        t = k * self.dt
        c = self.sens[name]
        if name == "compass":
            invalid = self._fault_at("hdg_invalid", k) or any(
                p["kind"] == "hdg_invalid" and math.hypot(x - p["x_m"], y - p["y_m"])
                <= p["radius_m"] for p in self.patches)
            self.read.compass_invalid = invalid
            if invalid:
                return  # HDG holds the last good value
            err = c["bias_deg"] + c["noise_deg"] * float(self._compass_n.get(idx, idx + 1)[0])
            if c["hard_iron_deg"]:  # the calibration's residual, once round
                err += c["hard_iron_deg"] * math.sin(th + math.radians(c["hard_iron_phase_deg"]))
            if c["soft_iron_deg"]:  # and twice round
                err += c["soft_iron_deg"] * math.sin(2 * th
                                                     + math.radians(c["soft_iron_phase_deg"]))
            hdg = (90.0 - math.degrees(th) + err) % 360.0
            res = c["resolution_deg"]
            self.read.compass_deg = (round(hdg / res) * res) % 360.0
        elif name == "gyro":
            rate = (th - self._theta_at(k - n)) / (n * self.dt) if k >= n else 0.0
            self.read.gyro_fault = self._fault_at("gyro_fault", k)
            self.read.gyro_rad_s = rate + math.radians(
                c["bias_deg_s"] + c["noise_deg_s"] * float(self._gyro_n.get(idx, idx + 1)[0]))
        elif name == "stereo":
            self.read.stereo = self._stereo(x, y, th, c, idx)
            self.read.stereo_t = t
        elif name == "sonar":
            self.read.sonar = self._ranged(x, y, th, c, self._sonar_b, c["cone_deg"] / 2,
                                           self._sonar_n, idx, no_echo=0.0)
            self.read.sonar_t = t
        elif name == "ir":
            self.read.ir = self._ranged(x, y, th, c, self._ir_b, c["beam_deg"] / 2,
                                        self._ir_n, idx, no_echo=c["max_range_m"])
            self.read.ir_t = t

    def _stereo(self, x: float, y: float, th: float, c: dict, idx: int) -> np.ndarray:
        n = c["rays"]
        rel = self._stereo_rel
        if self.world.empty:
            return np.zeros((0, 2))
        noise = self._stereo_n.get(idx * n, idx * n + n)
        a = th + rel
        w = self.world
        # in one compiled call: 25 -> 5 us a frame (tests/test_sim.py: the same bits as
        # the numpy form, World.raycast then the depth noise and the range window)
        return _kernel().stereo_points(
            float(x), float(y), fp.cos(a), fp.sin(a), w.circles, w.segments,
            float(c["max_range_m"]) * 1.5, noise, float(c["depth_noise_per_m2"]),
            float(c["min_range_m"]), float(c["max_range_m"]), self._stereo_cos,
            self._stereo_sin)

    def _ranged(self, x: float, y: float, th: float, c: dict, bearings: np.ndarray,
                half_deg: float, noise_src: StepNoise, idx: int, no_echo: float) -> np.ndarray:
        m = len(bearings)
        out = np.full(m, no_echo)
        if self.world.empty or not self.world.near(x, y, c["max_range_m"] + self.radius):
            return out
        a = th + bearings
        ox, oy = x + self.radius * fp.cos(a), y + self.radius * fp.sin(a)
        d = self.world.cone_ranges(ox, oy, a, math.radians(half_deg), c["max_range_m"])
        noise = noise_src.get(idx * m, idx * m + m)
        d = d + (c["noise_m"] + c["noise_rel"] * np.where(np.isfinite(d), d, 0)) * noise
        hit = np.isfinite(d)
        inside = hit & (d >= c["min_range_m"]) & (d <= c["max_range_m"])
        out = np.where(inside, d, out)
        too_close = hit & (d < c["min_range_m"])
        # closer than the minimum: an IR ranger reads its minimum, a sonar hears no echo
        out = np.where(too_close, c["min_range_m"] if no_echo else 0.0, out)
        return out

    # -- outputs ---------------------------------------------------------------------
    def pose(self) -> tuple[float, float, float]:
        return self.x, self.y, float(wrap_mod(self.th))

    def point_c(self) -> tuple[float, float]:
        """The mass centre C, ``mass_centre_offset_m`` ahead of the wheel-axis centre."""
        L = self.cfg["mass_centre_offset_m"]
        return self.x + L * math.cos(self.th), self.y + L * math.sin(self.th)

    def encoder_counts(self, counts_per_rev: int | None = None) -> tuple[int, int]:
        """Wheel encoder counts (left, right), + when the wheel drives the robot forward."""
        cpr = counts_per_rev or self.sens["encoders"]["counts_per_rev"]
        per = self.wheel_circ / cpr
        if not self.err["encoder_quantisation"]:
            return self.phi[0] / per, self.phi[1] / per  # type: ignore[return-value]
        return math.floor(self.phi[0] / per + 1e-9), math.floor(self.phi[1] / per + 1e-9)

    def position_world(self) -> tuple[float, float]:
        """What board II's converter holds now: world X and Y in counts since power-up
        (fractional; the board reports their floor).  The sensor's counts since the last
        compass sample are turned with the last heading; without a compass (switched off)
        the start heading stands in."""
        cf = math.floor(self.pos_acc[0] / icd.M_PER_COUNT + 1e-9)
        cl = math.floor(self.pos_acc[1] / icd.M_PER_COUNT + 1e-9)
        psi = self._conv_heading
        if psi is None:
            if self._conv_started:  # HDG_INVALID: frozen
                return self._conv_world[0], self._conv_world[1]
            psi = self.scenario.start[2]  # no compass at all: the start heading stands in
        df, dl = cf - self._conv_counts[0], cl - self._conv_counts[1]
        c, s = math.cos(psi), math.sin(psi)
        return self._conv_world[0] + c * df - s * dl, self._conv_world[1] + s * df + c * dl

    def position_counts(self) -> tuple[float, float]:
        """Board II's world displacement since power-up in metres (``position_world``)."""
        x, y = self.position_world()
        return x * icd.M_PER_COUNT, y * icd.M_PER_COUNT

    def position_axes(self) -> tuple[float, float]:
        """The position sensor's own two axes (forward, left) in metres since power-up."""
        return float(self.pos_acc[0]), float(self.pos_acc[1])

    @property
    def pos_lost(self) -> bool:
        """POS_LOST: the sensor lost the floor, or board II has no heading to turn its
        counts with (the compass invalid)."""
        return (getattr(self, "_pos_lost_now", False) or self.forced["pos_lost"]
                or self._fault_at("pos_lost", self.k)
                or (self._conv_started and self._conv_heading is None))

    def wheel_speeds(self) -> tuple[float, float]:
        return float(self.w[0]), float(self.w[1])
