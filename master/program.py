"""The master's 20 ms cycle (ICD section 4, Choomuang sections 3-4).

Every period, on an absolute schedule::

    both ports at once:  COM1 <- command (from the last control step) -> encoders
                         COM2 <- 'A'                                   -> HDG, X, Y, STAT
    odometry and EKF predict with the wheel increments (a lost reply loses no
    distance: the free-running counters carry it to the next one)
    EKF correct with the valid measurements (HDG_INVALID, POS_LOST, timeouts skipped)
    avoidance (eqs. 24-26) and the controller -> the next command

Nothing reaches the estimator unjudged: a reply that answers too soon is stale, one whose
values the robot cannot have produced is implausible (``drivers``, ``plausibility``), and
the EKF gates each measurement on its innovation (``estimation``).  Start-up retries every
exchange and takes its first heading, position and encoder base only from two replies
that agree (``startup``).

A port with 5 consecutive timeouts is down: reported, tried every cycle, and
while either port is down the commands are stop frames.  A port down for
``give_up_s`` or gone (the device closed) ends the run with an error.  On
every exit, Ctrl-C and SIGTERM included, a stop frame goes out on COM1 before
it is closed.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import IO, TYPE_CHECKING, Any, NamedTuple

from protocols import board1, board2, icd
from protocols.board2 import hdg_to_heading
from protocols.errors import HilError, LinkError
from protocols.icd import BAUD, M_PER_COUNT, PERIOD_S
from protocols.link import Clock
from protocols.link.transport import Transport
from protocols.numeric import wrap_pi

from .avoidance import Avoidance, Obstacle, nearest
from .controllers import Observation, make_controller
from .drivers import Board1Driver, Board2Driver, probe
from .plausibility import Limits
from .robot import RobotParams
from .sensors import SensorSpecs
from .stall import Recovery, StallGuard

if TYPE_CHECKING:
    from .estimation import Odometry, PaperEKF

#: each start-up step (probe, 'Z', the first 'A', the encoder base) tries this many times;
#: a try waits at most one reply deadline (20 ms), so a step gives up within 0.4 s
STARTUP_TRIES = 20


class MasterError(HilError):
    """The run could not go on (a link lost, the wrong board answering).  ``result`` is
    what the run had done until then (None when it ended before the first cycle)."""

    result: MasterResult | None = None


@dataclass
class MasterConfig:
    goal: tuple[float, float]
    start: tuple[float, float] = (0.0, 0.0)
    tolerance_m: float = 0.10
    time_limit_s: float = 120.0
    track_m: float = RobotParams.track_m
    wheel_diameter_m: float = RobotParams.wheel_diameter_m
    counts_per_rev: int = icd.COUNTS_PER_REV
    avoidance: str = "memory"  # master.avoidance.MODES
    controller: str = "choomuang"  # master.controllers.CONTROLLERS
    #: wheel speed at full duty (the controllers' 100 %)
    top_speed_m_s: float = RobotParams.top_speed_m_s
    min_duty: float = 0.06
    give_up_s: float = 3.0
    baud: int = BAUD  # T_byte for the earliest a reply can complete (stale replies)
    sequential: bool = False  # service the ports one after the other (bench only)
    #: the EKF given board II's position (False: the experiments' negative control, the
    #: compass alone corrects the odometry)
    ekf_uses_position: bool = True
    #: the sensors' specifications, from which the EKF's R is derived (master.estimation)
    sensors: SensorSpecs = field(default_factory=SensorSpecs)
    telemetry: IO[str] | list | None = None  # CSV text, or a list to append rows of values to
    log: Callable[[str], None] = field(default=lambda _m: None)


class PortStatus(NamedTuple):
    name: str
    exchange_ms_p50: float | None  # of the last 50 exchanges
    timeouts: int
    checksum_errors: int
    down: bool


class MasterStatus(NamedTuple):
    elapsed_s: float
    cycles: int
    goal_distance_m: float | None  # None until the first cycle
    ports: tuple[PortStatus, ...]


@dataclass
class MasterResult:
    goal_reached: bool
    reason: str
    cycles: int
    time_s: float
    #: control periods that ran without both good replies by their deadline (a timeout or a
    #: rejected reply on either port), plus the periods skipped whole (``skipped_periods``)
    missed_periods: int
    odometry: tuple[float, float, float]
    ekf: tuple[float, float, float]
    t_end: float
    com1: dict[str, Any]
    com2: dict[str, Any]
    compute_ms: list[float]
    cycle_ms: list[float]
    stop_sent: bool = False
    #: the largest odometry move one accepted COM1 reply made, per 20 ms of the time since
    #: the last accepted one (a reply after lost ones, or after a stall, carries that time's
    #: distance too)
    max_odometry_step_m: float = 0.0
    ekf_gated: dict[str, int] = field(default_factory=dict)
    #: periods lost whole, the loop woken more than a period late (a host stall); their
    #: cycles are not run, the schedule skips ahead
    skipped_periods: int = 0
    #: the sensor specifications the EKF's R was derived from (``SensorSpecs``)
    sensors: dict[str, float] = field(default_factory=dict)
    #: per cycle, the CPU time (ms, this thread's) of everything the master did between its
    #: wake-up and its next sleep: the exchange's reads and judging, the EKF, the
    #: controller, the telemetry row.  Its share of the 20 ms period is the master's load
    cpu_ms: list[float] = field(default_factory=list)
    #: the loop time of every command's write (s): the command period, as the master kept it
    sent_t: list[float] = field(default_factory=list)
    #: stalls detected (the wheels turned, the floor did not move: ``master.stall``)
    stalls: int = 0


class TelemetryRow(NamedTuple):
    """One control cycle, as ``telemetry.csv`` has it (``TELEMETRY_COLUMNS``, in order)."""

    t_monotonic: float
    cycle: int
    odo_x_m: float
    odo_y_m: float
    odo_theta_rad: float
    ekf_x_m: float
    ekf_y_m: float
    ekf_theta_rad: float
    meas_x_m: float | None  # what the EKF was given: None where flagged, lost or gated
    meas_y_m: float | None
    meas_theta_rad: float | None
    goal_dist_m: float
    theta_error_deg: float
    v_right_pct: float
    v_left_pct: float  # robot-forward positive, as v_right_pct (the wire's DIR1 is not)
    seq: int  # of the command this cycle computed (it goes out next cycle)
    dir1: int
    dir2: int
    brake: int
    pwm1: int
    pwm2: int
    com1_ms: float  # NaN: no reply this cycle
    com2_ms: float
    com1_ok: int
    com2_ok: int
    wdt: int | None
    cerr: int | None
    hdg_invalid: int | None
    pos_lost: int | None
    link_down: int
    com1_checksum_errors: int  # so far (the view marks each new one)
    com2_checksum_errors: int
    avoiding: int
    obstacle_d_m: float | None
    obstacle_bearing_deg: float | None
    ekf_sxx_mm2: float  # the EKF's position covariance after the cycle (the view's ellipse)
    ekf_syy_mm2: float
    ekf_sxy_mm2: float
    compute_ms: float


@dataclass(slots=True)
class _Cycle:
    """What one control cycle saw and decided, step by step."""

    k: int
    t_k: float
    cmd: board1.Command  # sent this cycle
    reply1: board1.Reply | None
    exchange1_ms: float
    reply2: board2.Reply | None
    exchange2_ms: float
    t_enc: float  # request time of the COM1 reply accepted before this cycle's
    meas_x: float | None = None
    meas_y: float | None = None
    meas_theta: float | None = None
    dgoal: float = math.nan
    theta_err: float = math.nan
    vr: float = 0.0
    vl: float = 0.0
    obstacle: Obstacle | None = None
    next_cmd: board1.Command | None = None
    compute_ms: float = 0.0


TELEMETRY_COLUMNS = list(TelemetryRow._fields)


def duty_for(v_pct: float, min_duty: float) -> int:
    """|v| in % of top speed to a PWM duty 0-255, with deadband compensation: any speed
    above 0.5 % gets at least ``min_duty`` (the motors do not turn below ~4 % duty)."""
    v = min(100.0, abs(v_pct)) / 100.0
    if v < 0.005:
        return 0
    return int(round((min_duty + (1.0 - min_duty) * v) * 255))


def command_from_velocities(seq: int, v_right_pct: float, v_left_pct: float,
                            min_duty: float = 0.06) -> board1.Command:
    """Wheel speeds to a board I command.  Both are robot-forward positive, as everywhere
    above the wire; this is the one place the mirrored left motor is known (ICD section 2):
    robot forward is DIR1 = 1 on the left, DIR2 = 0 on the right."""
    return board1.Command(seq=seq, dir1=int(v_left_pct > 0), dir2=int(v_right_pct < 0),
                          pwm1=duty_for(v_left_pct, min_duty),
                          pwm2=duty_for(v_right_pct, min_duty))


def _cell(v: object) -> object:
    """A telemetry value: floats to 6 decimals, None and NaN empty, the rest as it is."""
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if v != v else f"{v:.6f}"  # v != v: NaN
    return v


class Master:
    def __init__(self, cfg: MasterConfig, com1: Transport, com2: Transport, vision,  # noqa: ANN001
                 ir=None) -> None:  # noqa: ANN001 - anything with latest() -> nine ranges
        self.cfg = cfg
        self.ir = ir
        self.count_m = math.pi * cfg.wheel_diameter_m / cfg.counts_per_rev
        limits = Limits(cfg.top_speed_m_s, cfg.track_m, self.count_m)
        self.b1 = Board1Driver(com1, baud=cfg.baud, limits=limits)
        self.b2 = Board2Driver(com2, baud=cfg.baud, limits=limits)
        self.vision = vision
        self._seen: object = None  # the last vision frame looked at, and its nearest point
        self._nearest: Obstacle | None = None
        self.clock = Clock()
        self.ctrl = make_controller(cfg.controller, RobotParams(cfg.track_m, cfg.top_speed_m_s))
        if self.ctrl.needs_ir and ir is None:
            raise MasterError(f"controller {cfg.controller} needs the IR rangers; none connected")
        self.avoid = Avoidance(cfg.avoidance)
        self.stall_guard = StallGuard()
        self.recovery = Recovery()
        self._stalled_now = False
        self.odo: Odometry | None = None
        self.ekf: PaperEKF | None = None
        # telemetry: CSV text on a stream, or (a list) rows of values for an in-process
        # consumer (the experiments), which then need not format and parse back the text
        self._rows: list[Any] | None = cfg.telemetry if isinstance(cfg.telemetry,
                                                                   list) else None
        self._writer = (csv.writer(cfg.telemetry) if cfg.telemetry is not None
                        and not isinstance(cfg.telemetry, list) else None)
        self.stop_requested = asyncio.Event()
        self.stop_sent = False
        self._seq = 0
        self._progress = (0, 0, 0, 0.0)  # cycles, skipped, deadline misses, largest step
        self._dgoal: float | None = None  # the EKF's distance to the goal, last cycle
        self._t_start: float | None = None
        self._compute_ms: list[float] = []
        self._cycle_ms: list[float] = []
        self._cpu_ms: list[float] = []
        self._sent_t: list[float] = []
        self._pos_offset = (0.0, 0.0)  # position sensor to world, re-anchored after POS_LOST
        self._pos_lost_seen = False

    def log(self, msg: str) -> None:
        self.cfg.log(msg)

    def status(self) -> MasterStatus:
        """What a live view shows, cheap to read at any moment (a few list reads): no
        lock, no copy of the statistics."""
        t = 0.0 if self._t_start is None else self.clock.now() - self._t_start
        ports = []
        for drv in (self.b1, self.b2):
            st = drv.stats
            recent = st.exchange_ms[-50:]
            p50 = sorted(recent)[len(recent) // 2] if recent else None
            ports.append(PortStatus(drv.name, p50, st.timeouts, st.checksum_errors,
                                    st.link_down))
        return MasterStatus(t, self._progress[0], self._dgoal, tuple(ports))

    def _peek_seq(self) -> int:
        """The SEQ of the next command; it is used up only when a command goes out, so SEQ
        rolls by one on the wire, the final stop frame included (ICD section 2)."""
        return (self._seq + 1) & 0x0F

    def _send(self, cmd: board1.Command):  # noqa: ANN202 - the driver's reply coroutine
        self._seq = cmd.seq
        return self.b1.start(cmd)

    async def send_stop(self) -> None:
        """A stop frame on COM1, waiting at most one reply deadline for its answer."""
        try:
            await self._send(board1.Command.stop(self._peek_seq()))
            self.stop_sent = True
        except (LinkError, OSError):
            pass

    def _position(self) -> tuple[float, float]:
        """The position sensor's reading in the world.  While POS_LOST its counters are
        frozen (ICD section 3), so when it comes back it is off by the distance driven
        blind: the first reading after a loss is re-anchored on the estimate (which
        crossed the gap on odometry and the compass), and the sensor counts on from
        there."""
        x = self.cfg.start[0] + self.b2.x_counts * M_PER_COUNT + self._pos_offset[0]
        y = self.cfg.start[1] + self.b2.y_counts * M_PER_COUNT + self._pos_offset[1]
        if self._pos_lost_seen:
            self._pos_lost_seen = False
            assert self.ekf is not None
            ex, ey = float(self.ekf.x[0]), float(self.ekf.x[1])
            self.ekf.reanchor()
            self._pos_offset = (self._pos_offset[0] + ex - x, self._pos_offset[1] + ey - y)
            self.log(f"COM2: the position sensor is back after POS_LOST; re-anchored on the "
                     f"estimate ({math.hypot(ex - x, ey - y) * 1000:.0f} mm from where its "
                     f"frozen counters said)")
            x, y = ex, ey
        return x, y

    def _drain_notes(self) -> None:
        for drv in (self.b1, self.b2):
            while drv.notes:
                self.log(drv.notes.pop(0))

    async def _confirmed(self, drv: Board1Driver | Board2Driver, send, forget,  # noqa: ANN001
                         what: str) -> Any:
        """Two replies that agree: the second judged plausible against the first by the
        driver's gates (the robot stands still; a timeout between them does not matter).
        A disagreement forgets both."""
        first = None
        for _ in range(STARTUP_TRIES):
            before = drv.stats.implausible
            rep, _ = await send()
            self._drain_notes()
            if rep is not None:
                if first is not None:
                    return rep
                first = rep
            elif drv.stats.implausible > before:
                forget()
                first = None
        raise MasterError(f"{what}: no two replies that agree in {STARTUP_TRIES} "
                          f"tries ({drv.describe()})")

    async def startup(self) -> float:
        notes: list[str] = []
        problems = await probe(self.b1, self.b2, tries=STARTUP_TRIES, notes=notes,
                               stop1=lambda: self._send(board1.Command.stop(self._peek_seq())))
        if problems:
            raise MasterError("; ".join(problems))
        for n in notes:
            self.log(n)
        for _ in range(STARTUP_TRIES):
            rep, _ = await self.b2.request(board2.REQ_ZERO)
            if rep is not None:
                break
        else:
            raise MasterError(f"no reply to 'Z' on COM2 at start in {STARTUP_TRIES} tries "
                              f"({self.b2.describe()})")
        rep2 = await self._confirmed(self.b2, lambda: self.b2.request(board2.REQ_ALL),
                                     self.b2.forget, "COM2 'A' at start")
        # the encoder base: stop frames until two replies agree
        self.b1.rebase()
        await self._confirmed(self.b1, lambda: self._send(board1.Command.stop(
            self._peek_seq())), self.b1.rebase, "COM1 encoder base at start")
        if rep2.hdg_invalid:
            self.log("compass HDG_INVALID at start: initial heading uncertain")
        if rep2.pos_lost:  # counters frozen since 'Z': re-anchor when the sensor comes back
            self._pos_lost_seen = True
            self.log("position sensor POS_LOST at start: odometry only until it is back")
        theta0 = hdg_to_heading(rep2.hdg)
        x0, y0 = self.cfg.start
        # filterpy imports scipy (~0.7 s): only a master that starts pays for it, not every
        # hil command (the rig, the benches, conform)
        from .estimation import Odometry, PaperEKF
        self.odo = Odometry(x0, y0, theta0, self.cfg.track_m)
        self.ekf = PaperEKF(x0, y0, theta0, self.cfg.track_m, count_m=self.count_m,
                            specs=self.cfg.sensors)
        self.b1.left_counts = self.b1.right_counts = 0
        return theta0

    async def _started(self) -> bool:
        """``startup()``, unless a stop is requested first (Ctrl-C during the probes, which
        take 20 tries a step against a dead board): then the start-up is cancelled where it
        stands and False returned; ``run`` sends the stop frame."""
        if self.stop_requested.is_set():
            return False
        start = asyncio.ensure_future(self.startup())
        stop = asyncio.ensure_future(self.stop_requested.wait())
        try:
            await asyncio.wait((start, stop), return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in (start, stop):
                if not t.done():
                    t.cancel()
        if start.done() and not start.cancelled():
            start.result()  # its MasterError or LinkError, if it failed
            return True
        with contextlib.suppress(asyncio.CancelledError):
            await start
        return False

    async def run(self) -> MasterResult:
        if self._writer is not None:
            self._writer.writerow(TELEMETRY_COLUMNS)
        if self._rows is not None:
            self._rows.append(list(TELEMETRY_COLUMNS))
        t_start = self._t_start = self.clock.now()
        try:
            if await self._started():
                result = await self._loop()
            else:  # SIGINT or SIGTERM during the start-up: a stop frame, and out
                result = self._result(False, "stopped")
        except LinkError as e:
            await self.send_stop()
            name = "COM1" if e.port == self.b1.tr.name else "COM2"
            err = MasterError(f"{name} link lost: {e} (the board or the rig went away); "
                              f"motors: stop frame {'sent' if self.stop_sent else 'NOT sent'}")
            err.result = self._failed(str(err))
            raise err from e
        except MasterError as e:
            await self.send_stop()
            e.result = self._failed(str(e))
            raise
        except BaseException:
            await self.send_stop()
            raise
        if not self.stop_sent:  # unless the last command answered was a stop frame (the goal)
            await self.send_stop()
        result.stop_sent = self.stop_sent
        result.time_s = result.t_end - t_start
        return result

    async def _loop(self) -> MasterResult:
        """Every period: ``_exchange`` (both ports at once), ``_estimate`` (odometry, the
        EKF), ``_links`` (down, back, give up), ``_control`` (avoidance, the controller, the
        next command), ``_telemetry`` (one row)."""
        assert self.odo is not None and self.ekf is not None
        cmd = board1.Command.stop(self._peek_seq())
        self._t0 = t0 = self.clock.now()
        k = skipped = late = 0
        self._down_since: dict[str, float] = {}
        self._prev_counts = (self.b1.left_counts, self.b1.right_counts)
        self._max_step = 0.0
        reached, reason = False, "time limit"
        while True:
            t_k = t0 + k * PERIOD_S
            now = self.clock.now()
            if now > t_k + PERIOD_S:  # a whole period lost (host stall): skip ahead
                skip = int((now - t_k) / PERIOD_S)
                skipped += skip
                k += skip
                t_k = t0 + k * PERIOD_S
            await self.clock.sleep_until(t_k)
            if self.stop_requested.is_set():
                reason = "stopped"
                break
            if t_k - t0 > self.cfg.time_limit_s:
                break
            cpu0 = time.thread_time()
            c = await self._exchange(k, t_k, cmd)
            if c.reply1 is None or c.reply2 is None:
                late += 1
            w0 = time.perf_counter()
            self._estimate(c)
            self._links(c)
            if reached:  # the stop frame of the cycle before went out this cycle
                break
            cmd, reached = self._control(c)
            c.next_cmd = cmd
            if reached:
                reason = "manoeuvre done" if self.ctrl.open_loop else "goal reached"
            c.compute_ms = (time.perf_counter() - w0) * 1000
            self._compute_ms.append(c.compute_ms)
            if self._writer is not None or self._rows is not None:
                self._telemetry(c)
            self._cpu_ms.append((time.thread_time() - cpu0) * 1000)
            k += 1
            self._progress = (k, skipped, late, self._max_step)
        return self._result(reached, reason)

    async def _exchange(self, k: int, t_k: float, cmd: board1.Command) -> _Cycle:
        """The command on COM1 and 'A' on COM2, both on the wire at once, then both replies
        (no task for either; a reply read while the other port was awaited counts by its
        read time)."""
        loop = asyncio.get_running_loop()
        c0 = loop.time()
        self._sent_t.append(c0)
        t_enc = self.b1.gate.t_last  # the request time of the last accepted COM1 reply
        if self.cfg.sequential:
            r1, ms1 = await self._send(cmd)
            r2, ms2 = await self.b2.request(board2.REQ_ALL)
        else:
            p1 = self._send(cmd)
            try:
                p2 = self.b2.start(board2.REQ_ALL)
            except BaseException:
                p1.close()
                raise
            try:
                r1, ms1 = await p1
                r2, ms2 = await p2
            finally:
                p2.close()  # not awaited if p1 raised; a no-op once finished
        self._cycle_ms.append((loop.time() - c0) * 1000)
        self.stop_sent = r1 is not None and cmd.pwm1 == 0 and cmd.pwm2 == 0
        if self.b1.notes or self.b2.notes:
            self._drain_notes()
        return _Cycle(k, t_k, cmd, r1, ms1, r2, ms2, t_enc)

    def _estimate(self, c: _Cycle) -> None:
        """Odometry and the EKF's prediction from the wheel increments (a lost reply loses
        no distance: the counters carry it), then its correction with the measurements
        that are valid and pass its gate."""
        odo, ekf = self.odo, self.ekf
        assert odo is not None and ekf is not None
        pl, pr = self._prev_counts
        dl = (self.b1.left_counts - pl) * self.count_m
        dr = (self.b1.right_counts - pr) * self.count_m
        self._prev_counts = (self.b1.left_counts, self.b1.right_counts)
        if c.reply1 is not None:
            ox, oy = odo.x[0], odo.x[1]
            odo.step(dr, dl)
            # per period of the time this reply covers (a stall or lost replies before it:
            # the robot moved all that time)
            step = math.hypot(odo.x[0] - ox, odo.x[1] - oy) * PERIOD_S / max(
                self.b1.gate.t_last - c.t_enc, PERIOD_S)
            if step > self._max_step:
                self._max_step = step
            ekf.predict_wheels(dr, dl)
        r2 = c.reply2
        floor: tuple[float, float] | None = None  # the position sensor's reading
        if r2 is not None:
            mx = my = mth = None
            if r2.pos_lost:
                self._pos_lost_seen = True
            else:
                floor = self._position()
                if self.cfg.ekf_uses_position:
                    mx, my = floor
            if r2.hdg_invalid:  # board II turns its counts by the compass: no judgement
                floor = None
            if not r2.hdg_invalid:
                mth = self.b2.heading  # as the driver judged it
            c.meas_x, c.meas_y, c.meas_theta = ekf.gate(mx, my, mth)
            ekf.correct(c.meas_x, c.meas_y, c.meas_theta)
        wheels = (dr + dl) / 2 if c.reply1 is not None else 0.0
        self._stalled_now = (self.stall_guard.update(c.t_k, wheels, floor)
                             and not self.recovery.active)
        if self._stalled_now and floor is not None:
            # the floor saw the body stop; the wheels' travel since is slip, not motion
            ekf.x[0], ekf.x[1] = floor
            self.stall_guard.reset()

    def _links(self, c: _Cycle) -> None:
        """A port down (5 consecutive timeouts) is said once and stops the robot; one down
        for ``give_up_s`` ends the run (MasterError)."""
        down = self._down_since
        for drv in (self.b1, self.b2):
            if drv.stats.link_down:
                if drv.name not in down:
                    down[drv.name] = c.t_k
                    self.log(f"{drv.name} link down ({drv.stats.consecutive_timeouts} "
                             f"consecutive timeouts); sending stop frames, still trying")
                elif c.t_k - down[drv.name] > self.cfg.give_up_s:
                    raise MasterError(f"{drv.name} ({drv.tr.name}) link down for "
                                      f"{self.cfg.give_up_s:.1f} s: no reply; giving up")
            elif drv.name in down:
                self.log(f"{drv.name} link back after {c.t_k - down.pop(drv.name):.2f} s")

    def _control(self, c: _Cycle) -> tuple[board1.Command, bool]:
        """Avoidance (eqs. 24-26) and the controller: the next command, and whether the goal
        is reached (then it is a stop frame, as it is while a link is down)."""
        cfg, ekf = self.cfg, self.ekf
        assert ekf is not None
        x, y, th = ekf.x.tolist()
        c.dgoal = dgoal = self._dgoal = math.hypot(cfg.goal[0] - x, cfg.goal[1] - y)
        theta_g = math.atan2(cfg.goal[1] - y, cfg.goal[0] - x)
        pts = self.vision.latest()
        t = c.t_k - self._t0
        if pts is not self._seen:  # a new frame (the sources hand the same one again)
            self._seen, self._nearest = pts, nearest(pts)
            self.avoid.observe(t, (x, y, th), pts)
        c.obstacle = ob = self._nearest
        theta_avoid = self.avoid.theta_avoid(t, th, theta_g, ob, dgoal, (x, y))
        c.theta_err = math.degrees(wrap_pi(th - theta_avoid))
        obs = Observation(t, x, y, th, cfg.goal, cfg.start, dgoal, theta_g, c.theta_err, ob,
                          self.ir.latest() if self.ir is not None else None)
        vr, vl = self.ctrl.step(obs)  # both robot-forward
        if self.avoid.blocked and self.ctrl.steered_by_master_avoidance:
            # a remembered obstacle right ahead: turn on the spot toward the way chosen,
            # then drive (the FLC alone would drive on while it turns)
            turn = max(abs(vr - vl) / 2, 20.0)
            side = 1.0 if wrap_pi(theta_avoid - th) > 0 else -1.0
            vr, vl = side * turn, -side * turn
        rec = self.recovery
        if self._stalled_now:
            self.log(rec.start(t, (x, y, th), math.degrees(wrap_pi(theta_g - th))))
        if rec.active:
            vr, vl = rec.command(t, (x, y, th))
            if not rec.active:
                self.stall_guard.reset()
        c.vr, c.vl = float(vr), float(vl)
        reached = self.ctrl.finished if self.ctrl.open_loop else dgoal <= cfg.tolerance_m
        if c.reply1 is not None and c.reply1.wdt:
            # board I's watchdog stopped the motors: our commands did not reach it for
            # 100 ms.  One stop frame first, so the wheels start again from rest under the
            # controller and not with the last duty slammed back on (docs/protocol.md)
            self.log("COM1: board I's watchdog stopped the motors (WDT); a stop frame, "
                     "then driving again")
            return board1.Command.stop(self._peek_seq()), reached
        if reached or self._down_since:
            return board1.Command.stop(self._peek_seq()), reached
        return command_from_velocities(self._peek_seq(), c.vr, c.vl, cfg.min_duty), reached

    def _failed(self, reason: str) -> MasterResult:
        r = self._result(False, f"error: {reason}")
        r.time_s = r.t_end - (self._t_start if self._t_start is not None else r.t_end)
        return r

    def _result(self, reached: bool, reason: str) -> MasterResult:
        """The run's result so far (also for a run that ends in an error)."""
        k, skipped, late, max_step = self._progress
        odo = tuple(float(v) for v in self.odo.x) if self.odo is not None else (math.nan,) * 3
        ekf = tuple(float(v) for v in self.ekf.x) if self.ekf is not None else (math.nan,) * 3
        return MasterResult(reached, reason, k, 0.0, skipped + late, odo,  # type: ignore[arg-type]
                            ekf,  # type: ignore[arg-type]
                            self.clock.now(), self.b1.stats.as_dict(), self.b2.stats.as_dict(),
                            self._compute_ms, self._cycle_ms, self.stop_sent,
                            max_odometry_step_m=max_step,
                            ekf_gated=dict(self.ekf.gated if self.ekf is not None else
                                           {"position": 0, "heading": 0, "reopened": 0}),
                            skipped_periods=skipped, sensors=asdict(self.cfg.sensors),
                            cpu_ms=self._cpu_ms, sent_t=self._sent_t,
                            stalls=self.recovery.stalls)

    def _pos_cov(self) -> tuple[float, float, float]:
        assert self.ekf is not None
        (p00, p01, _), (_, p11, _) = self.ekf.P[:2].tolist()
        return p00 * 1e6, p11 * 1e6, p01 * 1e6

    def _telemetry(self, c: _Cycle) -> None:
        """One row: the cycle's estimates, measurements, command and link state."""
        assert self.odo is not None and self.ekf is not None and c.next_cmd is not None
        (ox, oy, oth), (ex, ey, eth) = self.odo.x.tolist(), self.ekf.x.tolist()
        r1, r2, cmd, ob = c.reply1, c.reply2, c.next_cmd, c.obstacle
        avoiding = self.avoid.active if self.ctrl.steered_by_master_avoidance else \
            self.ctrl.avoiding
        row = TelemetryRow(
            c.t_k, c.k, ox, oy, oth, ex, ey, eth, c.meas_x, c.meas_y, c.meas_theta, c.dgoal,
            c.theta_err, c.vr, c.vl, cmd.seq, cmd.dir1, cmd.dir2, cmd.brake, cmd.pwm1,
            cmd.pwm2, c.exchange1_ms, c.exchange2_ms,
            int(r1 is not None), int(r2 is not None), r1.wdt if r1 else None,
            r1.cerr if r1 else None, r2.hdg_invalid if r2 else None,
            r2.pos_lost if r2 else None, int(bool(self._down_since)),
            self.b1.stats.checksum_errors, self.b2.stats.checksum_errors, int(avoiding),
            ob.d_m if ob else None, math.degrees(ob.bearing_rad) if ob else None,
            *self._pos_cov(), c.compute_ms)
        if self._rows is not None:
            self._rows.append(row)
            return
        f = _cell
        self._writer.writerow([f"{c.t_k:.6f}", *[f(v) for v in row[1:-1]],  # type: ignore[union-attr]
                               f"{c.compute_ms:.4f}"])
