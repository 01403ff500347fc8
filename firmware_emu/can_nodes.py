"""The sonar platform's CAN nodes (ICD section 6), sans-I/O, backed by the simulator.

Each node takes frames with their times (``on_frame``) and says when it next
has to send (``next_deadline`` / ``handle_timer``); every periodic frame is
on an absolute schedule t0 + k * period.  A timer that fires late (a host
stall, a slow start) sends the frame of the current slot once and skips the
missed ones, as a real node's periodic timer does: no burst, and a rolling
counter advances by one per frame actually sent.  Skipped slots are counted
(``NodeStats.skipped_slots``).  A frame with a wrong DLC or an unknown id is
counted and ignored.

* drive (0x02): DRIVE_CMD -> wheel surface speeds (servo amplifiers); no
  DRIVE_CMD for 100 ms stops the wheels and sets status bit 0 until the next
  one; DRIVE_FB every 20 ms with free-running int16 counts (2048 per rev).
* navigation (0x03): its own dead reckoning from the 2048-count encoders and
  the fibre gyro: NAV_POSE and NAV_RATE every 20 ms.
* sonar DSP (0x04): the eight sonars, SONAR_A and SONAR_B every 100 ms.
* every node: HEARTBEAT 0x700 + node every 500 ms, state operational.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from protocols import can as cdb
from protocols import icd
from protocols.numeric import int16, wrap_pi

from .backend import CanBackend

Out = list[tuple[int, bytes]]


@dataclass
class NodeStats:
    frames_in: int = 0
    frames_out: int = 0
    wrong_dlc: int = 0
    unknown_id: int = 0
    skipped_slots: int = 0
    events: list[tuple[float, str]] = field(default_factory=list)


class Node:
    name = "?"
    node_id = 0

    #: this node's schedule starts ``phase_s`` after t0: real nodes are not synchronised,
    #: and frames of different nodes due at the same instant would leave as one burst
    phase_s = 0.0

    def __init__(self, world: CanBackend, t0: float) -> None:
        self.world = world
        self.t0 = t0
        self.stats = NodeStats()
        # message -> (period, next k, start): sent at start + k * period
        self._sched: dict[str, tuple[float, int, float]] = {}
        self.add_periodic(cdb.heartbeat_name(self.name), icd.CAN_PERIOD_S["HEARTBEAT"],
                          offset_s=0.002)
        self.sent_log: list[tuple[float, str]] = []

    def add_periodic(self, msg: str, period: float, offset_s: float = 0.0) -> None:
        """``msg`` every ``period`` from t0 + phase_s + offset_s."""
        self._sched[msg] = (period, 0, self.t0 + self.phase_s + offset_s)

    def next_deadline(self) -> float | None:
        return min(s + k * p for p, k, s in self._sched.values())

    def handle_timer(self, now: float) -> Out:
        out: Out = []
        for msg, (p, k, s) in sorted(self._sched.items()):
            t = s + k * p
            if t <= now + 1e-12:
                late = int((now + 1e-12 - t) / p)  # whole slots missed since this one
                if late:
                    k += late
                    t = s + k * p
                    self.stats.skipped_slots += late
                fields = self.fields(msg, t)
                out.append(cdb.encode(msg, fields))
                self.sent_log.append((t, msg))
                self._sched[msg] = (p, k + 1, s)
        self.stats.frames_out += len(out)
        return out

    def on_frame(self, t: float, fid: int, data: bytes) -> Out:
        self.stats.frames_in += 1
        try:
            name, fields = cdb.decode(fid, data)
        except cdb.WrongDlc:
            self.stats.wrong_dlc += 1
            return []
        except cdb.UnknownId:
            self.stats.unknown_id += 1
            return []
        return self.received(t, name, fields)

    def received(self, t: float, name: str, fields: dict[str, Any]) -> Out:
        return []

    def fields(self, msg: str, t: float) -> dict[str, Any]:
        if msg.startswith("HEARTBEAT_"):
            return {"state": cdb.STATE_OPERATIONAL}
        raise KeyError(msg)


class DriveNode(Node):
    name = "DRIVE"
    node_id = cdb.NODES["DRIVE"]

    def __init__(self, world: CanBackend, t0: float, watchdog: bool = True) -> None:
        super().__init__(world, t0)
        self.add_periodic("DRIVE_FB", icd.CAN_PERIOD_S["DRIVE_FB"])
        self.watchdog = watchdog
        self.last_cmd_t: float | None = None
        self.watchdog_stop = False
        self.seq = 0
        self.counter = 0
        self.enabled = False

    def next_deadline(self) -> float | None:
        d = super().next_deadline()
        if self.watchdog and self.last_cmd_t is not None and not self.watchdog_stop:
            d = min(d, self.last_cmd_t + icd.DRIVE_WATCHDOG_S)  # type: ignore[type-var]
        return d

    def handle_timer(self, now: float) -> Out:
        if (self.watchdog and self.last_cmd_t is not None and not self.watchdog_stop
                and now >= self.last_cmd_t + icd.DRIVE_WATCHDOG_S):
            t = self.last_cmd_t + icd.DRIVE_WATCHDOG_S
            self.world.set_wheel_speeds(t, 0.0, 0.0)
            self.watchdog_stop = True
            self.stats.events.append((t, "watchdog"))
        return super().handle_timer(now)

    def received(self, t: float, name: str, f: dict[str, Any]) -> Out:
        if name != "DRIVE_CMD":
            return []
        self.last_cmd_t = t
        self.watchdog_stop = False
        self.seq = int(f["seq"])
        self.enabled = bool(f["enable"])
        left, right = (f["left_speed"] / 1000.0, f["right_speed"] / 1000.0) if self.enabled \
            else (0.0, 0.0)
        self.world.set_wheel_speeds(t, left, right)
        return []

    def fields(self, msg: str, t: float) -> dict[str, Any]:
        if msg == "DRIVE_FB":
            left, right = self.world.can_wheel_counts(t)
            self.counter = (self.counter + 1) & 0xFF
            return {"left_count": int16(int(left)), "right_count": int16(int(right)),
                    "seq_echo": self.seq, "status": int(self.watchdog_stop),
                    "counter": self.counter}
        return super().fields(msg, t)


class NavNode(Node):
    """Dead reckoning on the module itself: encoder distance, gyro heading."""

    name = "NAV"
    phase_s = 0.005
    node_id = cdb.NODES["NAV"]

    def __init__(self, world: CanBackend, t0: float) -> None:
        super().__init__(world, t0)
        self.add_periodic("NAV_POSE", icd.CAN_PERIOD_S["NAV_POSE"])
        self.add_periodic("NAV_RATE", icd.CAN_PERIOD_S["NAV_RATE"], offset_s=0.001)
        x0, y0, th0 = world.start
        self.x, self.y, self.theta = x0, y0, th0
        self._last_counts: tuple[int, int] | None = None
        self._last_t: float | None = None
        self.speed = 0.0
        self.counter = 0
        self.per_count = math.pi * world.wheel_diameter_m / icd.CAN_COUNTS_PER_REV
        self.gyro_fault = False

    def _integrate(self, t: float) -> None:
        if self._last_t is not None and t <= self._last_t:
            return
        counts = self.world.can_wheel_counts(t)
        rate, self.gyro_fault = self.world.gyro(t)
        if self._last_counts is not None and self._last_t is not None:
            dt = t - self._last_t
            d = ((counts[0] - self._last_counts[0]) + (counts[1] - self._last_counts[1])) \
                * self.per_count / 2
            mid = self.theta + rate * dt / 2
            self.x += d * math.cos(mid)
            self.y += d * math.sin(mid)
            self.theta = wrap_pi(self.theta + rate * dt)
            self.speed = d / dt if dt > 0 else 0.0
        self._last_counts = (int(counts[0]), int(counts[1]))
        self._last_t = t

    def fields(self, msg: str, t: float) -> dict[str, Any]:
        if msg == "NAV_POSE":
            self._integrate(t)
            self.counter = (self.counter + 1) & 0xFF
            def clamp(v: float) -> int:
                return max(-32768, min(32767, round(v * 1000)))
            return {"x": clamp(self.x), "y": clamp(self.y), "theta": round(self.theta, 4),
                    "counter": self.counter, "status": int(self.gyro_fault)}
        if msg == "NAV_RATE":
            self._integrate(t)
            return {"yaw_rate": max(-3.2768, min(3.2767, round(self.world.gyro(t)[0], 4))),
                    "speed": max(-32768, min(32767, round(self.speed * 1000)))}
        return super().fields(msg, t)


class SonarNode(Node):
    name = "SONAR"
    phase_s = 0.011
    node_id = cdb.NODES["SONAR"]

    def __init__(self, world: CanBackend, t0: float) -> None:
        super().__init__(world, t0)
        self.add_periodic("SONAR_A", icd.CAN_PERIOD_S["SONAR_A"])
        self.add_periodic("SONAR_B", icd.CAN_PERIOD_S["SONAR_B"], offset_s=0.001)

    def fields(self, msg: str, t: float) -> dict[str, Any]:
        if msg in ("SONAR_A", "SONAR_B"):
            r = self.world.sonar_ranges(t)
            base = 0 if msg == "SONAR_A" else 4
            return {f"range_{base + i + 1}": int(round(r[base + i] * 1000)) for i in range(4)}
        return super().fields(msg, t)
