"""The sonar platform's PC104 program on CAN: adaptive line tracking and impedance avoidance.

Every 20 ms (absolute schedule) it sends DRIVE_CMD from the latest NAV_POSE,
and HEARTBEAT_PC104 every 500 ms.  A node whose heartbeat is missing for
1.5 s is lost: reported, the drive disabled (enable = 0), the run ended.
Frames with a wrong DLC or an unknown id are counted and ignored.

Avoidance (Li & Zhang, target modification): each sonar k with a range d in
(d_min, d_max) pushes with f = m - q (d - d_min), q = m / (d_max - d_min),
away from its axis.  As the paper writes it (its eq. 25): the tangential part
f_t of the sum, the one along the robot's motion (the push against it), drives
the impedance B gamma' + K gamma = f_t (B = 0.5, K = 3), and gamma gives the
rotation's magnitude; the normal part f_n, across the heading, gives its
direction, psi = gamma sign(f_n): the target turns the way the obstacle pushes
(an obstacle dead ahead, f_n = 0, keeps the last side, left at first).  The
target is rotated about the robot by psi and a new virtual line is drawn from C.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field

from protocols import can as cdb
from protocols import icd
from protocols.icd import CAN_HEARTBEAT_EVERY
from protocols.link import Clock
from protocols.link.canbus import CanPort

from .adaptive import AdaptiveLineTracker

PERIOD_S = icd.CAN_PERIOD_S["DRIVE_CMD"]


@dataclass
class CanMasterConfig:
    target: tuple[float, float]
    tolerance_m: float = 0.2
    time_limit_s: float = 120.0
    adaptive: bool = True
    v_m_s: float = 0.25
    L_m: float = 0.15
    k: float = 0.6
    gamma: float = 0.05
    track_m: float = 0.208
    avoid: bool = True
    line: tuple[float, float, float, float] | None = None  # the first line, if the task names one
    B: float = 0.5
    K: float = 3.0
    m_force: float = 3.0
    d_min_m: float = 0.15
    d_max_m: float = 1.2
    log: object = field(default=lambda _m: None)


@dataclass
class CanResult:
    goal_reached: bool
    reason: str
    time_s: float
    poses: list[tuple[float, float, float, float]]  # t, x, y, theta (NAV_POSE)
    z_distance_m: list[tuple[float, float]]  # t, distance of C from the current line
    wrong_dlc: int
    unknown_id: int
    lost_nodes: list[str]
    reaction_ms: list[float]
    commands: int
    #: periods whose cycle ran a whole period or more late (a host stall)
    missed_periods: int = 0


class CanMaster:
    def __init__(self, cfg: CanMasterConfig, port: CanPort) -> None:
        self.cfg = cfg
        self.port = port
        self.clock = Clock()
        self.tracker = AdaptiveLineTracker(L=cfg.L_m, v=cfg.v_m_s, k=cfg.k, gamma=cfg.gamma,
                                           adaptive=cfg.adaptive)
        self.pose: tuple[float, float, float] | None = None
        self.sonar = [0.0] * 8
        self.sonar_t = -1.0
        self.heartbeat: dict[str, float] = {}
        self.wrong_dlc = 0
        self.unknown_id = 0
        self.psi = 0.0
        self.gamma_imp = 0.0  # the impedance's auxiliary variable: |psi|
        self._side = 1.0  # the direction of the rotation, from f_n's sign
        self._bearings = [math.radians(b) for b in icd.SONAR_BEARINGS_DEG]
        self._pending_sonar: float | None = None
        self.reaction_ms: list[float] = []
        self.stop = asyncio.Event()

    def _on_frame(self, t: float, fid: int, data: bytes) -> None:
        try:
            name, f = cdb.decode(fid, data)
        except cdb.WrongDlc:
            self.wrong_dlc += 1
            return
        except cdb.UnknownId:
            self.unknown_id += 1
            return
        if name == "NAV_POSE":
            self.pose = (f["x"] / 1000.0, f["y"] / 1000.0, f["theta"])
        elif name in ("SONAR_A", "SONAR_B"):
            base = 0 if name == "SONAR_A" else 4
            for i in range(4):
                self.sonar[base + i] = f[f"range_{base + i + 1}"] / 1000.0
            self.sonar_t = t
            if self._pending_sonar is None:
                self._pending_sonar = t
        elif name.startswith("HEARTBEAT_") and name != "HEARTBEAT_PC104":
            self.heartbeat[name.removeprefix("HEARTBEAT_")] = t

    async def _rx(self) -> None:
        while True:
            t, fid, data = await self.port.recv()
            self._on_frame(t, fid, data)

    def _force(self) -> tuple[float, float]:
        """Sum of the sonars' fictitious forces in the robot frame (x ahead, y left)."""
        c = self.cfg
        q = c.m_force / (c.d_max_m - c.d_min_m)
        fx = fy = 0.0
        for d, b in zip(self.sonar, self._bearings, strict=True):
            if c.d_min_m < d < c.d_max_m:
                mag = c.m_force - q * (d - c.d_min_m)
                fx -= mag * math.cos(b)
                fy -= mag * math.sin(b)
        return fx, fy

    def impedance_step(self, dt: float) -> float:
        """One period of the impedance (the paper's eqs. 25-28): the rotation psi of the
        target, its size from the push along the motion, its side from the normal one."""
        fx, fy = self._force()
        f_t = max(0.0, -fx)  # along the motion: the push against it
        if abs(fy) > 1e-6:
            self._side = math.copysign(1.0, fy)
        self.gamma_imp += dt * (f_t - self.cfg.K * self.gamma_imp) / self.cfg.B
        return self.gamma_imp * self._side

    def _send(self, name: str, fields: dict) -> None:
        self.port.send(*cdb.encode(name, fields))

    async def run(self) -> CanResult:
        """Every period: ``_heartbeat`` (ours), ``_nodes_lost`` (theirs: a node silent for
        1.5 s stops the drive and the run), then, once the navigation module has given a
        pose: ``_avoid`` (the impedance turns the target), ``_at_target`` (a stop frame at
        the goal), ``_track`` (the line-tracking law, one DRIVE_CMD)."""
        cfg = self.cfg
        rx = asyncio.ensure_future(self._rx())
        t0 = self.clock.now()
        self._poses: list[tuple[float, float, float, float]] = []
        self._zs: list[tuple[float, float]] = []
        self._lost: list[str] = []
        self._seq = 0
        reached, reason = False, "time limit"
        k, late = 0, 0
        started = False
        try:
            while True:
                t_k = t0 + k * PERIOD_S
                await self.clock.sleep_until(t_k, precise=False)
                k += 1
                if self.clock.now() - t_k >= PERIOD_S:
                    late += 1
                if self.stop.is_set():
                    reason = "stopped"
                    break
                if t_k - t0 > cfg.time_limit_s:
                    break
                self._heartbeat(k)
                if self._nodes_lost(t0, t_k):
                    reason = f"node lost: {', '.join(self._lost)}"
                    break
                if self.pose is None:
                    continue
                x, y, a = self.pose
                self._poses.append((t_k - t0, x, y, a))
                if not started:
                    self.tracker.start(x, y, a, cfg.target, cfg.line)
                    started = True
                if cfg.avoid:
                    self._avoid(x, y, a)
                if self._at_target(x, y, a):
                    reached, reason = True, "goal reached"
                    break
                self._track(t_k - t0, x, y, a)
        finally:
            self._drive(0.0, 0.0, enable=0)
            rx.cancel()
        return CanResult(reached, reason, self.clock.now() - t0, self._poses, self._zs,
                         self.wrong_dlc, self.unknown_id, self._lost, self.reaction_ms,
                         self._seq, missed_periods=late)

    def _drive(self, vl: float, vr: float, enable: int) -> None:
        self._send("DRIVE_CMD", {"left_speed": int(round(vl * 1000)),
                                 "right_speed": int(round(vr * 1000)),
                                 "seq": self._seq & 0xFF, "enable": enable})

    def _heartbeat(self, k: int) -> None:
        """Ours, one period in ``CAN_HEARTBEAT_EVERY`` (0.5 s), from the first."""
        if (k - 1) % CAN_HEARTBEAT_EVERY == 0:
            self._send("HEARTBEAT_PC104", {"state": cdb.STATE_OPERATIONAL})

    def _nodes_lost(self, t0: float, t_k: float) -> bool:
        """A node whose heartbeat has been missing for ``HEARTBEAT_LOST_S`` is lost (said
        once); then the drive is disabled, and True."""
        for node in ("DRIVE", "NAV", "SONAR"):
            seen = self.heartbeat.get(node, t0)
            if t_k - seen > icd.HEARTBEAT_LOST_S and node not in self._lost:
                self._lost.append(node)
                self.cfg.log(f"{node} node lost: no heartbeat for "  # type: ignore[operator]
                             f"{icd.HEARTBEAT_LOST_S} s; drive disabled")
        if self._lost:
            self._drive(0.0, 0.0, enable=0)
        return bool(self._lost)

    def _avoid(self, x: float, y: float, a: float) -> None:
        """The impedance's rotation psi turns the target about the robot; with none left,
        the line goes back to the true target."""
        cfg = self.cfg
        self.psi = self.impedance_step(PERIOD_S)
        if abs(self.psi) > 1e-3:
            dx, dy = cfg.target[0] - x, cfg.target[1] - y
            c, s = math.cos(self.psi), math.sin(self.psi)
            self.tracker.retarget(x, y, a, (x + c * dx - s * dy, y + s * dx + c * dy))
        elif self.tracker.line is not None and (self.tracker.line.xd,
                                                self.tracker.line.yd) != cfg.target:
            self.tracker.retarget(x, y, a, cfg.target)

    def _point_c(self, x: float, y: float, a: float) -> tuple[float, float]:
        """The paper's point C, ``L_m`` ahead of the wheel axle: what is steered."""
        return x + self.cfg.L_m * math.cos(a), y + self.cfg.L_m * math.sin(a)

    def _at_target(self, x: float, y: float, a: float) -> bool:
        """C within the tolerance of the target: a stop frame (still enabled), and True."""
        xc, yc = self._point_c(x, y, a)
        cfg = self.cfg
        if math.hypot(cfg.target[0] - xc, cfg.target[1] - yc) > cfg.tolerance_m:
            return False
        self._drive(0.0, 0.0, enable=1)
        return True

    def _track(self, t: float, x: float, y: float, a: float) -> None:
        """The tracking law's (v, w) as wheel speeds, one DRIVE_CMD; the first command
        after a sonar frame gives its reaction time."""
        v, w, _z = self.tracker.step(x, y, a, PERIOD_S)
        assert self.tracker.line is not None
        self._zs.append((t, self.tracker.line.distance(*self._point_c(x, y, a))))
        half = w * self.cfg.track_m / 2
        self._seq += 1
        self._drive(v - half, v + half, enable=1)
        if self._pending_sonar is not None:
            self.reaction_ms.append((self.clock.now() - self._pending_sonar) * 1000)
            self._pending_sonar = None
