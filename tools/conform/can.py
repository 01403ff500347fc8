"""``hil conform --can``: ICD section 6, clause by clause, against CAN nodes.

The client is a plain python-can bus in this thread (any interface: ``virtual``
against our rig started in a thread of this process, ``socketcan`` or
``remote`` against real or distant nodes).  Frame times are the bus's own
timestamps (the send time on the virtual interface, the driver's receive time
on hardware).  Checks that need the wheels to turn in the emulated world are
marked ``simulator`` and skipped against real nodes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import can
import numpy as np

from protocols import can as cdb
from protocols import icd
from protocols.link.clock import realtime_priority, try_realtime_priority
from protocols.numeric import unwrap16
from tools.conform.serial import Outcome

NODE_FRAMES = ("DRIVE_FB", "NAV_POSE", "NAV_RATE", "SONAR_A", "SONAR_B", "HEARTBEAT_DRIVE",
               "HEARTBEAT_NAV", "HEARTBEAT_SONAR")
PERIOD_TOL = 0.02  # not ICD: median period within 2 % (measured here: 0.1 % on the virtual bus)
JITTER_SHARE = 0.25  # p99 |interval - period| under a quarter period: a frame nearer the
# next slot than its own would be ambiguous (measured here at 20 ms: 0.5-3.4 ms, and 6.2
# ms once with the whole test suite running beside it, hence the second measurement)
WATCHDOG_OK_S = 0.085  # no watchdog stop this soon after the last DRIVE_CMD (ICD: 100 ms)
WATCHDOG_TRIP_S = 0.150  # must be set by then: 100 ms plus one DRIVE_FB period plus slack


class CanClient:
    def __init__(self, interface: str, channel: str) -> None:
        self.bus = can.Bus(interface=interface, channel=channel, receive_own_messages=False)
        self.db = cdb.database()
        self._seq = 0
        self.sent: list[tuple[float, int]] = []  # (time.time(), seq) of every DRIVE_CMD

    def collect(self, seconds: float, during: Callable[[float], None] | None = None
                ) -> list[can.Message]:
        """Every frame for ``seconds``; ``during(elapsed)`` is called between receptions."""
        out = []
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            m = self.bus.recv(min(left, 0.002 if during else left))
            if m is not None and not m.is_error_frame:
                out.append(m)
            if during is not None:
                during(seconds - (end - time.monotonic()))
        return out

    def send(self, name: str, fields: dict) -> None:
        fid, data = cdb.encode(name, fields)
        self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

    def drive(self, speed_mm_s: int, enable: int = 1) -> int:
        self._seq = (self._seq + 1) & 0xFF
        self.send("DRIVE_CMD", {"left_speed": speed_mm_s, "right_speed": speed_mm_s,
                                "seq": self._seq, "enable": enable})
        self.sent.append((time.time(), self._seq))
        return self._seq

    def driving(self, seconds: float, speed_mm_s: int, enable: int = 1) -> list[can.Message]:
        """Send DRIVE_CMD every 20 ms for ``seconds`` while collecting."""
        nxt = [0.0]

        def tick(elapsed: float) -> None:
            if elapsed >= nxt[0]:
                self.drive(speed_mm_s, enable)
                nxt[0] += icd.CAN_PERIOD_S["DRIVE_CMD"]
        return self.collect(seconds, tick)

    def name(self, m: can.Message) -> str | None:
        try:
            return self.db.get_message_by_frame_id(m.arbitration_id).name
        except KeyError:
            return None

    def decode(self, m: can.Message) -> dict:
        return cdb.decode(m.arbitration_id, bytes(m.data))[1]

    def of(self, msgs: list[can.Message], name: str) -> list[can.Message]:
        fid = self.db.get_message_by_name(name).frame_id
        return [m for m in msgs if m.arbitration_id == fid]

    def close(self) -> None:
        self.bus.shutdown()


Check = Callable[[CanClient], tuple[bool, str, str, str]]


def ids_dlc(c: CanClient) -> tuple[bool, str, str, str]:
    msgs = c.collect(1.2)
    bad = [m for m in msgs if c.name(m) is None or
           len(m.data) != c.db.get_message_by_frame_id(m.arbitration_id).length]
    seen = {c.name(m) for m in msgs}
    missing = [n for n in NODE_FRAMES if n not in seen]
    detail = "; ".join(x for x in (
        bad and f"{len(bad)} frames with an unknown id or a wrong DLC, first "
                f"0x{bad[0].arbitration_id:03x} DLC {len(bad[0].data)}",
        missing and f"never seen in 1.2 s: {', '.join(missing)}") if x)
    return (not bad and not missing, f"{len(msgs)} frames, {len(bad)} bad", "0 bad, every "
            "node frame present", detail)


def periods(c: CanClient) -> tuple[bool, str, str, str]:
    """Median period and p99 jitter of every node frame over 3 s; once more if out of
    budget (a host stall of a few ms is the p99 of 150 intervals)."""
    ok, fig, budget, detail = _periods(c)
    if not ok:
        ok, fig, budget, _ = _periods(c)
        detail = "measured twice: the first 3 s were out of budget"
    return ok, fig, budget, detail


def _periods(c: CanClient) -> tuple[bool, str, str, str]:
    msgs = c.collect(3.1)
    worst = []
    ok = True
    for name in NODE_FRAMES:
        base = "HEARTBEAT" if name.startswith("HEARTBEAT") else name
        period = icd.CAN_PERIOD_S[base]
        ts = np.array([m.timestamp for m in c.of(msgs, name)])
        if len(ts) < 3:
            ok = False
            worst.append(f"{name}: {len(ts)} frames")
            continue
        d = np.diff(ts)
        med = float(np.median(d))
        jit = float(np.percentile(np.abs(d - period), 99))
        good = abs(med - period) <= PERIOD_TOL * period and jit <= JITTER_SHARE * period
        ok &= good
        worst.append(f"{name} {med * 1000:.2f} ms p99 jitter {jit * 1000:.2f} ms"
                     + ("" if good else " (out of budget)"))
    return ok, "; ".join(worst), f"median within {PERIOD_TOL:.0%}, p99 jitter < " \
        f"{JITTER_SHARE:.0%} of the period", ""


def heartbeat_state(c: CanClient) -> tuple[bool, str, str, str]:
    msgs = c.collect(1.1)
    states = {}
    for node in ("DRIVE", "NAV", "SONAR"):
        hb = c.of(msgs, f"HEARTBEAT_{node}")
        states[node] = sorted({c.decode(m)["state"] for m in hb}) if hb else []
    ok = all(v == [cdb.STATE_OPERATIONAL] for v in states.values())
    return ok, ", ".join(f"{k} {v}" for k, v in states.items()), "state 0x05 from every node", ""


def counters(c: CanClient) -> tuple[bool, str, str, str]:
    msgs = c.collect(1.0)
    bad = []
    for name in ("DRIVE_FB", "NAV_POSE"):
        vals = [c.decode(m)["counter"] for m in c.of(msgs, name)]
        steps = {(b - a) % 256 for a, b in zip(vals, vals[1:], strict=False)}
        if steps != {1}:
            bad.append(f"{name} steps {sorted(steps)}")
    return not bad, "; ".join(bad) or "+1 per frame", "rolling +1 mod 256", ""


def sonar_ranges(c: CanClient) -> tuple[bool, str, str, str]:
    msgs = c.collect(0.5)
    vals = [v for name in ("SONAR_A", "SONAR_B") for m in c.of(msgs, name)
            for k, v in c.decode(m).items() if k.startswith("range")]
    bad = [v for v in vals if v != 0 and not 150 <= v <= 10700]
    return bool(vals) and not bad, f"{len(vals)} ranges, {len(bad)} out of range", \
        "0 or 150-10700 mm", ""


def drive_cmd(c: CanClient) -> tuple[bool, str, str, str]:
    """Each DRIVE_FB echoes the SEQ of the last DRIVE_CMD sent before it (or the one before,
    for a command still on its way), and no watchdog stop while commands flow."""
    start = len(c.sent)
    msgs = c.driving(0.4, 200)
    sent = c.sent[start:]
    stale = checked = 0
    wdt = 0
    for m in c.of(msgs, "DRIVE_FB"):
        before = [q for t, q in sent if t <= m.timestamp]
        if len(before) < 3:
            continue  # the first commands may still be on their way
        f = c.decode(m)
        checked += 1
        wdt += f["status"] & 1
        if f["seq_echo"] not in before[-2:]:
            stale += 1
    ok = checked > 10 and stale == 0 and wdt == 0
    return ok, f"{checked} DRIVE_FB checked: {stale} with an older SEQ, {wdt} watchdog " \
        "stops", "the latest SEQ (or the one before) echoed, no watchdog stop", ""


def forward_counts(c: CanClient) -> tuple[bool, str, str, str]:
    msgs = c.driving(0.5, 200)
    fb = [c.decode(m) for m in c.of(msgs, "DRIVE_FB")]
    dl = unwrap16(fb[0]["left_count"], fb[-1]["left_count"]) if fb else 0
    dr = unwrap16(fb[0]["right_count"], fb[-1]["right_count"]) if fb else 0
    return dl > 20 and dr > 20, f"left +{dl}, right +{dr} counts in 0.5 s", \
        "both counts grow driving forward", ""


def watchdog(c: CanClient) -> tuple[bool, str, str, str]:
    """Drive, go silent, and judge when status bit 0 comes.  An attempt in which the bit
    was already set while our commands flowed is the client's stall, not the node's
    fault (a host that paused this process over 100 ms between two commands): it is
    said, and the clause is measured again, up to three times."""
    stalls = 0
    for _attempt in range(3):
        driving = c.driving(0.3, 200)
        t_last = time.time()  # bus timestamps are time.time() on the virtual bus
        msgs = c.collect(0.4)
        during = [c.decode(m) for m in c.of(driving, "DRIVE_FB")][5:]  # after the start
        if any(f["status"] & 1 for f in during):
            stalls += 1
            continue
        fb = [(m.timestamp - t_last, c.decode(m)) for m in c.of(msgs, "DRIVE_FB")]
        early = [dt for dt, f in fb if f["status"] & 1 and dt < WATCHDOG_OK_S]
        tripped = [dt for dt, f in fb if f["status"] & 1]
        first = min(tripped) if tripped else float("nan")
        ok = not early and bool(tripped) and first <= WATCHDOG_TRIP_S
        when = f"first at {first * 1000:.0f} ms" if tripped else "never set in 400 ms"
        note = f" ({stalls} attempt(s) void: the client stalled)" if stalls else ""
        return ok, f"status bit 0 {when} after the last DRIVE_CMD{note}", \
            f"not before {WATCHDOG_OK_S * 1000:.0f} ms, by {WATCHDOG_TRIP_S * 1000:.0f} ms", ""
    return False, "status bit 0 set while DRIVE_CMD flowed every 20 ms, three times", \
        f"not before {WATCHDOG_OK_S * 1000:.0f} ms of silence", ""


def enable_zero(c: CanClient) -> tuple[bool, str, str, str]:
    c.driving(0.3, 0)  # stopped first
    msgs = c.driving(0.5, 300, enable=0)
    fb = [c.decode(m) for m in c.of(msgs, "DRIVE_FB")][3:]
    moved = {(f["left_count"], f["right_count"]) for f in fb}
    return len(moved) == 1, f"{len(moved)} distinct count pairs", "no motion with enable 0", ""


def bad_frames(c: CanClient) -> tuple[bool, str, str, str]:
    fid = c.db.get_message_by_name("DRIVE_CMD").frame_id
    c.bus.send(can.Message(arbitration_id=fid, data=bytes([1, 0, 1, 0]), is_extended_id=False))
    c.bus.send(can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False))
    c.send("DRIVE_CMD", {"left_speed": 0, "right_speed": 0, "seq": 0xEE, "enable": 1})
    c.bus.send(can.Message(arbitration_id=fid, data=bytes([0, 0, 0, 0, 0x77, 1, 0]),
                           is_extended_id=False))  # DLC 7, seq 0x77
    msgs = c.collect(0.6)
    echoes = {c.decode(m)["seq_echo"] for m in c.of(msgs, "DRIVE_FB")}
    alive = {n for n in NODE_FRAMES[:3] if c.of(msgs, n)}
    ok = 0x77 not in echoes and len(alive) == 3
    return ok, f"seq_echo seen {sorted(echoes)}; nodes still sending: {', '.join(sorted(alive))}", \
        "wrong DLC and unknown ids ignored, no node stops", ""


CAN_CLAUSES: list[tuple[str, str, Check, str | None]] = [
    ("ICD6.ids-dlc", "only the DBC's ids, each with its DLC", ids_dlc, None),
    ("ICD6.periods", "20 / 100 / 500 ms periods", periods, None),
    ("ICD6.heartbeat", "every node's heartbeat, state operational", heartbeat_state, None),
    ("ICD6.counters", "DRIVE_FB and NAV_POSE rolling counters", counters, None),
    ("ICD6.sonar-ranges", "sonar ranges 0 or 150-10700 mm", sonar_ranges, None),
    ("ICD6.drive-cmd", "DRIVE_CMD followed, SEQ echoed", drive_cmd, None),
    ("ICD6.directions", "+ speeds drive the counts up", forward_counts, "simulator"),
    ("ICD6.watchdog", "100 ms drive watchdog, status bit 0", watchdog, None),
    ("ICD6.enable", "enable 0 means no motion", enable_zero, "simulator"),
    ("ICD6.bad-frames", "wrong DLC and unknown ids ignored", bad_frames, None),
]


class InProcessRig:
    """Our CAN rig on a python-can virtual channel, in a thread of its own."""

    def __init__(self, channel: str, watchdog: bool = True) -> None:
        self.channel, self.watchdog = channel, watchdog
        self._ready = threading.Event()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, daemon=True, name="can-rig")

    def _main(self) -> None:
        import asyncio

        from firmware_emu.can_rig import CanRig, CanRigConfig
        from protocols.link import run
        from sim import load_scenario

        # this thread only, as a rig process raises itself: at normal priority a busy host
        # made the nodes' period jitter 19 ms p99 (.ci/slow-host, calibration 4.1 s)
        try_realtime_priority()

        async def main() -> None:
            rig = CanRig(CanRigConfig(load_scenario("adaptive-line"), bus="virtual",
                                      channel=self.channel, watchdog=self.watchdog))
            await rig.start()
            self._ready.set()
            try:
                while not self._stop.is_set():
                    await asyncio.sleep(0.05)
            finally:
                await rig.stop()
        try:
            run(main)
        except BaseException as e:  # noqa: BLE001 - reported by start()
            self._error = e
            self._ready.set()

    def __enter__(self) -> InProcessRig:
        self._thread.start()
        self._ready.wait(10)
        if self._error is not None:
            raise self._error
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


def run_can_suite(interface: str, channel: str, simulator: bool,
                  only: list[str] | None = None,
                  progress: Callable[[Outcome], None] | None = None) -> list[Outcome]:
    with realtime_priority():  # the client blocks in recv(): it may preempt
        return _run_can_suite(interface, channel, simulator, only, progress)


def _run_can_suite(interface: str, channel: str, simulator: bool, only: list[str] | None,
                   progress: Callable[[Outcome], None] | None) -> list[Outcome]:
    c = CanClient(interface, channel)
    out = []
    try:
        for cid, title, fn, needs in CAN_CLAUSES:
            if only and not any(cid.startswith(o) for o in only):
                continue
            t0 = time.monotonic()
            if needs == "simulator" and not simulator:
                o = Outcome(cid, title, "skip", detail="needs the emulated world (the wheels "
                            "turn only on our rig)")
            else:
                try:
                    ok, fig, budget, detail = fn(c)
                    o = Outcome(cid, title, "pass" if ok else "fail", fig, budget, detail)
                except (AssertionError, KeyError, ValueError, can.CanError) as e:
                    o = Outcome(cid, title, "fail", detail=f"{type(e).__name__}: {e}")
            o.seconds = time.monotonic() - t0
            out.append(o)
            if progress:
                progress(o)
        c.drive(0, enable=0)
    finally:
        c.close()
    return out
